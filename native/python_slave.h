/* One pythonfmu or pythonfmu3 slave object driven from C: the FMI-version-independent half of
 * the binary.
 *
 * The slave class is the FMU's pythonfmu ``Fmi2Slave`` or pythonfmu3 ``Fmi3Slave`` subclass,
 * named in resources/native.cfg (`module`, `class`), instantiated as those packages' binaries do
 * (instance_name, resources, visible, logger=None). The methods called are the package's own,
 * named by the FMI version (slave_method_names): setup_experiment, enter_initialization_mode,
 * exit_initialization_mode, do_step, terminate, the getters and setters of each type (a FLAT
 * list: an array variable contributes all its elements), _get_fmu_state, _set_fmu_state,
 * _fmu_state_to_bytes, _fmu_state_from_bytes; and, where the slave has them,
 * enter_configuration_mode, exit_configuration_mode and get_output_derivatives(vrs, orders).
 * After every call the slave's log queue is handed to the log function.
 *
 * Float64 values without a Python call: a slave may have value_plan(vrs, write) (our models,
 * fmus/model_base.py) returning, for a tuple of value references, None (the getter or setter
 * answers) or (names, after): reading (write False) or writing those variables is getting or
 * setting the slave's attributes `names` (then calling `after()` once, if not None). The plan
 * of each value-reference array is learnt on its first get or set and kept (a few per
 * instance) until any call other than a get, a set, do_step, get_output_derivatives or a
 * state get / serialise.
 *
 * No Python exception destroys the slave: a method that raises returns SLAVE_FAILED after
 * logging, at error status, "<instance>: <ExceptionType>: <text>"; the slave stays usable.
 * Every function takes and releases the GIL itself.
 */
#ifndef COSIM_PYTHON_SLAVE_H
#define COSIM_PYTHON_SLAVE_H

#include <stdint.h>

#include "python_runtime.h"

/* Statuses: the values of fmi2Status and fmi3Status alike. */
enum { STATUS_OK = 0, STATUS_WARNING = 1, STATUS_DISCARD = 2, STATUS_ERROR = 3, STATUS_FATAL = 4 };

/* The FMI version of the slave class (pythonfmu: 2, pythonfmu3: 3). */
typedef enum { FMI_VERSION_2 = 2, FMI_VERSION_3 = 3 } FmiVersion;

typedef void (*slave_log_fn)(void *context, int status, const char *category, const char *message);

typedef enum {
    SLAVE_OK,      /* the method returned normally (do_step: accepted the step) */
    SLAVE_WARNING, /* do_step returned a result of status warning */
    SLAVE_REFUSED, /* do_step returned a false value or a result of status discard */
    SLAVE_FAILED   /* the method raised, a value could not be converted, or status error; logged */
} SlaveResult;

/* The C types of values the getters and setters exchange, each with its Python method. */
typedef enum {
    VALUE_FLOAT64, /* double */
    VALUE_INT32,   /* int32_t (fmi2Integer, fmi3Int32) */
    VALUE_INT64,   /* int64_t */
    VALUE_UINT64,  /* uint64_t (pythonfmu3's getter returns ctypes.c_uint64 items) */
    VALUE_INT_BOOL, /* int (fmi2Boolean) */
    VALUE_BOOL,    /* _Bool (fmi3Boolean) */
    VALUE_STRING,  /* const char * */
    VALUE_TYPE_COUNT
} ValueType;

typedef struct PythonSlave PythonSlave;

/* Start Python if needed and instantiate the slave class; NULL with a reason in error. */
COSIM_HIDDEN PythonSlave *slave_new(FmiVersion version, const char *resources_dir, const char *instance_name,
                                    int visible, slave_log_fn log, void *log_context, char *error,
                                    size_t error_size);
/* Release the slave's Python objects (each exactly once) and the struct. */
COSIM_HIDDEN void slave_free(PythonSlave *slave);
/* A fresh slave object in place of the current one (fmi2Reset, fmi3Reset). */
COSIM_HIDDEN SlaveResult slave_reset(PythonSlave *slave);

/* setup_experiment(start, stop, tolerance) (FMI 2.0; None for what is not defined) or
 * setup_experiment(start) (FMI 3.0). */
COSIM_HIDDEN SlaveResult slave_setup_experiment(PythonSlave *slave, double start, int has_stop, double stop,
                                                int has_tolerance, double tolerance);
COSIM_HIDDEN SlaveResult slave_call(PythonSlave *slave, const char *method); /* no arguments */
/* slave_call, or SLAVE_OK without a call if the slave has no such method. */
COSIM_HIDDEN SlaveResult slave_call_if_defined(PythonSlave *slave, const char *method);
/* do_step(t, h): a true value, or a result object (pythonfmu3's Fmi3StepResult) whose status is
 * ok, accepts; *terminate is the result's terminateSimulation (0 without one). */
COSIM_HIDDEN SlaveResult slave_do_step(PythonSlave *slave, double t, double h, int *terminate);

/* The getter of `type` for the n_vr value references: it must return n_values values, written
 * to `values` (an array of the type's C type). Strings stay valid until the next string get or
 * slave_free. */
COSIM_HIDDEN SlaveResult slave_get(PythonSlave *slave, ValueType type, const unsigned int *vr, size_t n_vr,
                                   void *values, size_t n_values);
/* The setter of `type` with the n_values values (a flat list). */
COSIM_HIDDEN SlaveResult slave_set(PythonSlave *slave, ValueType type, const unsigned int *vr, size_t n_vr,
                                   const void *values, size_t n_values);
/* get_output_derivatives(vrs, orders): n_values values. */
COSIM_HIDDEN SlaveResult slave_get_output_derivatives(PythonSlave *slave, const unsigned int *vr, size_t n_vr,
                                                      const int32_t *orders, double *values, size_t n_values);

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
