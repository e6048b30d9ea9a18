/* Finding, loading and starting the CPython interpreter (see python_runtime.h). */
#define _GNU_SOURCE /* RTLD_DEFAULT */
#include "python_runtime.h"

#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* One table per loaded copy of this binary, filled once under the lock, read-only afterwards:
 * it describes the process's single interpreter, which every instance shares by nature. */
static pthread_mutex_t start_lock = PTHREAD_MUTEX_INITIALIZER;
static PythonApi api_table;
static int api_ready;

const PythonApi *python_api(void) { return api_ready ? &api_table : NULL; }

static void set_error(char *error, size_t size, const char *fmt, const char *a, const char *b) {
    snprintf(error, size, fmt, a, b);
}

int native_config(const char *resources_dir, const char *key, char *value, size_t value_size) {
    char path[4096];
    snprintf(path, sizeof path, "%s/native.cfg", resources_dir);
    FILE *file = fopen(path, "r");
    if (!file) return -1;
    char line[8192];
    size_t key_len = strlen(key);
    int found = -1;
    while (found != 0 && fgets(line, sizeof line, file)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (strncmp(line, key, key_len) != 0) continue;
        const char *rest = line + key_len;
        while (*rest == ' ') rest++;
        if (*rest != '=') continue;
        rest++;
        while (*rest == ' ') rest++;
        if (strlen(rest) < value_size) {
            strcpy(value, rest);
            found = 0;
        }
    }
    fclose(file);
    return found;
}

/* The setting from the environment variable, else from native.cfg; 0, or -1 if neither. */
static int setting(const char *env_name, const char *resources_dir, const char *key, char *value, size_t size) {
    const char *from_env = getenv(env_name);
    if (from_env && *from_env) {
        if (strlen(from_env) >= size) return -1;
        strcpy(value, from_env);
        return 0;
    }
    return native_config(resources_dir, key, value, size);
}

#define RESOLVE(name)                                                                    \
    do {                                                                                 \
        *(void **)(&api_table.name) = dlsym(scope, #name);                               \
        if (!api_table.name) {                                                           \
            set_error(error, error_size, "libpython lacks %s%s", #name, "");             \
            return -1;                                                                   \
        }                                                                                \
    } while (0)

static int resolve_all(void *scope, char *error, size_t error_size) {
    RESOLVE(Py_IsInitialized);
    RESOLVE(Py_InitializeEx);
    RESOLVE(PyEval_SaveThread);
    RESOLVE(PyGILState_Ensure);
    RESOLVE(PyGILState_Release);
    RESOLVE(Py_IncRef);
    RESOLVE(Py_DecRef);
    RESOLVE(PyImport_ImportModule);
    RESOLVE(PyObject_GetAttrString);
    RESOLVE(PyObject_GetAttr);
    RESOLVE(PyObject_SetAttr);
    RESOLVE(PyObject_Call);
    RESOLVE(PyObject_CallFunctionObjArgs);
    RESOLVE(PyObject_IsTrue);
    RESOLVE(PyObject_Str);
    RESOLVE(PyTuple_New);
    RESOLVE(PyTuple_SetItem);
    RESOLVE(PyTuple_GetItem);
    RESOLVE(PyTuple_Size);
    RESOLVE(PySequence_Size);
    RESOLVE(PySequence_GetItem);
    RESOLVE(PyList_New);
    RESOLVE(PyList_SetItem);
    RESOLVE(PyList_GetItem);
    RESOLVE(PyList_Size);
    RESOLVE(PyList_Insert);
    RESOLVE(PyList_SetSlice);
    RESOLVE(PySequence_Contains);
    RESOLVE(PyFloat_FromDouble);
    RESOLVE(PyFloat_AsDouble);
    RESOLVE(PyLong_FromLong);
    RESOLVE(PyLong_FromUnsignedLong);
    RESOLVE(PyLong_AsLong);
    RESOLVE(PyLong_FromLongLong);
    RESOLVE(PyLong_FromUnsignedLongLong);
    RESOLVE(PyLong_AsLongLong);
    RESOLVE(PyLong_AsUnsignedLongLong);
    RESOLVE(PyBool_FromLong);
    RESOLVE(PyUnicode_FromString);
    RESOLVE(PyUnicode_AsUTF8);
    RESOLVE(PyBytes_FromStringAndSize);
    RESOLVE(PyBytes_AsStringAndSize);
    RESOLVE(PyDict_New);
    RESOLVE(PyDict_SetItemString);
    RESOLVE(PyErr_Occurred);
    RESOLVE(PyErr_Fetch);
    RESOLVE(PyErr_NormalizeException);
    RESOLVE(PyErr_Clear);
    RESOLVE(PySys_GetObject);
    api_table.None = (PyObject *)dlsym(scope, "_Py_NoneStruct");
    if (!api_table.None) {
        set_error(error, error_size, "libpython lacks %s%s", "_Py_NoneStruct", "");
        return -1;
    }
    return 0;
}

/* Put each directory of the path list `dirs` (':'-separated) at the front of sys.path, in
 * order. Called with the GIL held, right after Py_InitializeEx. */
static int prepend_site_packages(const char *dirs, char *error, size_t error_size) {
    const PythonApi *py = &api_table;
    PyObject *sys_path = py->PySys_GetObject("path"); /* borrowed */
    if (!sys_path) {
        set_error(error, error_size, "Python has no sys.path%s%s", "", "");
        return -1;
    }
    char buffer[8192];
    if (strlen(dirs) >= sizeof buffer) {
        set_error(error, error_size, "site-packages list too long: %.200s%s", dirs, "");
        return -1;
    }
    strcpy(buffer, dirs);
    Py_ssize_t index = 0;
    for (char *save = NULL, *dir = strtok_r(buffer, ":", &save); dir; dir = strtok_r(NULL, ":", &save)) {
        PyObject *item = py->PyUnicode_FromString(dir);
        int failed = !item || py->PyList_Insert(sys_path, index++, item) != 0;
        if (item) py->Py_DecRef(item);
        if (failed) {
            py->PyErr_Clear();
            set_error(error, error_size, "cannot put %.1000s on sys.path%s", dir, "");
            return -1;
        }
    }
    return 0;
}

static int start_locked(const char *resources_dir, char *error, size_t error_size) {
    int (*is_initialized)(void) = NULL;
    *(void **)(&is_initialized) = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    void *scope = RTLD_DEFAULT;
    if (!is_initialized) { /* no libpython in the process: open the recorded one */
        char library[4096];
        if (setting("COSIM_FMU_PYTHON_LIBRARY", resources_dir, "python_library", library, sizeof library) != 0) {
            set_error(error, error_size, "no libpython to load: set COSIM_FMU_PYTHON_LIBRARY "
                      "(%s/native.cfg records none)%s", resources_dir, "");
            return -1;
        }
        scope = dlopen(library, RTLD_NOW | RTLD_GLOBAL);
        if (!scope) {
            set_error(error, error_size, "cannot load libpython (%.1000s); set COSIM_FMU_PYTHON_LIBRARY "
                      "to the shared library of a Python 3 with numpy and scipy: %.1000s", library, dlerror());
            return -1;
        }
    }
    if (resolve_all(scope, error, error_size) != 0) return -1;
    if (api_table.Py_IsInitialized()) return 0; /* the host's interpreter: use it as it is */

    api_table.Py_InitializeEx(0); /* 0: leave the host's signal handlers alone */
    char site_packages[8192];
    if (setting("COSIM_FMU_SITE_PACKAGES", resources_dir, "site_packages", site_packages,
                sizeof site_packages) == 0
        && prepend_site_packages(site_packages, error, error_size) != 0) {
        api_table.PyEval_SaveThread();
        return -1;
    }
    /* Release the GIL this thread holds after initialisation: every entry point takes it with
     * PyGILState_Ensure, from whichever thread the host calls. */
    api_table.PyEval_SaveThread();
    return 0;
}

int python_start(const char *resources_dir, char *error, size_t error_size) {
    pthread_mutex_lock(&start_lock);
    int result = api_ready ? 0 : start_locked(resources_dir, error, error_size);
    if (result == 0) api_ready = 1;
    pthread_mutex_unlock(&start_lock);
    return result;
}
