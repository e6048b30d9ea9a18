/* The FMI 2.0 co-simulation entry points of the project's FMUs, on a pythonfmu slave
 * (../fmu_instance.h does what FMI 2.0 and 3.0 share, ../python_slave.h the Python side).
 *
 * Statuses:
 *  - a slave method that raises: fmi2Error, with "<instance>: <ExceptionType>: <text>" logged;
 *    the instance stays usable (a host may go on, e.g. after fmi2SetFMUstate);
 *  - do_step returning False (the slave refused the step and logged why): fmi2Discard, the
 *    state left as before the step; fmi2Terminated stays false (the FMU never ends a run);
 *  - a failed fmi2ExitInitializationMode: fmi2Error, after which every call but fmi2Reset,
 *    fmi2Terminate, fmi2SetFMUstate and fmi2FreeInstance returns fmi2Error;
 *  - a warning logged during a successful call: fmi2Warning;
 *  - fmi2Fatal never (no failure here leaves the process unusable).
 * Messages of status warning and above always reach the logger; status-OK messages only with
 * logging on (loggingOn, fmi2SetDebugLogging and its categories).
 */
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"

#include "../fmu_instance.h"

/* The logger takes a printf format: every '%' of the message is doubled. */
static void emit(const HostLogger *logger, const char *instance, int status, const char *category,
                 const char *message) {
    char escaped[8192];
    size_t j = 0;
    for (size_t i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    fmi2CallbackLogger callback = (fmi2CallbackLogger)logger->callback;
    callback(logger->environment, instance, (fmi2Status)status, category, escaped);
}

/* ---- instance ----------------------------------------------------------------------------- */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    HostLogger logger = {emit, functions ? (any_function)functions->logger : NULL,
                         functions ? functions->componentEnvironment : NULL};
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation) {
        host_log_error(&logger, name, "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    return instance_new(FMI_VERSION_2, "fmi2Instantiate", name, fmuResourceLocation, fmuGUID, visible != fmi2False,
                        loggingOn != fmi2False, logger);
}

void fmi2FreeInstance(fmi2Component c) { instance_free(c); }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    return (fmi2Status)instance_set_debug_logging(c, "fmi2SetDebugLogging", loggingOn != fmi2False, nCategories,
                                                  categories);
}

/* ---- initialisation, stepping, end -------------------------------------------------------- */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    return (fmi2Status)instance_setup_experiment(c, "fmi2SetupExperiment", startTime, stopTimeDefined != fmi2False,
                                                 stopTime, toleranceDefined != fmi2False, tolerance);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return (fmi2Status)instance_enter_initialization(c, "fmi2EnterInitializationMode");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return (fmi2Status)instance_exit_initialization(c, "fmi2ExitInitializationMode");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    int terminate; /* pythonfmu's do_step returns a bool: never set */
    return (fmi2Status)instance_do_step(c, "fmi2DoStep", currentCommunicationPoint, communicationStepSize,
                                        &terminate);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return (fmi2Status)instance_unsupported(c, "fmi2CancelStep", "this FMU steps synchronously; there is no step "
                                            "to cancel");
}

fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)instance_terminate(c); }

fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)instance_reset(c); }

/* ---- variables ---------------------------------------------------------------------------- */

#define ACCESSORS(type_name, c_type, value_type)                                                              \
    fmi2Status fmi2Get##type_name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, c_type value[]) { \
        return (fmi2Status)instance_get(c, "fmi2Get" #type_name, value_type, vr, nvr, value, nvr);            \
    }                                                                                                         \
    fmi2Status fmi2Set##type_name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                \
                                  const c_type value[]) {                                                     \
        return (fmi2Status)instance_set(c, "fmi2Set" #type_name, value_type, vr, nvr, value, nvr);            \
    }

ACCESSORS(Real, fmi2Real, VALUE_FLOAT64)
ACCESSORS(Integer, fmi2Integer, VALUE_INT32)
ACCESSORS(Boolean, fmi2Boolean, VALUE_INT_BOOL)
ACCESSORS(String, fmi2String, VALUE_STRING)

/* The slave's get_output_derivatives(vrs, orders): one value per value reference. */
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    return (fmi2Status)instance_get_output_derivatives(c, "fmi2GetRealOutputDerivatives", vr, nvr, order, value,
                                                       nvr);
}

/* ---- FMU state ---------------------------------------------------------------------------- */

FMU_STATE_FUNCTIONS(fmi2Status, fmi2Byte, fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate,
                    fmi2SerializedFMUstateSize, fmi2SerializeFMUstate, fmi2DeSerializeFMUstate)

/* ---- what these FMUs do not offer (the modelDescription says so) --------------------------- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return (fmi2Status)instance_unsupported(c, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative is "
                                            "false");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return (fmi2Status)instance_unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false; "
                                            "set the *_der1 and *_der2 inputs instead");
}

/* ---- status queries ----------------------------------------------------------------------- */

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return c ? fmi2Discard : fmi2Error; /* only for asynchronous steps, which this FMU has not */
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    const Instance *instance = c;
    if (!instance || !value) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = instance->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return c ? fmi2Discard : fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (!c || !value) return fmi2Error;
    if (s != fmi2Terminated) return fmi2Discard;
    *value = fmi2False; /* the FMU itself never ends a run; a refused step may be retried */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return c ? fmi2Discard : fmi2Error;
}
