/* The CPython interpreter an FMU binary runs its slave in, reached without linking libpython.
 *
 * Every C-API function the bridge calls is resolved at run time (dlsym) into one table, so the
 * binary has no undefined Python symbol and loads into any host. Which interpreter:
 *  - the host's own, when the process already has libpython in its global symbol scope (a
 *    Python host such as FMPy, or a host that preloaded libpython); it is initialised here if
 *    nobody did;
 *  - otherwise the shared library recorded in the FMU's resources/native.cfg (or named by
 *    COSIM_FMU_PYTHON_LIBRARY), opened RTLD_NOW | RTLD_GLOBAL and initialised here, with the
 *    recorded site-packages (or COSIM_FMU_SITE_PACKAGES) put first on sys.path.
 * An interpreter started here is never finalised: extension modules (numpy, scipy) do not
 * survive Py_Finalize, and the process's exit needs no Python clean-up.
 *
 * Version-independent: shared by the FMI 2.0 and FMI 3.0 entry points.
 */
#ifndef COSIM_PYTHON_RUNTIME_H
#define COSIM_PYTHON_RUNTIME_H

#include <stddef.h>
#include <sys/types.h>

#define COSIM_HIDDEN __attribute__((visibility("hidden")))

typedef struct _object PyObject; /* opaque: no Python header is needed */
typedef ssize_t Py_ssize_t;
typedef int PyGILState_STATE;

/* The C-API functions used, by their CPython names. */
typedef struct {
    int (*Py_IsInitialized)(void);
    void (*Py_InitializeEx)(int);
    void *(*PyEval_SaveThread)(void);
    PyGILState_STATE (*PyGILState_Ensure)(void);
    void (*PyGILState_Release)(PyGILState_STATE);
    void (*Py_IncRef)(PyObject *);
    void (*Py_DecRef)(PyObject *);
    PyObject *(*PyImport_ImportModule)(const char *);
    PyObject *(*PyObject_GetAttrString)(PyObject *, const char *);
    PyObject *(*PyObject_GetAttr)(PyObject *, PyObject *);
    int (*PyObject_SetAttr)(PyObject *, PyObject *, PyObject *);
    PyObject *(*PyObject_Call)(PyObject *, PyObject *, PyObject *);
    PyObject *(*PyObject_CallFunctionObjArgs)(PyObject *, ...);
    int (*PyObject_IsTrue)(PyObject *);
    PyObject *(*PyObject_Str)(PyObject *);
    PyObject *(*PyTuple_New)(Py_ssize_t);
    int (*PyTuple_SetItem)(PyObject *, Py_ssize_t, PyObject *);
    PyObject *(*PyTuple_GetItem)(PyObject *, Py_ssize_t);
    Py_ssize_t (*PyTuple_Size)(PyObject *);
    Py_ssize_t (*PySequence_Size)(PyObject *);
    PyObject *(*PySequence_GetItem)(PyObject *, Py_ssize_t);
    PyObject *(*PyList_New)(Py_ssize_t);
    int (*PyList_SetItem)(PyObject *, Py_ssize_t, PyObject *);
    PyObject *(*PyList_GetItem)(PyObject *, Py_ssize_t);
    Py_ssize_t (*PyList_Size)(PyObject *);
    int (*PyList_Insert)(PyObject *, Py_ssize_t, PyObject *);
    int (*PyList_SetSlice)(PyObject *, Py_ssize_t, Py_ssize_t, PyObject *);
    int (*PySequence_Contains)(PyObject *, PyObject *);
    PyObject *(*PyFloat_FromDouble)(double);
    double (*PyFloat_AsDouble)(PyObject *);
    PyObject *(*PyLong_FromLong)(long);
    PyObject *(*PyLong_FromUnsignedLong)(unsigned long);
    long (*PyLong_AsLong)(PyObject *);
    PyObject *(*PyLong_FromLongLong)(long long);
    PyObject *(*PyLong_FromUnsignedLongLong)(unsigned long long);
    long long (*PyLong_AsLongLong)(PyObject *);
    unsigned long long (*PyLong_AsUnsignedLongLong)(PyObject *);
    PyObject *(*PyBool_FromLong)(long);
    PyObject *(*PyUnicode_FromString)(const char *);
    const char *(*PyUnicode_AsUTF8)(PyObject *);
    PyObject *(*PyBytes_FromStringAndSize)(const char *, Py_ssize_t);
    int (*PyBytes_AsStringAndSize)(PyObject *, char **, Py_ssize_t *);
    PyObject *(*PyDict_New)(void);
    int (*PyDict_SetItemString)(PyObject *, const char *, PyObject *);
    PyObject *(*PyErr_Occurred)(void);
    void (*PyErr_Fetch)(PyObject **, PyObject **, PyObject **);
    void (*PyErr_NormalizeException)(PyObject **, PyObject **, PyObject **);
    void (*PyErr_Clear)(void);
    PyObject *(*PySys_GetObject)(const char *);
    PyObject *None; /* the data symbol _Py_NoneStruct, also resolved by dlsym */
} PythonApi;

/* The table, once python_start() succeeded (NULL before). */
COSIM_HIDDEN const PythonApi *python_api(void);

/* Make sure an interpreter runs in this process (see above); resources_dir is the FMU's
 * resources folder (its native.cfg). Returns 0, or -1 with a one-line reason in error. */
COSIM_HIDDEN int python_start(const char *resources_dir, char *error, size_t error_size);

/* Read `key = value` from resources_dir/native.cfg into value; 0, or -1 if absent. */
COSIM_HIDDEN int native_config(const char *resources_dir, const char *key, char *value, size_t value_size);

#endif
