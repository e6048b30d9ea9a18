/* The FMI 3.0 co-simulation entry points of the project's FMUs, on a pythonfmu3 slave
 * (../fmu_instance.h does what FMI 2.0 and 3.0 share, ../python_slave.h the Python side).
 *
 * Offered: co-simulation without events or early return; Float64, Int32, Int64, UInt64,
 * Boolean and String variables, scalar or array (the values of array variables flat, row-major,
 * nValues in all); Configuration Mode (structural parameters); output derivatives; FMU state
 * get/set/serialize. Every other function of fmi3Functions.h exists and returns fmi3Error with
 * "<instance>: <function> is not supported" logged; the Model Exchange and Scheduled Execution
 * instantiations return NULL after logging so.
 *
 * Statuses:
 *  - a slave method that raises: fmi3Error, with "<instance>: <ExceptionType>: <text>" logged;
 *    the instance stays usable (a host may go on, e.g. after fmi3SetFMUState);
 *  - a step the slave refuses (do_step returns a false value or a result of status discard):
 *    fmi3Discard, the state left as before the step, lastSuccessfulTime the step's start;
 *  - a failed fmi3ExitInitializationMode: fmi3Error, after which every call but fmi3Reset,
 *    fmi3Terminate, fmi3SetFMUState and fmi3FreeInstance returns fmi3Error;
 *  - a getter whose list has not nValues values: fmi3Error, naming both counts;
 *  - a warning logged during a successful call: fmi3Warning;
 *  - fmi3Fatal never (no failure here leaves the process unusable).
 * fmi3DoStep sets eventHandlingNeeded and earlyReturn false and terminateSimulation to what the
 * slave's Fmi3StepResult asks (false for a plain value).
 */
#include <stdbool.h>

#include "fmi3Functions.h"

#include "../fmu_instance.h"

/* The callback takes the message as it is (no format); the message names the instance. */
static void emit(const HostLogger *logger, const char *instance, int status, const char *category,
                 const char *message) {
    (void)instance;
    fmi3LogMessageCallback callback = (fmi3LogMessageCallback)logger->callback;
    callback(logger->environment, (fmi3Status)status, category, message);
}

static fmi3Status status(int value) { return (fmi3Status)value; }

/* ---- instance ----------------------------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    return status(instance_set_debug_logging(instance, "fmi3SetDebugLogging", loggingOn, nCategories, categories));
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)requiredIntermediateVariables, (void)intermediateUpdate;
    (void)earlyReturnAllowed; /* a permission: this FMU never returns early */
    HostLogger logger = {emit, (any_function)logMessage, instanceEnvironment};
    const char *name = instanceName ? instanceName : "";
    if (eventModeUsed) {
        host_log_error(&logger, name, "fmi3InstantiateCoSimulation: eventModeUsed is true, but this FMU has no "
                       "Event Mode (hasEventMode is false): instantiate it with eventModeUsed false");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        host_log_error(&logger, name, "fmi3InstantiateCoSimulation: %zu requiredIntermediateVariables, but this "
                       "FMU has no intermediate update (providesIntermediateUpdate is false)",
                       nRequiredIntermediateVariables);
        return NULL;
    }
    return instance_new(FMI_VERSION_3, "fmi3InstantiateCoSimulation", name, resourcePath, instantiationToken,
                        visible, loggingOn, logger);
}

/* The interface types this FMU does not implement: NULL after logging so. */
static fmi3Instance not_co_simulation(const char *function, fmi3String instanceName,
                                      fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage) {
    HostLogger logger = {emit, (any_function)logMessage, environment};
    host_log_error(&logger, instanceName ? instanceName : "", "%s is not supported: this FMU is for "
                   "co-simulation only (fmi3InstantiateCoSimulation)", function);
    return NULL;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    return not_co_simulation("fmi3InstantiateModelExchange", instanceName, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    return not_co_simulation("fmi3InstantiateScheduledExecution", instanceName, instanceEnvironment, logMessage);
}

void fmi3FreeInstance(fmi3Instance instance) { instance_free(instance); }

/* ---- initialisation, configuration, stepping, end ----------------------------------------- */

/* setup_experiment(startTime), then enter_initialization_mode(). */
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    const char *function = "fmi3EnterInitializationMode";
    int setup = instance_setup_experiment(instance, function, startTime, stopTimeDefined, stopTime,
                                          toleranceDefined, tolerance);
    if (setup > STATUS_WARNING) return status(setup);
    int entered = instance_enter_initialization(instance, function);
    return status(entered > setup ? entered : setup);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    return status(instance_exit_initialization(instance, "fmi3ExitInitializationMode"));
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return status(instance_enter_configuration(instance, "fmi3EnterConfigurationMode"));
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return status(instance_exit_configuration(instance, "fmi3ExitConfigurationMode"));
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    int terminate = 0;
    int result = instance_do_step(instance, "fmi3DoStep", currentCommunicationPoint, communicationStepSize,
                                  &terminate);
    if (eventHandlingNeeded) *eventHandlingNeeded = false;
    if (terminateSimulation) *terminateSimulation = terminate != 0;
    if (earlyReturn) *earlyReturn = false;
    if (lastSuccessfulTime) {
        *lastSuccessfulTime = currentCommunicationPoint + (result <= STATUS_WARNING ? communicationStepSize : 0.0);
    }
    return status(result);
}

fmi3Status fmi3Terminate(fmi3Instance instance) { return status(instance_terminate(instance)); }

fmi3Status fmi3Reset(fmi3Instance instance) { return status(instance_reset(instance)); }

/* ---- variables ---------------------------------------------------------------------------- */

#define ACCESSORS(type_name, c_type, value_type)                                                              \
    fmi3Status fmi3Get##type_name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,          \
                                  c_type values[], size_t nValues) {                                          \
        return status(instance_get(instance, "fmi3Get" #type_name, value_type, vr, nvr, values, nValues));    \
    }                                                                                                         \
    fmi3Status fmi3Set##type_name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,          \
                                  const c_type values[], size_t nValues) {                                    \
        return status(instance_set(instance, "fmi3Set" #type_name, value_type, vr, nvr, values, nValues));    \
    }

ACCESSORS(Float64, fmi3Float64, VALUE_FLOAT64)
ACCESSORS(Int32, fmi3Int32, VALUE_INT32)
ACCESSORS(Int64, fmi3Int64, VALUE_INT64)
ACCESSORS(UInt64, fmi3UInt64, VALUE_UINT64)
ACCESSORS(Boolean, fmi3Boolean, VALUE_BOOL)
ACCESSORS(String, fmi3String, VALUE_STRING)

/* The slave's get_output_derivatives(vrs, orders): nValues values. */
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    return status(instance_get_output_derivatives(instance, "fmi3GetOutputDerivatives", valueReferences,
                                                  nValueReferences, orders, values, nValues));
}

/* ---- FMU state ---------------------------------------------------------------------------- */

FMU_STATE_FUNCTIONS(fmi3Status, fmi3Byte, fmi3GetFMUState, fmi3SetFMUState, fmi3FreeFMUState,
                    fmi3SerializedFMUStateSize, fmi3SerializeFMUState, fmi3DeserializeFMUState)

/* ---- the rest of fmi3Functions.h: fmi3Error, "<function> is not supported" ----------------- */

static fmi3Status unsupported(fmi3Instance instance, const char *function) {
    return status(instance_unsupported(instance, function, NULL));
}

#define UNSUPPORTED_ACCESSORS(type_name, c_type)                                                              \
    fmi3Status fmi3Get##type_name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,          \
                                  c_type values[], size_t nValues) {                                          \
        (void)vr, (void)nvr, (void)values, (void)nValues;                                                     \
        return unsupported(instance, "fmi3Get" #type_name);                                                   \
    }                                                                                                         \
    fmi3Status fmi3Set##type_name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,          \
                                  const c_type values[], size_t nValues) {                                    \
        (void)vr, (void)nvr, (void)values, (void)nValues;                                                     \
        return unsupported(instance, "fmi3Set" #type_name);                                                   \
    }

UNSUPPORTED_ACCESSORS(Float32, fmi3Float32)
UNSUPPORTED_ACCESSORS(Int8, fmi3Int8)
UNSUPPORTED_ACCESSORS(UInt8, fmi3UInt8)
UNSUPPORTED_ACCESSORS(Int16, fmi3Int16)
UNSUPPORTED_ACCESSORS(UInt16, fmi3UInt16)
UNSUPPORTED_ACCESSORS(UInt32, fmi3UInt32)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr, (void)nvr, (void)valueSizes, (void)values, (void)nValues;
    return unsupported(instance, "fmi3GetBinary");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr, (void)nvr, (void)valueSizes, (void)values, (void)nValues;
    return unsupported(instance, "fmi3SetBinary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr, (void)nvr, (void)values;
    return unsupported(instance, "fmi3GetClock");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr, (void)nvr, (void)values;
    return unsupported(instance, "fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents;
    (void)dependencyKinds, (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)intervals, (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions, (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr, (void)nvr, (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction");
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterEventMode"); }

fmi3Status fmi3EnterStepMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterStepMode"); }

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return unsupported(instance, "fmi3EvaluateDiscreteStates");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate, (void)terminateSimulation, (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged, (void)nextEventTimeDefined, (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return unsupported(instance, "fmi3SetTime");
}

/* The Model Exchange functions that pass an array of states, derivatives or indicators. */
#define UNSUPPORTED_VECTOR(function, c_type)                                      \
    fmi3Status function(fmi3Instance instance, c_type values[], size_t n) {      \
        (void)values, (void)n;                                                    \
        return unsupported(instance, #function);                                  \
    }

UNSUPPORTED_VECTOR(fmi3SetContinuousStates, const fmi3Float64)
UNSUPPORTED_VECTOR(fmi3GetContinuousStateDerivatives, fmi3Float64)
UNSUPPORTED_VECTOR(fmi3GetEventIndicators, fmi3Float64)
UNSUPPORTED_VECTOR(fmi3GetContinuousStates, fmi3Float64)
UNSUPPORTED_VECTOR(fmi3GetNominalsOfContinuousStates, fmi3Float64)

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNumberOfContinuousStates");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition");
}
