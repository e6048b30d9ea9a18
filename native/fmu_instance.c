/* One FMU instance on a Python slave (see fmu_instance.h). */
#include "fmu_instance.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- logging ------------------------------------------------------------------------------ */

/* The categories the modelDescription declares (pythonfmu's and pythonfmu3's), by status. */
static const char *const status_categories[] = {"logAll", "logStatusWarning", "logStatusDiscard",
                                                "logStatusError", "logStatusFatal"};

static void emit(const HostLogger *logger, const char *instance, int status, const char *category,
                 const char *message) {
    if (logger->callback) logger->emit(logger, instance, status, category ? category : status_categories[status],
                                       message);
}

static int category_enabled(const Instance *c, const char *category) {
    if (c->category_count == 0) return 1;
    for (size_t i = 0; i < c->category_count; i++) {
        if (strcmp(c->categories[i], "logAll") == 0 || (category && strcmp(c->categories[i], category) == 0)) {
            return 1;
        }
    }
    return 0;
}

/* The slave's log function: every message of the instance passes here. */
static void log_message(void *context, int status, const char *category, const char *message) {
    Instance *c = context;
    if (status > c->worst_logged) c->worst_logged = status;
    if (status == STATUS_OK && !(c->logging_on && category_enabled(c, category))) return;
    emit(&c->logger, c->name, status, category, message);
}

static void format_error(char *message, size_t size, const char *instance, const char *format, va_list arguments) {
    int used = snprintf(message, size, "%s: ", instance);
    vsnprintf(message + used, size - (size_t)used, format, arguments);
}

void instance_log_error(Instance *c, const char *format, ...) {
    char message[4096];
    va_list arguments;
    va_start(arguments, format);
    format_error(message, sizeof message, c->name, format, arguments);
    va_end(arguments);
    log_message(c, STATUS_ERROR, NULL, message);
}

void host_log_error(const HostLogger *logger, const char *instance, const char *format, ...) {
    char message[8192];
    va_list arguments;
    va_start(arguments, format);
    format_error(message, sizeof message, instance, format, arguments);
    va_end(arguments);
    emit(logger, instance, STATUS_ERROR, NULL, message);
}

/* ---- calls: begin, status ----------------------------------------------------------------- */

/* The instance of a call (its log status reset), or NULL if the call must return STATUS_ERROR:
 * no instance, or (unless allow_failed) the initialisation failed, which is logged. */
static Instance *begin(void *handle, const char *function, int allow_failed) {
    Instance *c = handle;
    if (!c) return NULL;
    c->worst_logged = STATUS_OK;
    if (c->phase == PHASE_FAILED && !allow_failed) {
        instance_log_error(c, "%s refused: the initialisation failed (only Reset, Terminate, FreeInstance and "
                           "SetFMUState are allowed)", function);
        return NULL;
    }
    return c;
}

static int status_of(const Instance *c, SlaveResult result) {
    switch (result) {
    case SLAVE_OK: return c->worst_logged == STATUS_WARNING ? STATUS_WARNING : STATUS_OK;
    case SLAVE_WARNING: return STATUS_WARNING;
    case SLAVE_REFUSED: return STATUS_DISCARD;
    case SLAVE_FAILED: return STATUS_ERROR;
    }
    return STATUS_ERROR;
}

static int succeeded(int status) { return status <= STATUS_WARNING; }

#define BEGIN(function)                                          \
    Instance *c = begin(handle, function, 0);                    \
    if (!c) return STATUS_ERROR

#define REQUIRE(pointer, function)                                                \
    do {                                                                          \
        if (!(pointer)) {                                                         \
            instance_log_error(c, "%s: argument %s must not be NULL", function, #pointer); \
            return STATUS_ERROR;                                                  \
        }                                                                         \
    } while (0)

/* ---- the instance ------------------------------------------------------------------------- */

/* The folder of a file URI (file:///a/b, file:/a/b, file://localhost/a/b) or a plain path
 * (percent escapes decoded in a URI only); trailing '/' dropped. 0, or -1 if it is neither. */
static int resources_folder(const char *location, int is_uri, char *path, size_t size) {
    const char *p = location;
    if (is_uri) {
        if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
        else if (strncmp(p, "file://", 7) == 0) p += 7;
        else if (strncmp(p, "file:", 5) == 0) p += 5;
    }
    if (*p != '/') return -1;
    size_t j = 0;
    for (; *p && j + 1 < size; p++) {
        unsigned int byte;
        if (is_uri && p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &byte) == 1) {
            path[j++] = (char)byte;
            p += 2;
        } else {
            path[j++] = *p;
        }
    }
    path[j] = '\0';
    while (j > 1 && path[j - 1] == '/') path[--j] = '\0';
    return *p ? -1 : 0;
}

Instance *instance_new(FmiVersion version, const char *function, const char *name, const char *resource_location,
                       const char *token, int visible, int logging_on, HostLogger logger) {
    char resources[4096];
    char guid[256];
    if (!resource_location || resources_folder(resource_location, version == FMI_VERSION_2, resources,
                                               sizeof resources) != 0) {
        host_log_error(&logger, name, "%s: the resource location %.2000s is no %s", function,
                       resource_location ? resource_location : "(NULL)",
                       version == FMI_VERSION_2 ? "file URI" : "absolute path");
        return NULL;
    }
    if (native_config(resources, "guid", guid, sizeof guid) == 0 && token && strcmp(guid, token) != 0) {
        host_log_error(&logger, name, "%s: %s %.200s is not this FMU's (%s)", function,
                       version == FMI_VERSION_2 ? "GUID" : "instantiationToken", token, guid);
        return NULL;
    }
    Instance *c = calloc(1, sizeof *c);
    if (c) c->name = malloc(strlen(name) + 1);
    if (!c || !c->name) {
        free(c);
        host_log_error(&logger, name, "%s: out of memory", function);
        return NULL;
    }
    strcpy(c->name, name);
    c->logger = logger;
    c->logging_on = logging_on;
    c->phase = PHASE_INSTANTIATED;
    char reason[4096] = "";
    c->slave = slave_new(version, resources, name, visible, log_message, c, reason, sizeof reason);
    if (c->slave) return c;
    host_log_error(&logger, name, "%s: %s", function, reason);
    free(c->name);
    free(c);
    return NULL;
}

static void free_categories(Instance *c) {
    for (size_t i = 0; i < c->category_count; i++) free(c->categories[i]);
    free(c->categories);
    c->categories = NULL;
    c->category_count = 0;
}

void instance_free(void *handle) {
    Instance *c = handle;
    if (!c) return;
    slave_free(c->slave);
    free_categories(c);
    free(c->name);
    free(c);
}

int instance_set_debug_logging(void *handle, const char *function, int logging_on, size_t n,
                               const char *const categories[]) {
    Instance *c = begin(handle, function, 1);
    if (!c) return STATUS_ERROR;
    free_categories(c);
    c->logging_on = logging_on;
    if (n == 0) return STATUS_OK;
    REQUIRE(categories, function);
    c->categories = calloc(n, sizeof *c->categories);
    if (!c->categories) return STATUS_ERROR;
    for (size_t i = 0; i < n; i++) {
        const char *category = categories[i] ? categories[i] : "";
        c->categories[i] = malloc(strlen(category) + 1);
        if (!c->categories[i]) {
            c->category_count = i;
            return STATUS_ERROR;
        }
        strcpy(c->categories[i], category);
    }
    c->category_count = n;
    return STATUS_OK;
}

/* ---- initialisation, configuration, stepping, end ----------------------------------------- */

int instance_setup_experiment(void *handle, const char *function, double start, int has_stop, double stop,
                              int has_tolerance, double tolerance) {
    BEGIN(function);
    c->last_successful_time = start;
    return status_of(c, slave_setup_experiment(c->slave, start, has_stop, stop, has_tolerance, tolerance));
}

int instance_enter_initialization(void *handle, const char *function) {
    BEGIN(function);
    int status = status_of(c, slave_call(c->slave, "enter_initialization_mode"));
    if (succeeded(status)) c->phase = PHASE_INITIALIZATION;
    return status;
}

int instance_exit_initialization(void *handle, const char *function) {
    BEGIN(function);
    int status = status_of(c, slave_call(c->slave, "exit_initialization_mode"));
    c->phase = succeeded(status) ? PHASE_STEPPING : PHASE_FAILED;
    return status;
}

int instance_enter_configuration(void *handle, const char *function) {
    BEGIN(function);
    if (c->phase != PHASE_INSTANTIATED && c->phase != PHASE_STEPPING) {
        instance_log_error(c, "%s: allowed in Instantiated and Step Mode only", function);
        return STATUS_ERROR;
    }
    int status = status_of(c, slave_call_if_defined(c->slave, "enter_configuration_mode"));
    if (succeeded(status)) {
        c->phase_before_configuration = c->phase;
        c->phase = PHASE_CONFIGURATION;
    }
    return status;
}

int instance_exit_configuration(void *handle, const char *function) {
    BEGIN(function);
    if (c->phase != PHASE_CONFIGURATION) {
        instance_log_error(c, "%s: the instance is not in Configuration Mode", function);
        return STATUS_ERROR;
    }
    int status = status_of(c, slave_call_if_defined(c->slave, "exit_configuration_mode"));
    if (succeeded(status)) c->phase = c->phase_before_configuration;
    return status;
}

int instance_do_step(void *handle, const char *function, double t, double h, int *terminate) {
    *terminate = 0;
    BEGIN(function);
    int status = status_of(c, slave_do_step(c->slave, t, h, terminate));
    if (succeeded(status)) c->last_successful_time = t + h;
    return status;
}

int instance_terminate(void *handle) {
    Instance *c = begin(handle, "Terminate", 1);
    if (!c) return STATUS_ERROR;
    int status = c->phase == PHASE_FAILED ? STATUS_OK : status_of(c, slave_call(c->slave, "terminate"));
    c->phase = PHASE_TERMINATED;
    return status;
}

int instance_reset(void *handle) {
    Instance *c = begin(handle, "Reset", 1);
    if (!c) return STATUS_ERROR;
    int status = status_of(c, slave_reset(c->slave));
    c->phase = PHASE_INSTANTIATED;
    return status;
}

/* ---- variables ---------------------------------------------------------------------------- */

#define ACCESS(function, call)                                   \
    BEGIN(function);                                             \
    if (n_vr == 0) return STATUS_OK;                             \
    REQUIRE(vr, function);                                       \
    REQUIRE(values, function);                                   \
    return status_of(c, call)

int instance_get(void *handle, const char *function, ValueType type, const unsigned int *vr, size_t n_vr,
                 void *values, size_t n_values) {
    ACCESS(function, slave_get(c->slave, type, vr, n_vr, values, n_values));
}

int instance_set(void *handle, const char *function, ValueType type, const unsigned int *vr, size_t n_vr,
                 const void *values, size_t n_values) {
    ACCESS(function, slave_set(c->slave, type, vr, n_vr, values, n_values));
}

int instance_get_output_derivatives(void *handle, const char *function, const unsigned int *vr, size_t n_vr,
                                    const int32_t *orders, double *values, size_t n_values) {
    BEGIN(function);
    if (n_vr == 0) return STATUS_OK;
    REQUIRE(vr, function);
    REQUIRE(orders, function);
    REQUIRE(values, function);
    return status_of(c, slave_get_output_derivatives(c->slave, vr, n_vr, orders, values, n_values));
}

/* ---- FMU state ---------------------------------------------------------------------------- */

int instance_get_state(void *handle, const char *function, void **state) {
    BEGIN(function);
    REQUIRE(state, function);
    void *taken = NULL;
    int status = status_of(c, slave_get_state(c->slave, &taken));
    if (succeeded(status)) {
        if (*state) slave_free_state(c->slave, *state); /* a state given back is overwritten */
        *state = taken;
    }
    return status;
}

int instance_set_state(void *handle, const char *function, void *state) {
    Instance *c = begin(handle, function, 1);
    if (!c) return STATUS_ERROR;
    REQUIRE(state, function);
    int status = status_of(c, slave_set_state(c->slave, state));
    if (succeeded(status) && c->phase == PHASE_FAILED) c->phase = PHASE_STEPPING;
    return status;
}

int instance_free_state(void *handle, void **state) {
    Instance *c = begin(handle, "FreeFMUState", 1);
    if (!c) return STATUS_ERROR;
    if (state && *state) {
        slave_free_state(c->slave, *state);
        *state = NULL;
    }
    return STATUS_OK;
}

int instance_serialized_size(void *handle, const char *function, void *state, size_t *size) {
    BEGIN(function);
    REQUIRE(state, function);
    REQUIRE(size, function);
    const char *bytes;
    return status_of(c, slave_serialize_state(c->slave, state, &bytes, size));
}

int instance_serialize(void *handle, const char *function, void *state, void *bytes, size_t size) {
    BEGIN(function);
    REQUIRE(state, function);
    REQUIRE(bytes, function);
    const char *serialized;
    size_t length;
    int status = status_of(c, slave_serialize_state(c->slave, state, &serialized, &length));
    if (!succeeded(status)) return status;
    if (length != size) {
        instance_log_error(c, "%s: the state takes %zu bytes, not %zu", function, length, size);
        return STATUS_ERROR;
    }
    memcpy(bytes, serialized, size);
    return status;
}

int instance_deserialize(void *handle, const char *function, const void *bytes, size_t size, void **state) {
    BEGIN(function);
    REQUIRE(bytes, function);
    REQUIRE(state, function);
    void *made = NULL;
    int status = status_of(c, slave_deserialize_state(c->slave, bytes, size, &made));
    if (succeeded(status)) *state = made;
    return status;
}

int instance_unsupported(void *handle, const char *function, const char *why) {
    Instance *c = begin(handle, function, 1);
    if (!c) return STATUS_ERROR;
    instance_log_error(c, "%s is not supported%s%s", function, why ? ": " : "", why ? why : "");
    return STATUS_ERROR;
}
