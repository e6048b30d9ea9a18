/* One FMU instance on a Python slave: what the FMI 2.0 and FMI 3.0 entry points have in common.
 *
 * This layer owns the instance's logging (status-OK messages only with logging on, filtered by
 * the categories set; warnings and above always), its phase (a failed initialisation refuses
 * every call but reset, terminate, free and set-state), the mapping of slave results to
 * statuses, and every call whose FMI 2.0 and 3.0 forms differ only in their C types and names.
 * The editions (fmi2/fmi2_functions.c, fmi3/fmi3_functions.c) convert their types, pass the
 * name of their function (for messages) and cast the status back.
 *
 * Statuses are STATUS_OK ... STATUS_ERROR (the values of fmi2Status and fmi3Status alike);
 * STATUS_FATAL is never returned: no failure here makes the process or another instance
 * unusable. All state is per instance; nothing here is shared between instances.
 */
#ifndef COSIM_FMU_INSTANCE_H
#define COSIM_FMU_INSTANCE_H

#include "python_slave.h"

/* Any function pointer, stored and cast back to its own type by the edition. */
typedef void (*any_function)(void);

/* The host's logger callback, in the edition's calling convention. */
typedef struct HostLogger HostLogger;
struct HostLogger {
    /* Hand one message (plain text, not a format) to `callback`. */
    void (*emit)(const HostLogger *logger, const char *instance, int status, const char *category,
                 const char *message);
    any_function callback; /* fmi2CallbackLogger or fmi3LogMessageCallback; NULL: no logger */
    void *environment;     /* the host's componentEnvironment / instanceEnvironment */
};

typedef enum {
    PHASE_INSTANTIATED,
    PHASE_CONFIGURATION, /* FMI 3.0 Configuration (from Instantiated) or Reconfiguration (from Step) Mode */
    PHASE_INITIALIZATION,
    PHASE_STEPPING,
    PHASE_TERMINATED,
    PHASE_FAILED /* the initialisation failed */
} Phase;

typedef struct {
    PythonSlave *slave;
    HostLogger logger;
    char *name;
    int logging_on;
    char **categories; /* enabled categories of status-OK messages; none: all */
    size_t category_count;
    int worst_logged; /* highest status logged during the current call */
    Phase phase;
    Phase phase_before_configuration;
    double last_successful_time; /* the end of the last accepted step (or the start time) */
} Instance;

/* A new instance, or NULL after logging why (as `function`). resource_location: the resources
 * folder as a file URI (FMI 2.0) or a path (FMI 3.0); token: the GUID / instantiationToken the
 * host expects (native.cfg's guid must match), or NULL. */
COSIM_HIDDEN Instance *instance_new(FmiVersion version, const char *function, const char *name,
                                    const char *resource_location, const char *token, int visible, int logging_on,
                                    HostLogger logger);
COSIM_HIDDEN void instance_free(void *handle);

/* Log an error of the instance's own: "<instance>: <text>". */
COSIM_HIDDEN void instance_log_error(Instance *c, const char *format, ...) __attribute__((format(printf, 2, 3)));
/* Log through `logger` without an instance (an instantiation that fails early). */
COSIM_HIDDEN void host_log_error(const HostLogger *logger, const char *instance, const char *format, ...)
    __attribute__((format(printf, 3, 4)));

COSIM_HIDDEN int instance_set_debug_logging(void *handle, const char *function, int logging_on, size_t n,
                                           const char *const categories[]);
COSIM_HIDDEN int instance_setup_experiment(void *handle, const char *function, double start, int has_stop,
                                           double stop, int has_tolerance, double tolerance);
COSIM_HIDDEN int instance_enter_initialization(void *handle, const char *function);
COSIM_HIDDEN int instance_exit_initialization(void *handle, const char *function);
/* enter_/exit_configuration_mode() of the slave if it has them; allowed in Instantiated and
 * Step phase, exit returns to it. */
COSIM_HIDDEN int instance_enter_configuration(void *handle, const char *function);
COSIM_HIDDEN int instance_exit_configuration(void *handle, const char *function);
/* *terminate: the slave asks to end the simulation. */
COSIM_HIDDEN int instance_do_step(void *handle, const char *function, double t, double h, int *terminate);
COSIM_HIDDEN int instance_terminate(void *handle);
COSIM_HIDDEN int instance_reset(void *handle);

/* Get or set n_values values of `type` for the n_vr value references (n_values > n_vr for arrays). */
COSIM_HIDDEN int instance_get(void *handle, const char *function, ValueType type, const unsigned int *vr,
                              size_t n_vr, void *values, size_t n_values);
COSIM_HIDDEN int instance_set(void *handle, const char *function, ValueType type, const unsigned int *vr,
                              size_t n_vr, const void *values, size_t n_values);
COSIM_HIDDEN int instance_get_output_derivatives(void *handle, const char *function, const unsigned int *vr,
                                                 size_t n_vr, const int32_t *orders, double *values,
                                                 size_t n_values);

COSIM_HIDDEN int instance_get_state(void *handle, const char *function, void **state);
COSIM_HIDDEN int instance_set_state(void *handle, const char *function, void *state);
COSIM_HIDDEN int instance_free_state(void *handle, void **state);
COSIM_HIDDEN int instance_serialized_size(void *handle, const char *function, void *state, size_t *size);
COSIM_HIDDEN int instance_serialize(void *handle, const char *function, void *state, void *bytes, size_t size);
COSIM_HIDDEN int instance_deserialize(void *handle, const char *function, const void *bytes, size_t size,
                                      void **state);

/* The six FMU-state entry points of an edition, by their names in it: e.g.
 * FMU_STATE_FUNCTIONS(fmi3Status, fmi3Byte, fmi3GetFMUState, fmi3SetFMUState, ...). */
#define FMU_STATE_FUNCTIONS(status_type, byte_type, get, set, free_state, size, serialize, deserialize)           \
    status_type get(void *instance, void **state) {                                                         \
        return (status_type)instance_get_state(instance, #get, state);                                      \
    }                                                                                                       \
    status_type set(void *instance, void *state) { return (status_type)instance_set_state(instance, #set, state); } \
    status_type free_state(void *instance, void **state) {                                                  \
        return (status_type)instance_free_state(instance, state);                                           \
    }                                                                                                       \
    status_type size(void *instance, void *state, size_t *bytes) {                                          \
        return (status_type)instance_serialized_size(instance, #size, state, bytes);                        \
    }                                                                                                       \
    status_type serialize(void *instance, void *state, byte_type serialized[], size_t bytes) {              \
        return (status_type)instance_serialize(instance, #serialize, state, serialized, bytes);             \
    }                                                                                                       \
    status_type deserialize(void *instance, const byte_type serialized[], size_t bytes, void **state) {     \
        return (status_type)instance_deserialize(instance, #deserialize, serialized, bytes, state);         \
    }

/* STATUS_ERROR, with "<instance>: <function> is not supported[: <why>]" logged. */
COSIM_HIDDEN int instance_unsupported(void *handle, const char *function, const char *why);

#endif
