/* One pythonfmu or pythonfmu3 slave object driven from C (see python_slave.h). */
#include "python_slave.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* How the Float64 values of one value-reference array are read or written, learnt from the
 * slave's optional value_plan(vrs, write) (see python_slave.h): the attributes that hold them
 * and, for a write, what to call after; without attributes, the getter or setter answers. */
typedef struct {
    unsigned int *vr; /* a copy of the array; NULL: the slot is free */
    size_t n;
    int write;
    PyObject *names; /* a tuple of n attribute names, or NULL: call the getter / setter */
    PyObject *after; /* called once after a write, or NULL */
} Plan;

#define PLAN_SLOTS 8 /* per instance: a host reads and writes a few fixed arrays each step */

struct PythonSlave {
    const PythonApi *py;
    FmiVersion version;
    char *resources_dir;
    char *instance_name;
    int visible;
    slave_log_fn log;
    void *log_context;
    PyObject *slave_class;
    PyObject *instance;
    PyObject *log_queue;        /* the slave's list of pending LogMsg objects */
    PyObject *get_float, *set_float, *do_step; /* bound methods of the hot path, looked up once */
    char get_float_name[32], set_float_name[32]; /* their names (for messages) */
    PyObject *true_value, *false_value; /* Python's True and False: do_step's plain results */
    PyObject *value_plan;       /* the slave's value_plan method, or NULL if it has none */
    Plan plans[PLAN_SLOTS];
    size_t next_plan;           /* the slot a new plan replaces */
    PyObject *strings;          /* the last get_string result (keeps its UTF-8 buffers alive) */
    PyObject *serialized;       /* the last serialised state */
};

static char *copy_text(const char *text) {
    size_t size = strlen(text) + 1;
    char *copy = malloc(size);
    if (copy) memcpy(copy, text, size);
    return copy;
}

static void release(const PythonApi *py, PyObject **object) {
    if (*object) py->Py_DecRef(*object);
    *object = NULL;
}

void slave_log(PythonSlave *slave, int status, const char *message) {
    slave->log(slave->log_context, status, NULL, message);
}

/* Hand every queued LogMsg (status, category, msg) to the log function and empty the queue. */
static void drain_log(PythonSlave *slave) {
    const PythonApi *py = slave->py;
    if (!slave->log_queue) return;
    Py_ssize_t count = py->PyList_Size(slave->log_queue);
    if (count <= 0) {
        if (count < 0) py->PyErr_Clear();
        return;
    }
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *entry = py->PyList_GetItem(slave->log_queue, i); /* borrowed */
        PyObject *status = entry ? py->PyObject_GetAttrString(entry, "status") : NULL;
        PyObject *category = entry ? py->PyObject_GetAttrString(entry, "category") : NULL;
        PyObject *message = entry ? py->PyObject_GetAttrString(entry, "msg") : NULL;
        PyObject *message_text = message ? py->PyObject_Str(message) : NULL;
        long level = status ? py->PyLong_AsLong(status) : STATUS_ERROR;
        const char *category_text = category && category != py->None ? py->PyUnicode_AsUTF8(category) : NULL;
        const char *text = message_text ? py->PyUnicode_AsUTF8(message_text) : NULL;
        if (py->PyErr_Occurred()) py->PyErr_Clear();
        if (level < STATUS_OK || level > STATUS_FATAL) level = STATUS_ERROR;
        slave->log(slave->log_context, (int)level, category_text, text ? text : "(unreadable log message)");
        if (status) py->Py_DecRef(status);
        if (category) py->Py_DecRef(category);
        if (message) py->Py_DecRef(message);
        if (message_text) py->Py_DecRef(message_text);
    }
    if (py->PyList_SetSlice(slave->log_queue, 0, count, NULL) != 0) py->PyErr_Clear();
}

/* Turn the pending Python exception (or, without one, `what`) into one error-status log message
 * "<instance>: <ExceptionType>: <text>", after the slave's queued messages. */
static SlaveResult fail(PythonSlave *slave, const char *what) {
    const PythonApi *py = slave->py;
    drain_log(slave);
    char message[4096];
    if (!py->PyErr_Occurred()) {
        snprintf(message, sizeof message, "%s: %s", slave->instance_name, what);
        slave_log(slave, STATUS_ERROR, message);
        return SLAVE_FAILED;
    }
    PyObject *type = NULL, *value = NULL, *traceback = NULL;
    py->PyErr_Fetch(&type, &value, &traceback);
    py->PyErr_NormalizeException(&type, &value, &traceback);
    PyObject *name = type ? py->PyObject_GetAttrString(type, "__name__") : NULL;
    PyObject *text = value ? py->PyObject_Str(value) : NULL;
    const char *name_text = name ? py->PyUnicode_AsUTF8(name) : NULL;
    const char *text_text = text ? py->PyUnicode_AsUTF8(text) : NULL;
    if (py->PyErr_Occurred()) py->PyErr_Clear();
    snprintf(message, sizeof message, "%s: %s: %s", slave->instance_name, name_text ? name_text : "exception",
             text_text && *text_text ? text_text : what);
    release(py, &name);
    release(py, &text);
    release(py, &type);
    release(py, &value);
    release(py, &traceback);
    slave_log(slave, STATUS_ERROR, message);
    return SLAVE_FAILED;
}

/* The result of a call that returned `result` (a new reference or NULL), which is released. */
static SlaveResult finish(PythonSlave *slave, PyObject *result, const char *what) {
    if (!result) return fail(slave, what);
    slave->py->Py_DecRef(result);
    drain_log(slave);
    return SLAVE_OK;
}

/* slave.<name>(arg), or slave.<name>() when arg is NULL: a new reference, or NULL with the
 * Python error set. Called with the GIL held. */
static PyObject *call_method(PythonSlave *slave, const char *name, PyObject *arg) {
    const PythonApi *py = slave->py;
    PyObject *method = py->PyObject_GetAttrString(slave->instance, name);
    PyObject *result = method ? py->PyObject_CallFunctionObjArgs(method, arg, NULL) : NULL;
    release(py, &method);
    return result;
}

/* `result` (a new reference or NULL) kept as an FMU state handle in *state. */
static SlaveResult keep_state(PythonSlave *slave, PyObject *result, const char *what, void **state) {
    if (!result) return fail(slave, what);
    drain_log(slave);
    *state = result; /* owned by the handle until slave_free_state */
    return SLAVE_OK;
}

/* The method name of `type`'s getter (prefix "get_") or setter ("set_") in the slave's package:
 * 0, or -1 if that FMI version has no such type. */
static int accessor_name(const PythonSlave *slave, const char *prefix, ValueType type, char *name, size_t size) {
    static const char *const fmi2[VALUE_TYPE_COUNT] = {"real", "integer", NULL, NULL, "boolean", "boolean", "string"};
    static const char *const fmi3[VALUE_TYPE_COUNT] = {"float64", "int32", "int64", "uint64", "boolean", "boolean",
                                                       "string"};
    const char *suffix = (slave->version == FMI_VERSION_2 ? fmi2 : fmi3)[type];
    if (!suffix) return -1;
    snprintf(name, size, "%s%s", prefix, suffix);
    return 0;
}

/* The value references as a tuple of ints (hashable: the slave keys its lean paths by it). */
static PyObject *vr_tuple(const PythonApi *py, const unsigned int *vr, size_t n) {
    PyObject *tuple = py->PyTuple_New((Py_ssize_t)n);
    for (size_t i = 0; tuple && i < n; i++) {
        PyObject *item = py->PyLong_FromUnsignedLong(vr[i]);
        if (!item || py->PyTuple_SetItem(tuple, (Py_ssize_t)i, item) != 0) release(py, &tuple);
    }
    return tuple;
}

/* Create the slave object and look up what every call needs; 0, or -1 with an exception set. */
static int instantiate(PythonSlave *slave) {
    const PythonApi *py = slave->py;
    PyObject *arguments = py->PyTuple_New(0);
    PyObject *keywords = py->PyDict_New();
    PyObject *name = py->PyUnicode_FromString(slave->instance_name);
    PyObject *resources = py->PyUnicode_FromString(slave->resources_dir);
    PyObject *visible = py->PyBool_FromLong(slave->visible);
    if (arguments && keywords && name && resources && visible
        && py->PyDict_SetItemString(keywords, "instance_name", name) == 0
        && py->PyDict_SetItemString(keywords, "resources", resources) == 0
        && py->PyDict_SetItemString(keywords, "visible", visible) == 0
        && py->PyDict_SetItemString(keywords, "logger", py->None) == 0) {
        slave->instance = py->PyObject_Call(slave->slave_class, arguments, keywords);
    }
    release(py, &arguments);
    release(py, &keywords);
    release(py, &name);
    release(py, &resources);
    release(py, &visible);
    if (!slave->instance) return -1;
    PyObject *queue_getter = py->PyObject_GetAttrString(slave->instance, "_get_log_queue");
    slave->log_queue = queue_getter ? py->PyObject_CallFunctionObjArgs(queue_getter, NULL) : NULL;
    release(py, &queue_getter);
    accessor_name(slave, "get_", VALUE_FLOAT64, slave->get_float_name, sizeof slave->get_float_name);
    accessor_name(slave, "set_", VALUE_FLOAT64, slave->set_float_name, sizeof slave->set_float_name);
    slave->get_float = py->PyObject_GetAttrString(slave->instance, slave->get_float_name);
    slave->set_float = py->PyObject_GetAttrString(slave->instance, slave->set_float_name);
    slave->do_step = py->PyObject_GetAttrString(slave->instance, "do_step");
    slave->value_plan = py->PyObject_GetAttrString(slave->instance, "value_plan");
    if (!slave->value_plan) py->PyErr_Clear(); /* optional: the getters and setters answer */
    slave->true_value = py->PyBool_FromLong(1);
    slave->false_value = py->PyBool_FromLong(0);
    return slave->log_queue && slave->get_float && slave->set_float && slave->do_step ? 0 : -1;
}

/* Drop every plan (called with the GIL held): before any call that may change what a plan
 * assumes (see python_slave.h), and with the slave object. */
static void forget_plans(PythonSlave *slave) {
    for (size_t i = 0; i < PLAN_SLOTS; i++) {
        Plan *plan = &slave->plans[i];
        free(plan->vr);
        plan->vr = NULL;
        release(slave->py, &plan->names);
        release(slave->py, &plan->after);
    }
    slave->next_plan = 0;
}

static void release_instance(PythonSlave *slave) {
    const PythonApi *py = slave->py;
    forget_plans(slave);
    release(py, &slave->value_plan);
    release(py, &slave->get_float);
    release(py, &slave->set_float);
    release(py, &slave->do_step);
    release(py, &slave->true_value);
    release(py, &slave->false_value);
    release(py, &slave->strings);
    release(py, &slave->serialized);
    release(py, &slave->log_queue);
    release(py, &slave->instance);
}

/* Put the resources folder on sys.path (once) and return the slave class (new reference). */
static PyObject *load_class(PythonSlave *slave, const char *module_name, const char *class_name) {
    const PythonApi *py = slave->py;
    PyObject *sys_path = py->PySys_GetObject("path"); /* borrowed */
    PyObject *folder = py->PyUnicode_FromString(slave->resources_dir);
    if (!sys_path || !folder) {
        release(py, &folder);
        return NULL;
    }
    int present = py->PySequence_Contains(sys_path, folder);
    int failed = present < 0 || (present == 0 && py->PyList_Insert(sys_path, 0, folder) != 0);
    release(py, &folder);
    if (failed) return NULL;
    PyObject *module = py->PyImport_ImportModule(module_name);
    if (!module) return NULL;
    PyObject *slave_class = py->PyObject_GetAttrString(module, class_name);
    py->Py_DecRef(module);
    return slave_class;
}

PythonSlave *slave_new(FmiVersion version, const char *resources_dir, const char *instance_name, int visible,
                       slave_log_fn log, void *log_context, char *error, size_t error_size) {
    char module_name[256], class_name[256];
    if (native_config(resources_dir, "module", module_name, sizeof module_name) != 0
        || native_config(resources_dir, "class", class_name, sizeof class_name) != 0) {
        snprintf(error, error_size, "%.2000s/native.cfg names no slave module and class", resources_dir);
        return NULL;
    }
    if (python_start(resources_dir, error, error_size) != 0) return NULL;
    PythonSlave *slave = calloc(1, sizeof *slave);
    if (!slave) {
        snprintf(error, error_size, "out of memory");
        return NULL;
    }
    slave->py = python_api();
    slave->version = version;
    slave->resources_dir = copy_text(resources_dir);
    slave->instance_name = copy_text(instance_name);
    slave->visible = visible;
    slave->log = log;
    slave->log_context = log_context;
    if (!slave->resources_dir || !slave->instance_name) {
        snprintf(error, error_size, "out of memory");
        slave_free(slave);
        return NULL;
    }
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    slave->slave_class = load_class(slave, module_name, class_name);
    int failed = !slave->slave_class || instantiate(slave) != 0;
    if (failed) {
        fail(slave, "cannot create the slave object");
        snprintf(error, error_size, "cannot create %s.%s (see the message above)", module_name, class_name);
    }
    py->PyGILState_Release(gil);
    if (failed) {
        slave_free(slave);
        return NULL;
    }
    return slave;
}

void slave_free(PythonSlave *slave) {
    if (!slave) return;
    if (slave->py) {
        PyGILState_STATE gil = slave->py->PyGILState_Ensure();
        release_instance(slave);
        release(slave->py, &slave->slave_class);
        slave->py->PyGILState_Release(gil);
    }
    free(slave->resources_dir);
    free(slave->instance_name);
    free(slave);
}

SlaveResult slave_reset(PythonSlave *slave) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    release_instance(slave);
    SlaveResult result = instantiate(slave) == 0 ? SLAVE_OK : fail(slave, "cannot create the slave object");
    if (result == SLAVE_OK) drain_log(slave);
    py->PyGILState_Release(gil);
    return result;
}

static PyObject *float_or_none(const PythonApi *py, int defined, double value) {
    if (defined) return py->PyFloat_FromDouble(value);
    py->Py_IncRef(py->None);
    return py->None;
}

SlaveResult slave_setup_experiment(PythonSlave *slave, double start, int has_stop, double stop,
                                   int has_tolerance, double tolerance) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    forget_plans(slave);
    PyObject *method = py->PyObject_GetAttrString(slave->instance, "setup_experiment");
    PyObject *start_value = py->PyFloat_FromDouble(start);
    PyObject *result = NULL;
    if (slave->version == FMI_VERSION_3) { /* pythonfmu3: setup_experiment(start_time) */
        result = method && start_value ? py->PyObject_CallFunctionObjArgs(method, start_value, NULL) : NULL;
    } else {
        PyObject *stop_value = float_or_none(py, has_stop, stop);
        PyObject *tolerance_value = float_or_none(py, has_tolerance, tolerance);
        result = method && start_value && stop_value && tolerance_value
            ? py->PyObject_CallFunctionObjArgs(method, start_value, stop_value, tolerance_value, NULL) : NULL;
        release(py, &stop_value);
        release(py, &tolerance_value);
    }
    release(py, &method);
    release(py, &start_value);
    SlaveResult outcome = finish(slave, result, "setup_experiment failed");
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_call(PythonSlave *slave, const char *method_name) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    forget_plans(slave);
    SlaveResult outcome = finish(slave, call_method(slave, method_name, NULL), method_name);
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_call_if_defined(PythonSlave *slave, const char *method_name) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    forget_plans(slave);
    PyObject *method = py->PyObject_GetAttrString(slave->instance, method_name);
    if (!method) py->PyErr_Clear(); /* no such method: nothing to do */
    PyObject *result = method ? py->PyObject_CallFunctionObjArgs(method, NULL) : NULL;
    SlaveResult outcome = method ? finish(slave, result, method_name) : SLAVE_OK;
    release(py, &method);
    py->PyGILState_Release(gil);
    return outcome;
}

/* The attribute `name` of `object` as a long; `absent` if it has none. -1 with an exception set
 * if it is no integer. */
static int int_attribute(const PythonApi *py, PyObject *object, const char *name, long absent, long *value) {
    PyObject *attribute = py->PyObject_GetAttrString(object, name);
    if (!attribute) {
        py->PyErr_Clear();
        *value = absent;
        return 0;
    }
    *value = py->PyLong_AsLong(attribute);
    py->Py_DecRef(attribute);
    return *value == -1 && py->PyErr_Occurred() ? -1 : 0;
}

/* What do_step's `result` says: a result object by its status (pythonfmu3's Fmi3StepResult,
 * 0 ok, 1 warning, 2 discard, 3 error, 4 fatal), anything else by its truth value. */
static SlaveResult step_outcome(PythonSlave *slave, PyObject *result, int *terminate) {
    const PythonApi *py = slave->py;
    if (result == slave->true_value || result == slave->false_value) { /* our models' bool: no attribute */
        drain_log(slave);                                                /* lookups (each an AttributeError) */
        return result == slave->true_value ? SLAVE_OK : SLAVE_REFUSED;
    }
    long status, terminate_value;
    if (int_attribute(py, result, "status", -1, &status) != 0
        || int_attribute(py, result, "terminateSimulation", 0, &terminate_value) != 0) {
        return fail(slave, "do_step returned a result without an integer status");
    }
    *terminate = terminate_value != 0;
    if (status < 0) { /* a plain value */
        int accepted = py->PyObject_IsTrue(result);
        if (accepted < 0) return fail(slave, "do_step returned no truth value");
        drain_log(slave);
        return accepted ? SLAVE_OK : SLAVE_REFUSED;
    }
    if (status >= STATUS_ERROR) {
        char what[128];
        snprintf(what, sizeof what, "do_step returned status %ld (error)", status);
        return fail(slave, what);
    }
    drain_log(slave);
    return status == STATUS_OK ? SLAVE_OK : status == STATUS_WARNING ? SLAVE_WARNING : SLAVE_REFUSED;
}

SlaveResult slave_do_step(PythonSlave *slave, double t, double h, int *terminate) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    PyObject *t_value = py->PyFloat_FromDouble(t);
    PyObject *h_value = py->PyFloat_FromDouble(h);
    PyObject *result = t_value && h_value ? py->PyObject_CallFunctionObjArgs(slave->do_step, t_value, h_value, NULL)
                                          : NULL;
    release(py, &t_value);
    release(py, &h_value);
    *terminate = 0;
    SlaveResult outcome = result ? step_outcome(slave, result, terminate) : fail(slave, "do_step failed");
    release(py, &result);
    py->PyGILState_Release(gil);
    return outcome;
}

/* ---- values: one converter each way per ValueType ------------------------------------------ */

/* Item i of the C array `values` from the Python object: 0, or -1 with an exception set. */
typedef int (*convert_fn)(const PythonApi *py, PyObject *item, size_t i, void *values);
/* The Python object for item i of the C array `values` (a new reference). */
typedef PyObject *(*make_fn)(const PythonApi *py, size_t i, const void *values);

static int to_double(const PythonApi *py, PyObject *item, size_t i, void *values) {
    double value = py->PyFloat_AsDouble(item);
    ((double *)values)[i] = value;
    return value == -1.0 && py->PyErr_Occurred() ? -1 : 0;
}

static int to_int32(const PythonApi *py, PyObject *item, size_t i, void *values) {
    long long value = py->PyLong_AsLongLong(item);
    ((int32_t *)values)[i] = (int32_t)value;
    return (value == -1 && py->PyErr_Occurred()) || value < INT32_MIN || value > INT32_MAX ? -1 : 0;
}

static int to_int64(const PythonApi *py, PyObject *item, size_t i, void *values) {
    long long value = py->PyLong_AsLongLong(item);
    ((int64_t *)values)[i] = (int64_t)value;
    return value == -1 && py->PyErr_Occurred() ? -1 : 0;
}

/* An int, or pythonfmu3's ctypes.c_uint64 (its .value). */
static int to_uint64(const PythonApi *py, PyObject *item, size_t i, void *values) {
    PyObject *wrapped = py->PyObject_GetAttrString(item, "value");
    if (!wrapped) py->PyErr_Clear();
    unsigned long long value = py->PyLong_AsUnsignedLongLong(wrapped ? wrapped : item);
    if (wrapped) py->Py_DecRef(wrapped);
    ((uint64_t *)values)[i] = (uint64_t)value;
    return value == (unsigned long long)-1 && py->PyErr_Occurred() ? -1 : 0;
}

static int to_int_bool(const PythonApi *py, PyObject *item, size_t i, void *values) {
    int value = py->PyObject_IsTrue(item);
    ((int *)values)[i] = value > 0;
    return value < 0 ? -1 : 0;
}

static int to_bool(const PythonApi *py, PyObject *item, size_t i, void *values) {
    int value = py->PyObject_IsTrue(item);
    ((_Bool *)values)[i] = value > 0;
    return value < 0 ? -1 : 0;
}

static int to_text(const PythonApi *py, PyObject *item, size_t i, void *values) {
    const char *text = py->PyUnicode_AsUTF8(item);
    ((const char **)values)[i] = text;
    return text ? 0 : -1;
}

static PyObject *from_double(const PythonApi *py, size_t i, const void *values) {
    return py->PyFloat_FromDouble(((const double *)values)[i]);
}

static PyObject *from_int32(const PythonApi *py, size_t i, const void *values) {
    return py->PyLong_FromLong(((const int32_t *)values)[i]);
}

static PyObject *from_int64(const PythonApi *py, size_t i, const void *values) {
    return py->PyLong_FromLongLong(((const int64_t *)values)[i]);
}

static PyObject *from_uint64(const PythonApi *py, size_t i, const void *values) {
    return py->PyLong_FromUnsignedLongLong(((const uint64_t *)values)[i]);
}

static PyObject *from_int_bool(const PythonApi *py, size_t i, const void *values) {
    return py->PyBool_FromLong(((const int *)values)[i] != 0);
}

static PyObject *from_bool(const PythonApi *py, size_t i, const void *values) {
    return py->PyBool_FromLong(((const _Bool *)values)[i]);
}

static PyObject *from_text(const PythonApi *py, size_t i, const void *values) {
    const char *text = ((const char *const *)values)[i];
    return py->PyUnicode_FromString(text ? text : "");
}

static const convert_fn converters[VALUE_TYPE_COUNT] = {to_double, to_int32, to_int64, to_uint64,
                                                        to_int_bool, to_bool, to_text};
static const make_fn makers[VALUE_TYPE_COUNT] = {from_double, from_int32, from_int64, from_uint64,
                                                 from_int_bool, from_bool, from_text};

/* The getter (prefix "get_") or setter ("set_") of `type`, a new reference: `float_method` for
 * VALUE_FLOAT64 (looked up once, its name `float_name`), else looked up now by its name, written
 * to `buffer`; NULL with a Python error set, or without one if the FMI version has no such type.
 * *name: the method's name, or why there is none. */
static PyObject *accessor(PythonSlave *slave, const char *prefix, ValueType type, PyObject *float_method,
                          const char *float_name, char *buffer, size_t size, const char **name) {
    if (type == VALUE_FLOAT64) { /* the hot path: no lookup, no formatting */
        *name = float_name;
        slave->py->Py_IncRef(float_method);
        return float_method;
    }
    *name = buffer;
    if (accessor_name(slave, prefix, type, buffer, size) != 0) {
        snprintf(buffer, size, "no %svalue of this type", prefix);
        return NULL;
    }
    return slave->py->PyObject_GetAttrString(slave->instance, buffer);
}

/* Call method(vrs[, extra]) and convert the n_values items of the returned list (or other
 * sequence: the lean paths return tuples) into values. With `keep`, the result is kept there
 * (its items own what the values point to). */
static SlaveResult get_values(PythonSlave *slave, PyObject *method, const char *name, const unsigned int *vr,
                              size_t n_vr, PyObject *extra, convert_fn convert, void *values, size_t n_values,
                              PyObject **keep) {
    const PythonApi *py = slave->py;
    PyObject *vrs = vr_tuple(py, vr, n_vr);
    PyObject *result = method && vrs ? py->PyObject_CallFunctionObjArgs(method, vrs, extra, NULL) : NULL;
    release(py, &vrs);
    if (!result) return fail(slave, name);
    Py_ssize_t count = py->PySequence_Size(result);
    char what[256] = "";
    if (count < 0) {
        py->PyErr_Clear();
        snprintf(what, sizeof what, "%s returned no list", name);
    } else if ((size_t)count != n_values) {
        snprintf(what, sizeof what, "%s returned %zd values for %zu value references, not the %zu asked for "
                 "(nValues)", name, count, n_vr, n_values);
    }
    for (size_t i = 0; !*what && i < n_values; i++) {
        PyObject *item = py->PySequence_GetItem(result, (Py_ssize_t)i); /* held by the list or tuple too */
        if (!item || convert(py, item, i, values) != 0) {
            snprintf(what, sizeof what, "%s returned a value (number %zu) of the wrong type or out of range",
                     name, i + 1);
        }
        release(py, &item);
    }
    if (*what) {
        release(py, &result);
        return fail(slave, what);
    }
    drain_log(slave);
    if (keep) {
        release(py, keep);
        *keep = result;
    } else {
        release(py, &result);
    }
    return SLAVE_OK;
}

/* The plan of reading (write 0) or writing the Float64 values of vr[0..n), learnt now if
 * needed; NULL if these are to go through the getter or setter (no value_plan, it returned
 * None or no tuple (names, after) of n names, or no memory). Called with the GIL held. */
static const Plan *plan_of(PythonSlave *slave, const unsigned int *vr, size_t n, int write) {
    const PythonApi *py = slave->py;
    if (!slave->value_plan) return NULL;
    for (size_t i = 0; i < PLAN_SLOTS; i++) {
        const Plan *plan = &slave->plans[i];
        if (plan->vr && plan->write == write && plan->n == n && memcmp(plan->vr, vr, n * sizeof *vr) == 0) {
            return plan->names ? plan : NULL;
        }
    }
    Plan *plan = &slave->plans[slave->next_plan];
    slave->next_plan = (slave->next_plan + 1) % PLAN_SLOTS;
    free(plan->vr);
    release(py, &plan->names);
    release(py, &plan->after);
    plan->vr = malloc(n * sizeof *vr);
    if (!plan->vr) return NULL;
    memcpy(plan->vr, vr, n * sizeof *vr);
    plan->n = n;
    plan->write = write;
    PyObject *vrs = vr_tuple(py, vr, n);
    PyObject *flag = write ? slave->true_value : slave->false_value;
    PyObject *answer = vrs ? py->PyObject_CallFunctionObjArgs(slave->value_plan, vrs, flag, NULL) : NULL;
    release(py, &vrs);
    PyObject *names = answer && answer != py->None && py->PyTuple_Size(answer) == 2 ? py->PyTuple_GetItem(answer, 0)
                                                                                   : NULL;
    PyObject *after = names ? py->PyTuple_GetItem(answer, 1) : NULL;
    if (names && after && py->PyTuple_Size(names) == (Py_ssize_t)n) {
        py->Py_IncRef(names);
        plan->names = names;
        if (after != py->None) {
            py->Py_IncRef(after);
            plan->after = after;
        }
    }
    if (py->PyErr_Occurred()) py->PyErr_Clear(); /* no usable plan: the getter or setter answers (and errs) */
    release(py, &answer);
    return plan->names ? plan : NULL;
}

/* Read the attributes of `plan` into values (doubles): 0, or -1 with a Python error set. */
static int read_by_plan(PythonSlave *slave, const Plan *plan, double *values) {
    const PythonApi *py = slave->py;
    for (size_t i = 0; i < plan->n; i++) {
        PyObject *value = py->PyObject_GetAttr(slave->instance, py->PyTuple_GetItem(plan->names, (Py_ssize_t)i));
        int failed = !value || to_double(py, value, i, values) != 0;
        release(py, &value);
        if (failed) return -1;
    }
    return 0;
}

/* Set the attributes of `plan` to values (doubles), then call its `after`: 0, or -1 with a Python
 * error set. */
static int write_by_plan(PythonSlave *slave, const Plan *plan, const double *values) {
    const PythonApi *py = slave->py;
    for (size_t i = 0; i < plan->n; i++) {
        PyObject *value = py->PyFloat_FromDouble(values[i]);
        int failed = !value || py->PyObject_SetAttr(slave->instance, py->PyTuple_GetItem(plan->names, (Py_ssize_t)i),
                                                    value) != 0;
        release(py, &value);
        if (failed) return -1;
    }
    if (!plan->after) return 0;
    PyObject *result = py->PyObject_CallFunctionObjArgs(plan->after, NULL);
    int failed = !result;
    release(py, &result);
    return failed ? -1 : 0;
}

/* Read the Float64 values of vr into `into`, or write them from `from` (the other NULL), by their
 * plan if they have one: 1 with the result in *outcome, else 0 (the getter or setter answers).
 * Called with the GIL held. */
static int by_plan(PythonSlave *slave, ValueType type, const unsigned int *vr, size_t n_vr, size_t n_values,
                   double *into, const double *from, SlaveResult *outcome) {
    const Plan *plan = type == VALUE_FLOAT64 && n_values == n_vr ? plan_of(slave, vr, n_vr, from != NULL) : NULL;
    if (!plan) return 0;
    int failed = from ? write_by_plan(slave, plan, from) : read_by_plan(slave, plan, into);
    *outcome = failed ? fail(slave, from ? slave->set_float_name : slave->get_float_name) : SLAVE_OK;
    if (!failed) drain_log(slave);
    return 1;
}

SlaveResult slave_get(PythonSlave *slave, ValueType type, const unsigned int *vr, size_t n_vr, void *values,
                      size_t n_values) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    SlaveResult outcome;
    if (by_plan(slave, type, vr, n_vr, n_values, values, NULL, &outcome)) {
        py->PyGILState_Release(gil);
        return outcome;
    }
    char buffer[32];
    const char *name;
    PyObject *method = accessor(slave, "get_", type, slave->get_float, slave->get_float_name, buffer, sizeof buffer,
                                &name);
    outcome = get_values(slave, method, name, vr, n_vr, NULL, converters[type], values, n_values,
                         type == VALUE_STRING ? &slave->strings : NULL);
    release(py, &method);
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_set(PythonSlave *slave, ValueType type, const unsigned int *vr, size_t n_vr, const void *values,
                      size_t n_values) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    SlaveResult outcome;
    if (by_plan(slave, type, vr, n_vr, n_values, NULL, values, &outcome)) {
        py->PyGILState_Release(gil);
        return outcome;
    }
    char buffer[32];
    const char *name;
    PyObject *method = accessor(slave, "set_", type, slave->set_float, slave->set_float_name, buffer, sizeof buffer,
                                &name);
    PyObject *vrs = vr_tuple(py, vr, n_vr);
    PyObject *list = py->PyList_New((Py_ssize_t)n_values);
    for (size_t i = 0; list && i < n_values; i++) {
        PyObject *item = makers[type](py, i, values);
        if (!item || py->PyList_SetItem(list, (Py_ssize_t)i, item) != 0) release(py, &list);
    }
    PyObject *result = method && vrs && list ? py->PyObject_CallFunctionObjArgs(method, vrs, list, NULL) : NULL;
    release(py, &method);
    release(py, &vrs);
    release(py, &list);
    outcome = finish(slave, result, name);
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_get_output_derivatives(PythonSlave *slave, const unsigned int *vr, size_t n_vr,
                                         const int32_t *orders, double *values, size_t n_values) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    PyObject *method = py->PyObject_GetAttrString(slave->instance, "get_output_derivatives");
    PyObject *order_list = py->PyList_New((Py_ssize_t)n_vr);
    for (size_t i = 0; order_list && i < n_vr; i++) {
        PyObject *item = from_int32(py, i, orders);
        if (!item || py->PyList_SetItem(order_list, (Py_ssize_t)i, item) != 0) release(py, &order_list);
    }
    SlaveResult outcome = order_list ? get_values(slave, method, "get_output_derivatives", vr, n_vr, order_list,
                                                  to_double, values, n_values, NULL)
                                     : fail(slave, "out of memory");
    release(py, &order_list);
    release(py, &method);
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_get_state(PythonSlave *slave, void **state) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    SlaveResult outcome = keep_state(slave, call_method(slave, "_get_fmu_state", NULL), "_get_fmu_state failed",
                                     state);
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_set_state(PythonSlave *slave, void *state) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    forget_plans(slave);
    SlaveResult outcome = finish(slave, call_method(slave, "_set_fmu_state", (PyObject *)state),
                                 "_set_fmu_state failed");
    py->PyGILState_Release(gil);
    return outcome;
}

void slave_free_state(PythonSlave *slave, void *state) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    py->Py_DecRef((PyObject *)state);
    py->PyGILState_Release(gil);
}

SlaveResult slave_serialize_state(PythonSlave *slave, void *state, const char **bytes, size_t *size) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    PyObject *result = call_method(slave, "_fmu_state_to_bytes", (PyObject *)state);
    char *buffer = NULL;
    Py_ssize_t length = 0;
    SlaveResult outcome;
    if (!result || py->PyBytes_AsStringAndSize(result, &buffer, &length) != 0) {
        release(py, &result);
        outcome = fail(slave, "_fmu_state_to_bytes returned no bytes");
    } else {
        release(py, &slave->serialized);
        slave->serialized = result;
        *bytes = buffer;
        *size = (size_t)length;
        drain_log(slave);
        outcome = SLAVE_OK;
    }
    py->PyGILState_Release(gil);
    return outcome;
}

SlaveResult slave_deserialize_state(PythonSlave *slave, const char *bytes, size_t size, void **state) {
    const PythonApi *py = slave->py;
    PyGILState_STATE gil = py->PyGILState_Ensure();
    PyObject *data = py->PyBytes_FromStringAndSize(bytes, (Py_ssize_t)size);
    PyObject *result = data ? call_method(slave, "_fmu_state_from_bytes", data) : NULL;
    release(py, &data);
    SlaveResult outcome = keep_state(slave, result, "_fmu_state_from_bytes failed", state);
    py->PyGILState_Release(gil);
    return outcome;
}
