/* One pythonfmu slave object driven from C: the FMI-version-independent half of the binary.
 *
 * The slave class is the FMU's pythonfmu ``Fmi2Slave`` subclass, named in resources/native.cfg
 * (`module`, `class`). The methods called are pythonfmu's own: setup_experiment,
 * enter_initialization_mode, exit_initialization_mode, do_step, terminate, get_/set_real,
 * _integer, _boolean, _string, _get_fmu_state, _set_fmu_state, _fmu_state_to_bytes,
 * _fmu_state_from_bytes. After every call the slave's log queue is handed to the log function.
 *
 * No Python exception destroys the slave: a method that raises returns SLAVE_FAILED after
 * logging, at error status, "<instance>: <ExceptionType>: <text>"; the slave stays usable.
 * Every function takes and releases the GIL itself.
 */
#ifndef COSIM_PYTHON_SLAVE_H
#define COSIM_PYTHON_SLAVE_H

#include "python_runtime.h"

/* Log statuses: the values of fmi2Status and fmi3Status alike. */
enum { LOG_OK = 0, LOG_WARNING = 1, LOG_DISCARD = 2, LOG_ERROR = 3, LOG_FATAL = 4 };

typedef void (*slave_log_fn)(void *context, int status, const char *category, const char *message);

typedef enum {
    SLAVE_OK,      /* the method returned normally (do_step: returned a true value) */
    SLAVE_REFUSED, /* do_step returned a false value: the step was refused */
    SLAVE_FAILED   /* the method raised (or a value could not be converted); logged */
} SlaveResult;

typedef struct PythonSlave PythonSlave;

/* Start Python if needed and instantiate the slave class; NULL with a reason in error. */
COSIM_HIDDEN PythonSlave *slave_new(const char *resources_dir, const char *instance_name, int visible,
                                    slave_log_fn log, void *log_context, char *error, size_t error_size);
/* Release the slave's Python objects (each exactly once) and the struct. */
COSIM_HIDDEN void slave_free(PythonSlave *slave);
/* A fresh slave object in place of the current one (fmi2Reset). */
COSIM_HIDDEN SlaveResult slave_reset(PythonSlave *slave);

COSIM_HIDDEN SlaveResult slave_setup_experiment(PythonSlave *slave, double start, int has_stop, double stop,
                                                int has_tolerance, double tolerance);
COSIM_HIDDEN SlaveResult slave_call(PythonSlave *slave, const char *method); /* no arguments */
COSIM_HIDDEN SlaveResult slave_do_step(PythonSlave *slave, double t, double h);

COSIM_HIDDEN SlaveResult slave_get_real(PythonSlave *slave, const unsigned int *vr, size_t n, double *values);
COSIM_HIDDEN SlaveResult slave_set_real(PythonSlave *slave, const unsigned int *vr, size_t n, const double *values);
COSIM_HIDDEN SlaveResult slave_get_integer(PythonSlave *slave, const unsigned int *vr, size_t n, int *values);
COSIM_HIDDEN SlaveResult slave_set_integer(PythonSlave *slave, const unsigned int *vr, size_t n, const int *values);
COSIM_HIDDEN SlaveResult slave_get_boolean(PythonSlave *slave, const unsigned int *vr, size_t n, int *values);
COSIM_HIDDEN SlaveResult slave_set_boolean(PythonSlave *slave, const unsigned int *vr, size_t n, const int *values);
/* The strings stay valid until the next slave_get_string or slave_free. */
COSIM_HIDDEN SlaveResult slave_get_string(PythonSlave *slave, const unsigned int *vr, size_t n, const char **values);
COSIM_HIDDEN SlaveResult slave_set_string(PythonSlave *slave, const unsigned int *vr, size_t n,
                                          const char *const *values);

/* FMU states are opaque handles owning one Python object each. */
COSIM_HIDDEN SlaveResult slave_get_state(PythonSlave *slave, void **state);
COSIM_HIDDEN SlaveResult slave_set_state(PythonSlave *slave, void *state);
COSIM_HIDDEN void slave_free_state(PythonSlave *slave, void *state);
/* The serialised state: *bytes and *size stay valid until the next call of it or slave_free. */
COSIM_HIDDEN SlaveResult slave_serialize_state(PythonSlave *slave, void *state, const char **bytes, size_t *size);
COSIM_HIDDEN SlaveResult slave_deserialize_state(PythonSlave *slave, const char *bytes, size_t size, void **state);

/* Log a message of the FMU's own (not from Python), e.g. a refused call. */
COSIM_HIDDEN void slave_log(PythonSlave *slave, int status, const char *message);

#endif
