/* The FMI 2.0 co-simulation entry points of the project's FMUs, on a pythonfmu slave
 * (../python_slave.h does the Python side).
 *
 * Statuses:
 *  - a slave method that raises: fmi2Error, with "<instance>: <ExceptionType>: <text>" logged;
 *    the instance stays usable (a host may go on, e.g. after fmi2SetFMUstate);
 *  - do_step returning False (the slave refused the step and logged why): fmi2Discard, the
 *    state left as before the step; fmi2Terminated stays false (the FMU never ends a run);
 *  - a failed fmi2ExitInitializationMode: fmi2Error, after which every call but fmi2Reset,
 *    fmi2Terminate and fmi2FreeInstance returns fmi2Error;
 *  - a warning logged during a successful call: fmi2Warning;
 *  - fmi2Fatal never (no failure here leaves the process unusable).
 * Messages of status warning and above always reach the logger; status-OK messages only with
 * logging on (loggingOn, fmi2SetDebugLogging and its categories).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "../python_slave.h"

typedef enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEPPING, PHASE_TERMINATED, PHASE_FAILED } Phase;

typedef struct {
    PythonSlave *slave;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
    char *instance_name;
    int logging_on;
    char **categories; /* enabled categories of status-OK messages; none: all */
    size_t category_count;
    int worst_logged;  /* highest status logged during the current call */
    Phase phase;
    double last_successful_time;
} Component;

/* ---- logging ------------------------------------------------------------------------------ */

static int category_enabled(const Component *c, const char *category) {
    if (c->category_count == 0) return 1;
    for (size_t i = 0; i < c->category_count; i++) {
        if (strcmp(c->categories[i], "logAll") == 0 || (category && strcmp(c->categories[i], category) == 0)) {
            return 1;
        }
    }
    return 0;
}

/* The categories the modelDescription declares (pythonfmu's), by status. */
static const char *const status_categories[] = {"logAll", "logStatusWarning", "logStatusDiscard",
                                                "logStatusError", "logStatusFatal"};

/* The logger takes a printf format: every '%' of the message is doubled. */
static void send(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, const char *instance,
                 int status, const char *category, const char *message) {
    if (!logger) return;
    char escaped[8192];
    size_t j = 0;
    for (size_t i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    logger(environment, instance, (fmi2Status)status, category ? category : status_categories[status], escaped);
}

static void log_message(void *context, int status, const char *category, const char *message) {
    Component *c = context;
    if (status > c->worst_logged) c->worst_logged = status;
    if (status == LOG_OK && !(c->logging_on && category_enabled(c, category))) return;
    send(c->logger, c->environment, c->instance_name, status, category, message);
}

static void log_error(Component *c, const char *format, ...) {
    char message[4096];
    int used = snprintf(message, sizeof message, "%s: ", c->instance_name);
    va_list arguments;
    va_start(arguments, format);
    vsnprintf(message + used, sizeof message - (size_t)used, format, arguments);
    va_end(arguments);
    log_message(c, LOG_ERROR, NULL, message);
}

/* ---- status mapping ----------------------------------------------------------------------- */

static Component *begin(fmi2Component component) {
    Component *c = component;
    if (c) c->worst_logged = LOG_OK;
    return c;
}

static fmi2Status status_of(const Component *c, SlaveResult result) {
    switch (result) {
    case SLAVE_OK: return c->worst_logged == LOG_WARNING ? fmi2Warning : fmi2OK;
    case SLAVE_REFUSED: return fmi2Discard;
    case SLAVE_FAILED: return fmi2Error;
    }
    return fmi2Error;
}

/* fmi2Error for a call on an instance whose initialisation failed. */
static int refused_after_failure(Component *c, const char *function) {
    if (c->phase != PHASE_FAILED) return 0;
    log_error(c, "%s refused: the initialisation failed (only fmi2Reset, fmi2Terminate and "
              "fmi2FreeInstance are allowed)", function);
    return 1;
}

#define BEGIN(function)                                                           \
    Component *c = begin(component);                                              \
    if (!c) return fmi2Error;                                                     \
    if (refused_after_failure(c, function)) return fmi2Error

#define REQUIRE(pointer, function)                                                \
    do {                                                                          \
        if (!(pointer)) {                                                         \
            log_error(c, "%s: argument %s must not be NULL", function, #pointer); \
            return fmi2Error;                                                     \
        }                                                                         \
    } while (0)

/* ---- instance ----------------------------------------------------------------------------- */

/* The folder of a file URI (file:///a/b, file:/a/b, file://localhost/a/b) or a plain path. */
static int uri_to_path(const char *uri, char *path, size_t size) {
    const char *p = uri;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file://", 7) == 0) p += 7;
    else if (strncmp(p, "file:", 5) == 0) p += 5;
    if (*p != '/') return -1;
    size_t j = 0;
    for (; *p && j + 1 < size; p++) {
        unsigned int byte;
        if (p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &byte) == 1) {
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

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment environment = functions ? functions->componentEnvironment : NULL;
    const char *name = instanceName ? instanceName : "";
    char message[8192];
    char resources[4096];
    char guid[256];
    if (fmuType != fmi2CoSimulation) {
        snprintf(message, sizeof message, "%s: fmi2Instantiate: this FMU supports co-simulation only", name);
    } else if (!fmuResourceLocation || uri_to_path(fmuResourceLocation, resources, sizeof resources) != 0) {
        snprintf(message, sizeof message, "%s: fmi2Instantiate: fmuResourceLocation %.2000s is no file URI",
                 name, fmuResourceLocation ? fmuResourceLocation : "(NULL)");
    } else if (native_config(resources, "guid", guid, sizeof guid) == 0 && fmuGUID && strcmp(guid, fmuGUID) != 0) {
        snprintf(message, sizeof message, "%s: fmi2Instantiate: GUID %.200s is not this FMU's (%s)", name,
                 fmuGUID, guid);
    } else {
        Component *c = calloc(1, sizeof *c);
        if (c) {
            c->logger = logger;
            c->environment = environment;
            c->logging_on = loggingOn != fmi2False;
            c->instance_name = malloc(strlen(name) + 1);
            c->phase = PHASE_INSTANTIATED;
        }
        if (!c || !c->instance_name) {
            if (c) free(c);
            snprintf(message, sizeof message, "%s: fmi2Instantiate: out of memory", name);
        } else {
            strcpy(c->instance_name, name);
            char reason[4096] = "";
            c->slave = slave_new(resources, name, visible != fmi2False, log_message, c, reason, sizeof reason);
            if (c->slave) return c;
            free(c->instance_name);
            free(c);
            snprintf(message, sizeof message, "%s: fmi2Instantiate: %s", name, reason);
        }
    }
    send(logger, environment, name, LOG_ERROR, NULL, message);
    return NULL;
}

static void free_categories(Component *c) {
    for (size_t i = 0; i < c->category_count; i++) free(c->categories[i]);
    free(c->categories);
    c->categories = NULL;
    c->category_count = 0;
}

void fmi2FreeInstance(fmi2Component component) {
    Component *c = component;
    if (!c) return;
    slave_free(c->slave);
    free_categories(c);
    free(c->instance_name);
    free(c);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Component *c = begin(component);
    if (!c) return fmi2Error;
    free_categories(c);
    c->logging_on = loggingOn != fmi2False;
    if (nCategories == 0) return fmi2OK;
    REQUIRE(categories, "fmi2SetDebugLogging");
    c->categories = calloc(nCategories, sizeof *c->categories);
    if (!c->categories) return fmi2Error;
    for (size_t i = 0; i < nCategories; i++) {
        const char *category = categories[i] ? categories[i] : "";
        c->categories[i] = malloc(strlen(category) + 1);
        if (!c->categories[i]) {
            c->category_count = i;
            return fmi2Error;
        }
        strcpy(c->categories[i], category);
    }
    c->category_count = nCategories;
    return fmi2OK;
}

/* ---- initialisation, stepping, end -------------------------------------------------------- */

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN("fmi2SetupExperiment");
    c->last_successful_time = startTime;
    return status_of(c, slave_setup_experiment(c->slave, startTime, stopTimeDefined != fmi2False, stopTime,
                                               toleranceDefined != fmi2False, tolerance));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    BEGIN("fmi2EnterInitializationMode");
    fmi2Status status = status_of(c, slave_call(c->slave, "enter_initialization_mode"));
    if (status <= fmi2Warning) c->phase = PHASE_INITIALIZATION;
    return status;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    BEGIN("fmi2ExitInitializationMode");
    fmi2Status status = status_of(c, slave_call(c->slave, "exit_initialization_mode"));
    c->phase = status <= fmi2Warning ? PHASE_STEPPING : PHASE_FAILED;
    return status;
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi2DoStep");
    fmi2Status status = status_of(c, slave_do_step(c->slave, currentCommunicationPoint, communicationStepSize));
    if (status <= fmi2Warning) c->last_successful_time = currentCommunicationPoint + communicationStepSize;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component component) {
    BEGIN("fmi2CancelStep");
    log_error(c, "fmi2CancelStep: this FMU steps synchronously; there is no step to cancel");
    return fmi2Error;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    Component *c = begin(component);
    if (!c) return fmi2Error;
    fmi2Status status = c->phase == PHASE_FAILED ? fmi2OK : status_of(c, slave_call(c->slave, "terminate"));
    c->phase = PHASE_TERMINATED;
    return status;
}

fmi2Status fmi2Reset(fmi2Component component) {
    Component *c = begin(component);
    if (!c) return fmi2Error;
    fmi2Status status = status_of(c, slave_reset(c->slave));
    c->phase = PHASE_INSTANTIATED;
    return status;
}

/* ---- variables ---------------------------------------------------------------------------- */

#define ACCESS(function, call)                                   \
    BEGIN(function);                                             \
    if (nvr == 0) return fmi2OK;                                 \
    REQUIRE(vr, function);                                       \
    REQUIRE(value, function);                                    \
    return status_of(c, call)

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    ACCESS("fmi2GetReal", slave_get_real(c->slave, vr, nvr, value));
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    ACCESS("fmi2GetInteger", slave_get_integer(c->slave, vr, nvr, value));
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    ACCESS("fmi2GetBoolean", slave_get_boolean(c->slave, vr, nvr, value));
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    ACCESS("fmi2GetString", slave_get_string(c->slave, vr, nvr, value));
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    ACCESS("fmi2SetReal", slave_set_real(c->slave, vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    ACCESS("fmi2SetInteger", slave_set_integer(c->slave, vr, nvr, value));
}

fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    ACCESS("fmi2SetBoolean", slave_set_boolean(c->slave, vr, nvr, value));
}

fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    ACCESS("fmi2SetString", slave_set_string(c->slave, vr, nvr, value));
}

/* ---- FMU state ---------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2GetFMUstate");
    REQUIRE(FMUstate, "fmi2GetFMUstate");
    void *state = NULL;
    fmi2Status status = status_of(c, slave_get_state(c->slave, &state));
    if (status <= fmi2Warning) {
        if (*FMUstate) slave_free_state(c->slave, *FMUstate); /* a state given back is overwritten */
        *FMUstate = state;
    }
    return status;
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    Component *c = begin(component);
    if (!c) return fmi2Error;
    REQUIRE(FMUstate, "fmi2SetFMUstate");
    fmi2Status status = status_of(c, slave_set_state(c->slave, FMUstate));
    if (status <= fmi2Warning && c->phase == PHASE_FAILED) c->phase = PHASE_STEPPING;
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    Component *c = begin(component);
    if (!c) return fmi2Error;
    if (FMUstate && *FMUstate) {
        slave_free_state(c->slave, *FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN("fmi2SerializedFMUstateSize");
    REQUIRE(FMUstate, "fmi2SerializedFMUstateSize");
    REQUIRE(size, "fmi2SerializedFMUstateSize");
    const char *bytes;
    return status_of(c, slave_serialize_state(c->slave, FMUstate, &bytes, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    BEGIN("fmi2SerializeFMUstate");
    REQUIRE(FMUstate, "fmi2SerializeFMUstate");
    REQUIRE(serializedState, "fmi2SerializeFMUstate");
    const char *bytes;
    size_t length;
    fmi2Status status = status_of(c, slave_serialize_state(c->slave, FMUstate, &bytes, &length));
    if (status > fmi2Warning) return status;
    if (length != size) {
        log_error(c, "fmi2SerializeFMUstate: the state takes %zu bytes, not %zu", length, size);
        return fmi2Error;
    }
    memcpy(serializedState, bytes, size);
    return status;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    BEGIN("fmi2DeSerializeFMUstate");
    REQUIRE(serializedState, "fmi2DeSerializeFMUstate");
    REQUIRE(FMUstate, "fmi2DeSerializeFMUstate");
    void *state = NULL;
    fmi2Status status = status_of(c, slave_deserialize_state(c->slave, serializedState, size, &state));
    if (status <= fmi2Warning) *FMUstate = state;
    return status;
}

/* ---- what these FMUs do not offer (the modelDescription says so) --------------------------- */

static fmi2Status unsupported(fmi2Component component, const char *function, const char *why) {
    BEGIN(function);
    log_error(c, "%s: %s", function, why);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(component, "fmi2GetDirectionalDerivative", "not provided (providesDirectionalDerivative "
                       "is false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(component, "fmi2SetRealInputDerivatives", "not provided (canInterpolateInputs is false; "
                       "set the *_der1 and *_der2 inputs instead)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(component, "fmi2GetRealOutputDerivatives", "not provided (maxOutputDerivativeOrder is 0)");
}

/* ---- status queries ----------------------------------------------------------------------- */

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return component ? fmi2Discard : fmi2Error; /* only for asynchronous steps, which this FMU has not */
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value) {
    Component *c = component;
    if (!c || !value) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = c->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return component ? fmi2Discard : fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean *value) {
    if (!component || !value) return fmi2Error;
    if (s != fmi2Terminated) return fmi2Discard;
    *value = fmi2False; /* the FMU itself never ends a run; a refused step may be retried */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return component ? fmi2Discard : fmi2Error;
}
