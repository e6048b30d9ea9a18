/* orchestrator.master._step_loop: the fixed-step loop of orchestrator/master/native_loop.py in C.
 *
 * run(slaves, actions, starts, sizes, out, done) -> None or (kind, index, status, time)
 *
 * Each FMU is FMI 2.0 or 3.0 (its `edition`, 2 or 3): the calls are fmi2DoStep, fmi2GetReal and
 * fmi2SetReal, or fmi3DoStep, fmi3GetFloat64 and fmi3SetFloat64.
 *
 * slaves:  a sequence of (edition, doStep address, instance address, noSetFMUStatePriorToCurrentPoint)
 * actions: the exchange after each step, in order, each (kind, edition, instance address, function
 *          address, value references (uint32 buffer), columns (int64 buffer), factors, offsets, last
 *          (float64 buffers; None for a read)):
 *          kind 0, read:  get the references' values; value k goes to row[columns[k]];
 *          kind 1, write: set factors[k] * row[columns[k]] + offsets[k], unless every value equals
 *                         last[k] (what the master set last; NaN never does), then last = them.
 *          One value per column; FMI 3.0 arrays count as their elements (nValues = the columns).
 * starts, sizes: float64, one per step: step i is doStep(instance, starts[i], sizes[i], ...) of every
 *          slave, then the actions with row = out[i] (out: float64, steps x width, C order; each row
 *          starts NaN).
 * done:    int64 buffer of one: the steps completed so far (kept up to date, also when the call raises).
 *
 * Returns None when every step ran, or (kind, index, status, time) for the first call that failed:
 * kind 0 a doStep that returned more than a warning (index: the slave), 1 the read or 2 the write of
 * action index that did, 3 an fmi3DoStep that set eventHandlingNeeded (status bit 1),
 * terminateSimulation (2) or earlyReturn (4), with its lastSuccessfulTime as time (else 0).
 * Between steps it runs Python's signal handlers: Ctrl-C raises there (done tells how far it got).
 * The GIL is released around every FMI call, as ctypes releases it. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef void *Component;
typedef int (*DoStep2)(Component, double, double, int);
typedef int (*GetReal2)(Component, const uint32_t *, size_t, double *);
typedef int (*SetReal2)(Component, const uint32_t *, size_t, const double *);
typedef int (*DoStep3)(Component, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*GetFloat64)(Component, const uint32_t *, size_t, double *, size_t);
typedef int (*SetFloat64)(Component, const uint32_t *, size_t, const double *, size_t);

enum { READ = 0, WRITE = 1 };
enum { FAIL_DO_STEP = 0, FAIL_READ = 1, FAIL_WRITE = 2, FAIL_STEP_FLAGS = 3 };
#define MAX_OK_STATUS 1 /* fmi2OK / fmi3OK, fmi2Warning / fmi3Warning */

typedef struct {
    int edition;
    void *do_step;
    Component component;
    int no_prior;
} Slave;

typedef struct {
    int kind, edition;
    Component component;
    void *function;
    Py_buffer refs, columns, factors, offsets, last;
    size_t n_refs, n;
    double *values; /* n: what is read, or what is set */
} Action;

typedef struct {
    Slave *slaves;
    Py_ssize_t n_slaves;
    Action *actions;
    Py_ssize_t n_actions;
} Plan;

static void *address(PyObject *number) {
    return PyLong_AsVoidPtr(number);
}

static int check_edition(int edition) {
    if (edition == 2 || edition == 3)
        return 0;
    PyErr_Format(PyExc_ValueError, "step loop: FMI edition %d is neither 2 nor 3", edition);
    return -1;
}

/* A buffer of `count` items of `itemsize` bytes (count < 0: any count), C-contiguous. */
static int get_buffer(PyObject *object, Py_buffer *view, Py_ssize_t itemsize, Py_ssize_t count, int writable,
                      const char *what) {
    if (PyObject_GetBuffer(object, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    if (view->itemsize != itemsize || (count >= 0 && view->len != count * itemsize)) {
        PyErr_Format(PyExc_ValueError, "step loop: %s has items of %zd bytes, %zd bytes in all (expected %zd-byte "
                     "items)", what, view->itemsize, view->len, itemsize);
        PyBuffer_Release(view);
        view->obj = NULL;
        return -1;
    }
    return 0;
}

static void release_plan(Plan *plan) {
    for (Py_ssize_t a = 0; a < plan->n_actions; a++) {
        Action *action = &plan->actions[a];
        Py_buffer *views[] = {&action->refs, &action->columns, &action->factors, &action->offsets, &action->last};
        for (size_t v = 0; v < sizeof views / sizeof views[0]; v++)
            if (views[v]->obj != NULL)
                PyBuffer_Release(views[v]);
        free(action->values);
    }
    free(plan->actions);
    free(plan->slaves);
}

static int read_slaves(PyObject *sequence, Plan *plan) {
    PyObject *items = PySequence_Fast(sequence, "step loop: slaves must be a sequence");
    if (items == NULL)
        return -1;
    plan->n_slaves = PySequence_Fast_GET_SIZE(items);
    plan->slaves = calloc((size_t)plan->n_slaves + 1, sizeof(Slave));
    if (plan->slaves == NULL) {
        Py_DECREF(items);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t s = 0; s < plan->n_slaves; s++) {
        PyObject *do_step, *component;
        int edition, no_prior;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(items, s), "iOOp;step loop: a slave is (edition, doStep, "
                              "instance, no_prior)", &edition, &do_step, &component, &no_prior) ||
            check_edition(edition) < 0) {
            Py_DECREF(items);
            return -1;
        }
        plan->slaves[s].edition = edition;
        plan->slaves[s].do_step = address(do_step);
        plan->slaves[s].component = address(component);
        plan->slaves[s].no_prior = no_prior;
        if (PyErr_Occurred()) {
            Py_DECREF(items);
            return -1;
        }
    }
    Py_DECREF(items);
    return 0;
}

static int read_action(PyObject *tuple, Action *action, Py_ssize_t width) {
    PyObject *component, *function, *refs, *columns, *factors, *offsets, *last;
    if (!PyArg_ParseTuple(tuple, "iiOOOOOOO;step loop: an action is (kind, edition, instance, function, refs, "
                          "columns, factors, offsets, last)", &action->kind, &action->edition, &component, &function,
                          &refs, &columns, &factors, &offsets, &last) ||
        check_edition(action->edition) < 0)
        return -1;
    if (action->kind != READ && action->kind != WRITE) {
        PyErr_Format(PyExc_ValueError, "step loop: action kind %d is neither 0 (read) nor 1 (write)", action->kind);
        return -1;
    }
    action->component = address(component);
    action->function = address(function);
    if (PyErr_Occurred())
        return -1;
    if (get_buffer(refs, &action->refs, sizeof(uint32_t), -1, 0, "refs") < 0 ||
        get_buffer(columns, &action->columns, sizeof(int64_t), -1, 0, "columns") < 0)
        return -1;
    action->n_refs = (size_t)(action->refs.len / (Py_ssize_t)sizeof(uint32_t));
    action->n = (size_t)(action->columns.len / (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t n = (Py_ssize_t)action->n;
    if (action->edition == 2 ? action->n != action->n_refs : action->n < action->n_refs) {
        PyErr_Format(PyExc_ValueError, "step loop: %zd values for %zd value references", n, (Py_ssize_t)action->n_refs);
        return -1;
    }
    const int64_t *cols = action->columns.buf;
    for (Py_ssize_t k = 0; k < n; k++)
        if (cols[k] < 0 || cols[k] >= width) {
            PyErr_Format(PyExc_ValueError, "step loop: column %lld outside the row of %zd", (long long)cols[k], width);
            return -1;
        }
    if (action->kind == WRITE && (get_buffer(factors, &action->factors, sizeof(double), n, 0, "factors") < 0 ||
                                  get_buffer(offsets, &action->offsets, sizeof(double), n, 0, "offsets") < 0 ||
                                  get_buffer(last, &action->last, sizeof(double), n, 1, "last") < 0))
        return -1;
    action->values = calloc(action->n + 1, sizeof(double));
    if (action->values == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

static int read_actions(PyObject *sequence, Plan *plan, Py_ssize_t width) {
    PyObject *items = PySequence_Fast(sequence, "step loop: actions must be a sequence");
    if (items == NULL)
        return -1;
    Py_ssize_t count = PySequence_Fast_GET_SIZE(items);
    plan->actions = calloc((size_t)count + 1, sizeof(Action));
    if (plan->actions == NULL) {
        Py_DECREF(items);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t a = 0; a < count; a++) {
        plan->n_actions = a + 1; /* released by release_plan, also when this one fails half-read */
        if (read_action(PySequence_Fast_GET_ITEM(items, a), &plan->actions[a], width) < 0) {
            Py_DECREF(items);
            return -1;
        }
    }
    Py_DECREF(items);
    return 0;
}

/* The action's FMI call, a get or a set of its values, with the GIL released: its status. */
static int fmi_call(const Action *action) {
    const uint32_t *refs = action->refs.buf;
    int status;
    Py_BEGIN_ALLOW_THREADS
    if (action->kind == READ)
        status = action->edition == 2
                     ? ((GetReal2)action->function)(action->component, refs, action->n, action->values)
                     : ((GetFloat64)action->function)(action->component, refs, action->n_refs, action->values,
                                                      action->n);
    else
        status = action->edition == 2
                     ? ((SetReal2)action->function)(action->component, refs, action->n, action->values)
                     : ((SetFloat64)action->function)(action->component, refs, action->n_refs, action->values,
                                                      action->n);
    Py_END_ALLOW_THREADS
    return status;
}

/* The exchange after a step into `row`: -1 if every call succeeded, else the failing action (its status in
 * *status). */
static Py_ssize_t exchange(const Plan *plan, double *row, Py_ssize_t width, int *status) {
    for (Py_ssize_t k = 0; k < width; k++)
        row[k] = NAN;
    for (Py_ssize_t a = 0; a < plan->n_actions; a++) {
        const Action *action = &plan->actions[a];
        const int64_t *cols = action->columns.buf;
        double *values = action->values;
        size_t n = action->n;
        if (action->kind == WRITE) {
            const double *factors = action->factors.buf, *offsets = action->offsets.buf, *last = action->last.buf;
            int changed = 0;
            for (size_t k = 0; k < n; k++) {
                values[k] = factors[k] * row[cols[k]] + offsets[k];
                changed |= !(values[k] == last[k]);
            }
            if (!changed)
                continue;
        }
        *status = fmi_call(action);
        if (*status > MAX_OK_STATUS)
            return a;
        if (action->kind == READ)
            for (size_t k = 0; k < n; k++)
                row[cols[k]] = values[k];
        else
            memcpy(action->last.buf, values, n * sizeof(double));
    }
    return -1;
}

static PyObject *failure(int kind, Py_ssize_t index, int status, double time) {
    return Py_BuildValue("(inid)", kind, index, status, time);
}

/* doStep of one slave: its status, and for FMI 3.0 the flags it set (bits as in FAIL_STEP_FLAGS) and
 * its lastSuccessfulTime. */
static int do_step(const Slave *slave, double t, double h, int *flags, double *last_time) {
    int status;
    *flags = 0;
    *last_time = 0.0;
    if (slave->edition == 2) {
        Py_BEGIN_ALLOW_THREADS
        status = ((DoStep2)slave->do_step)(slave->component, t, h, slave->no_prior);
        Py_END_ALLOW_THREADS
        return status;
    }
    bool event = false, terminate = false, early = false;
    Py_BEGIN_ALLOW_THREADS
    status = ((DoStep3)slave->do_step)(slave->component, t, h, slave->no_prior != 0, &event, &terminate, &early,
                                       last_time);
    Py_END_ALLOW_THREADS
    *flags = (event ? 1 : 0) | (terminate ? 2 : 0) | (early ? 4 : 0);
    return status;
}

static PyObject *run(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *slaves, *actions, *starts_object, *sizes_object, *out_object, *done_object;
    if (!PyArg_ParseTuple(args, "OOOOOO:run", &slaves, &actions, &starts_object, &sizes_object, &out_object,
                          &done_object))
        return NULL;
    Py_buffer starts = {0}, sizes = {0}, out = {0}, done = {0};
    Plan plan = {0};
    PyObject *result = NULL;
    if (get_buffer(starts_object, &starts, sizeof(double), -1, 0, "starts") < 0)
        goto end;
    Py_ssize_t steps = starts.len / (Py_ssize_t)sizeof(double);
    if (get_buffer(sizes_object, &sizes, sizeof(double), steps, 0, "sizes") < 0 ||
        get_buffer(out_object, &out, sizeof(double), -1, 1, "out") < 0 ||
        get_buffer(done_object, &done, sizeof(int64_t), 1, 1, "done") < 0)
        goto end;
    if (out.ndim != 2 || out.shape[0] != steps) {
        PyErr_Format(PyExc_ValueError, "step loop: out must be a table of %zd rows", steps);
        goto end;
    }
    Py_ssize_t width = out.shape[1];
    if (read_slaves(slaves, &plan) < 0 || read_actions(actions, &plan, width) < 0)
        goto end;
    const double *t0 = starts.buf, *h = sizes.buf;
    double *rows = out.buf;
    int64_t *completed = done.buf;
    *completed = 0;
    for (Py_ssize_t i = 0; i < steps; i++) {
        int status = 0, flags = 0;
        double last_time = 0.0;
        for (Py_ssize_t s = 0; s < plan.n_slaves; s++) {
            status = do_step(&plan.slaves[s], t0[i], h[i], &flags, &last_time);
            if (status > MAX_OK_STATUS || flags) {
                result = status > MAX_OK_STATUS ? failure(FAIL_DO_STEP, s, status, 0.0)
                                                : failure(FAIL_STEP_FLAGS, s, flags, last_time);
                goto end;
            }
        }
        Py_ssize_t failed = exchange(&plan, rows + i * width, width, &status);
        if (failed >= 0) {
            result = failure(plan.actions[failed].kind == READ ? FAIL_READ : FAIL_WRITE, failed, status, 0.0);
            goto end;
        }
        *completed = i + 1;
        if (PyErr_CheckSignals() < 0)
            goto end;
    }
    result = Py_NewRef(Py_None);
end:
    release_plan(&plan);
    Py_buffer *views[] = {&starts, &sizes, &out, &done};
    for (size_t v = 0; v < sizeof views / sizeof views[0]; v++)
        if (views[v]->obj != NULL)
            PyBuffer_Release(views[v]);
    return result;
}

static PyMethodDef methods[] = {
    {"run", run, METH_VARARGS,
     "run(slaves, actions, starts, sizes, out, done): the fixed-step loop (see step_loop.c); None, or "
     "(kind, index, status, time) of the first FMI call that failed"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "orchestrator.master._step_loop",
    "The master's fixed-step loop over FMI calls in C (orchestrator.master.native_loop).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__step_loop(void) {
    return PyModule_Create(&module);
}
