/* A bare FMI 2.0 and FMI 3.0 co-simulation host in C99, as a tool vendor's importer would be:
 * dlopen the FMU's binary, run one scenario, free the instance, dlclose it and return from main
 * (the exit status is the verdict). A binary that exports fmi3DoStep is run through the FMI 3.0
 * API, any other through FMI 2.0. Compiled by the tests (tests/test_native.py,
 * tests/test_native3.py) with the system cc against FMPy's fmi2Functions.h and fmi3Functions.h.
 *
 *   fmu_host BINARY RESOURCES TOKEN SCENARIO STEPS OUTPUTS [SETTING...]
 *
 * RESOURCES: the FMU's resources folder, as a file URI (FMI 2.0) or a path (FMI 3.0).
 * TOKEN: the GUID (FMI 2.0) or instantiationToken (FMI 3.0).
 * OUTPUTS: comma-separated value references of Real (Float64) outputs to read after every
 *   step; VR:N for an array output of N elements (FMI 3.0).
 * SETTING: KIND:VR=VALUE with KIND r (Real, Float64), i (Integer, Int32), l (Int64, FMI 3.0),
 *   u (UInt64, FMI 3.0) or s (a structural parameter, UInt64, FMI 3.0). The s settings are set
 *   in Configuration Mode before every scenario; the others as the scenario says:
 *   clean    settings in initialisation mode; STEPS steps of 0.01; every status OK
 *   bad      settings in initialisation mode; ExitInitializationMode must return Error with an
 *            error message logged; then terminate and free
 *   fail     STEPS good steps, save the state, STEPS more (the reference), restore; the
 *            settings (Real inputs), then a step that must return Discard with an error logged,
 *            the FMU not terminated (fmi2Terminated, fmi3DoStep's terminateSimulation) and, in
 *            FMI 3.0, lastSuccessfulTime the step's start. The state unchanged: from the state
 *            got right after the refused step, with the inputs set back to their values before
 *            the bad ones, the STEPS steps must read bit for bit as the reference; and again
 *            after restoring the state saved before (stepping goes on after SetFMUState)
 *   state    STEPS steps, save the state (and a serialised copy), STEPS steps read, restore,
 *            the same STEPS steps must read bit for bit the same; again from the deserialised copy
 *   config   (FMI 3.0) as clean, reading the outputs at the sizes OUTPUTS gives (after the
 *            structural parameters' change); then reading the last output with one value more
 *            than its size must return fmi3Error with an error logged
 *   derivatives  settings in initialisation mode; STEPS steps reading the outputs and their
 *            first derivatives (fmi2GetRealOutputDerivatives, fmi3GetOutputDerivatives; order 1);
 *            each derivative must agree with the central difference of its output over the
 *            steps before and after, within 1e-3 (1 + |derivative|): with h = 0.01 the
 *            difference is off by h^2/6 |y'''|, far below that for smooth outputs
 *   calls    (benchmarks/run.py) STEPS rounds of SetReal of the settings' Real inputs, one
 *            DoStep of 0.01 and GetReal of the outputs, after the initialisation; prints the
 *            mean wall time per call of each function: "per call (ns): setReal A doStep B
 *            getReal C"
 * Log messages are printed as "[status] instance: message". Exit status 0: all as expected.
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

#define H 0.01
#define MAX_VARS 32
#define INSTANCE "host"

/* Statuses: fmi2Status and fmi3Status have the same values. */
enum { OK = 0, DISCARD = 2, ERROR = 3 };

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization;
    fmi2ExitInitializationModeTYPE *exit_initialization;
    fmi2TerminateTYPE *terminate;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2DoStepTYPE *do_step;
    fmi2GetBooleanStatusTYPE *get_boolean_status;
    fmi2GetRealOutputDerivativesTYPE *output_derivatives;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
} Fmi2Api;

typedef struct {
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterConfigurationModeTYPE *enter_configuration;
    fmi3ExitConfigurationModeTYPE *exit_configuration;
    fmi3EnterInitializationModeTYPE *enter_initialization;
    fmi3ExitInitializationModeTYPE *exit_initialization;
    fmi3TerminateTYPE *terminate;
    fmi3GetFloat64TYPE *get_float64;
    fmi3SetFloat64TYPE *set_float64;
    fmi3SetInt32TYPE *set_int32;
    fmi3SetInt64TYPE *set_int64;
    fmi3SetUInt64TYPE *set_uint64;
    fmi3DoStepTYPE *do_step;
    fmi3GetOutputDerivativesTYPE *output_derivatives;
    fmi3GetFMUStateTYPE *get_state;
    fmi3SetFMUStateTYPE *set_state;
    fmi3FreeFMUStateTYPE *free_state;
    fmi3SerializedFMUStateSizeTYPE *serialized_size;
    fmi3SerializeFMUStateTYPE *serialize;
    fmi3DeserializeFMUStateTYPE *deserialize;
} Fmi3Api;

/* One loaded FMU binary and its instance; every call below goes to the version's function. */
typedef struct {
    void *library;
    int version; /* 2 or 3 */
    Fmi2Api v2;
    Fmi3Api v3;
    void *instance;
} Fmu;

typedef struct {
    char kind; /* 'r', 'i', 'l', 'u' or 's' */
    unsigned int vr;
    double value;
} Setting;

/* The outputs read: value references and the number of values of each. */
typedef struct {
    unsigned int vr[MAX_VARS];
    size_t size[MAX_VARS];
    size_t n_vr, n_values;
} Outputs;

static int errors_logged;

static void log_line(int status, const char *text) {
    if (status >= ERROR) errors_logged++;
    printf("[%d] %s: %s\n", status, INSTANCE, text);
}

static void logger2(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)env, (void)category, (void)instance;
    char text[8192];
    va_list arguments;
    va_start(arguments, message);
    vsnprintf(text, sizeof text, message, arguments);
    va_end(arguments);
    log_line((int)status, text);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env, (void)category;
    log_line((int)status, message);
}

static int fail(const char *what, int status) {
    fprintf(stderr, "fmu_host: %s returned status %d\n", what, status);
    return 1;
}

#define CHECK(call, what)                                   \
    do {                                                    \
        int status_ = (call);                               \
        if (status_ != OK) return fail(what, status_);      \
    } while (0)

/* ---- loading ------------------------------------------------------------------------------- */

typedef struct { void **slot; const char *name; } Symbol;

static int resolve(void *library, const Symbol *table, size_t count) {
    for (size_t i = 0; i < count; i++) {
        *table[i].slot = dlsym(library, table[i].name);
        if (!*table[i].slot) {
            fprintf(stderr, "fmu_host: %s missing\n", table[i].name);
            return 1;
        }
    }
    return 0;
}

static int load(Fmu *f, const char *path) {
    f->library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->library) {
        fprintf(stderr, "fmu_host: dlopen: %s\n", dlerror());
        return 1;
    }
    f->version = dlsym(f->library, "fmi3DoStep") ? 3 : 2;
    Fmi2Api *a = &f->v2;
    Fmi3Api *b = &f->v3;
    const Symbol fmi2[] = {
        {(void **)&a->instantiate, "fmi2Instantiate"}, {(void **)&a->free_instance, "fmi2FreeInstance"},
        {(void **)&a->setup_experiment, "fmi2SetupExperiment"},
        {(void **)&a->enter_initialization, "fmi2EnterInitializationMode"},
        {(void **)&a->exit_initialization, "fmi2ExitInitializationMode"}, {(void **)&a->terminate, "fmi2Terminate"},
        {(void **)&a->get_real, "fmi2GetReal"}, {(void **)&a->set_real, "fmi2SetReal"},
        {(void **)&a->set_integer, "fmi2SetInteger"}, {(void **)&a->do_step, "fmi2DoStep"},
        {(void **)&a->get_boolean_status, "fmi2GetBooleanStatus"},
        {(void **)&a->output_derivatives, "fmi2GetRealOutputDerivatives"},
        {(void **)&a->get_state, "fmi2GetFMUstate"}, {(void **)&a->set_state, "fmi2SetFMUstate"},
        {(void **)&a->free_state, "fmi2FreeFMUstate"}, {(void **)&a->serialized_size, "fmi2SerializedFMUstateSize"},
        {(void **)&a->serialize, "fmi2SerializeFMUstate"}, {(void **)&a->deserialize, "fmi2DeSerializeFMUstate"},
    };
    const Symbol fmi3[] = {
        {(void **)&b->instantiate, "fmi3InstantiateCoSimulation"}, {(void **)&b->free_instance, "fmi3FreeInstance"},
        {(void **)&b->enter_configuration, "fmi3EnterConfigurationMode"},
        {(void **)&b->exit_configuration, "fmi3ExitConfigurationMode"},
        {(void **)&b->enter_initialization, "fmi3EnterInitializationMode"},
        {(void **)&b->exit_initialization, "fmi3ExitInitializationMode"}, {(void **)&b->terminate, "fmi3Terminate"},
        {(void **)&b->get_float64, "fmi3GetFloat64"}, {(void **)&b->set_float64, "fmi3SetFloat64"},
        {(void **)&b->set_int32, "fmi3SetInt32"}, {(void **)&b->set_int64, "fmi3SetInt64"},
        {(void **)&b->set_uint64, "fmi3SetUInt64"}, {(void **)&b->do_step, "fmi3DoStep"},
        {(void **)&b->output_derivatives, "fmi3GetOutputDerivatives"},
        {(void **)&b->get_state, "fmi3GetFMUState"}, {(void **)&b->set_state, "fmi3SetFMUState"},
        {(void **)&b->free_state, "fmi3FreeFMUState"}, {(void **)&b->serialized_size, "fmi3SerializedFMUStateSize"},
        {(void **)&b->serialize, "fmi3SerializeFMUState"}, {(void **)&b->deserialize, "fmi3DeserializeFMUState"},
    };
    return f->version == 3 ? resolve(f->library, fmi3, sizeof fmi3 / sizeof fmi3[0])
                           : resolve(f->library, fmi2, sizeof fmi2 / sizeof fmi2[0]);
}

/* ---- the calls, in either version ----------------------------------------------------------- */

static fmi2CallbackFunctions callbacks2 = {logger2, calloc, free, NULL, NULL};

static int instantiate(Fmu *f, const char *resources, const char *token) {
    f->instance = f->version == 3
        ? f->v3.instantiate(INSTANCE, token, resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                            logger3, NULL)
        : f->v2.instantiate(INSTANCE, fmi2CoSimulation, token, resources, &callbacks2, fmi2False, fmi2False);
    return f->instance ? 0 : 1;
}

static int enter_initialization(const Fmu *f) {
    if (f->version == 3) return f->v3.enter_initialization(f->instance, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    int status = f->v2.setup_experiment(f->instance, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    return status != OK ? status : (int)f->v2.enter_initialization(f->instance);
}

static int exit_initialization(const Fmu *f) {
    return f->version == 3 ? f->v3.exit_initialization(f->instance) : f->v2.exit_initialization(f->instance);
}

static int apply(const Fmu *f, const Setting *settings, int count) {
    for (int i = 0; i < count; i++) {
        const Setting *s = &settings[i];
        int status = ERROR;
        if (f->version == 2 && s->kind == 'i') {
            fmi2Integer value = (fmi2Integer)s->value;
            status = f->v2.set_integer(f->instance, &s->vr, 1, &value);
        } else if (f->version == 2 && s->kind == 'r') {
            status = f->v2.set_real(f->instance, &s->vr, 1, &s->value);
        } else if (f->version == 3 && s->kind == 'r') {
            status = f->v3.set_float64(f->instance, &s->vr, 1, &s->value, 1);
        } else if (f->version == 3 && s->kind == 'i') {
            fmi3Int32 value = (fmi3Int32)s->value;
            status = f->v3.set_int32(f->instance, &s->vr, 1, &value, 1);
        } else if (f->version == 3 && s->kind == 'l') {
            fmi3Int64 value = (fmi3Int64)s->value;
            status = f->v3.set_int64(f->instance, &s->vr, 1, &value, 1);
        } else if (f->version == 3 && (s->kind == 'u' || s->kind == 's')) {
            fmi3UInt64 value = (fmi3UInt64)s->value;
            status = f->v3.set_uint64(f->instance, &s->vr, 1, &value, 1);
        } else {
            fprintf(stderr, "fmu_host: setting kind %c is not for FMI %d.0\n", s->kind, f->version);
        }
        if (status != OK) return status;
    }
    return OK;
}

static int get_reals(const Fmu *f, const unsigned int *vr, size_t n_vr, double *values, size_t n_values) {
    return f->version == 3 ? f->v3.get_float64(f->instance, vr, n_vr, values, n_values)
                           : f->v2.get_real(f->instance, vr, n_vr, values);
}

static int set_reals(const Fmu *f, const unsigned int *vr, size_t n, const double *values) {
    return f->version == 3 ? f->v3.set_float64(f->instance, vr, n, values, n) : f->v2.set_real(f->instance, vr, n, values);
}

/* One step; *terminated: the FMU ended the run (fmi2Terminated, terminateSimulation). */
static int do_step(const Fmu *f, double t, double h, int no_prior_set, int *terminated) {
    if (f->version == 3) {
        fmi3Boolean event = fmi3True, terminate = fmi3True, early = fmi3True;
        fmi3Float64 last = -1.0;
        int status = f->v3.do_step(f->instance, t, h, no_prior_set, &event, &terminate, &early, &last);
        *terminated = terminate;
        if (event || early || last != (status == OK ? t + h : t)) {
            fprintf(stderr, "fmu_host: fmi3DoStep: eventHandlingNeeded %d earlyReturn %d lastSuccessfulTime %g\n",
                    event, early, last);
            return ERROR;
        }
        return status;
    }
    int status = f->v2.do_step(f->instance, t, h, no_prior_set);
    fmi2Boolean terminate = fmi2False;
    if (status != OK && f->v2.get_boolean_status(f->instance, fmi2Terminated, &terminate) != fmi2OK) return ERROR;
    *terminated = terminate;
    return status;
}

static int output_derivatives(const Fmu *f, const Outputs *o, double *values) {
    int orders[MAX_VARS];
    for (size_t i = 0; i < o->n_vr; i++) orders[i] = 1;
    return f->version == 3 ? f->v3.output_derivatives(f->instance, o->vr, o->n_vr, orders, values, o->n_values)
                           : f->v2.output_derivatives(f->instance, o->vr, o->n_vr, orders, values);
}

static int get_state(const Fmu *f, void **state) {
    return f->version == 3 ? f->v3.get_state(f->instance, state) : f->v2.get_state(f->instance, state);
}

static int set_state(const Fmu *f, void *state) {
    return f->version == 3 ? f->v3.set_state(f->instance, state) : f->v2.set_state(f->instance, state);
}

static int free_state(const Fmu *f, void **state) {
    return f->version == 3 ? f->v3.free_state(f->instance, state) : f->v2.free_state(f->instance, state);
}

/* The state serialised (into a buffer of the size the FMU gives) and deserialised into *copy. */
static int serialize_round_trip(const Fmu *f, void *state, void **copy) {
    size_t size = 0;
    void *c = f->instance;
    CHECK(f->version == 3 ? f->v3.serialized_size(c, state, &size) : f->v2.serialized_size(c, state, &size),
          "SerializedFMUStateSize");
    unsigned char *blob = malloc(size ? size : 1);
    if (!blob) return 1;
    int status = f->version == 3 ? f->v3.serialize(c, state, blob, size) : f->v2.serialize(c, state, (char *)blob, size);
    if (status == OK) {
        status = f->version == 3 ? f->v3.deserialize(c, blob, size, copy) : f->v2.deserialize(c, (char *)blob, size, copy);
    }
    free(blob);
    return status == OK ? 0 : fail("SerializeFMUState / DeserializeFMUState", status);
}

static int terminate(const Fmu *f) {
    return f->version == 3 ? f->v3.terminate(f->instance) : f->v2.terminate(f->instance);
}

static void free_instance(const Fmu *f) {
    if (f->version == 3) f->v3.free_instance(f->instance);
    else f->v2.free_instance(f->instance);
}

/* ---- scenarios ---------------------------------------------------------------------------- */

/* `steps` steps from step index `first`, reading the outputs into `record` after each. */
static int run_steps(const Fmu *f, int first, int steps, const Outputs *o, double *record) {
    for (int k = 0; k < steps; k++) {
        int terminated;
        CHECK(do_step(f, (first + k) * H, H, 0, &terminated), "DoStep");
        CHECK(get_reals(f, o->vr, o->n_vr, record + (size_t)k * o->n_values, o->n_values), "GetReal");
    }
    return 0;
}

static int initialise(const Fmu *f, const Setting *settings, int count) {
    CHECK(enter_initialization(f), "EnterInitializationMode");
    CHECK(apply(f, settings, count), "setting a parameter");
    CHECK(exit_initialization(f), "ExitInitializationMode");
    return 0;
}

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

/* The benchmark: per-call wall time of setReal, doStep and getReal on the hot path. */
static int calls(const Fmu *f, int steps, const Outputs *o, const Setting *settings, int n_settings) {
    unsigned int inputs[MAX_VARS];
    double values[MAX_VARS], read[MAX_VARS];
    size_t n_inputs = 0;
    for (int i = 0; i < n_settings; i++) {
        if (settings[i].kind == 'r') {
            inputs[n_inputs] = settings[i].vr;
            values[n_inputs++] = settings[i].value;
        }
    }
    if (initialise(f, NULL, 0)) return 1;
    double spent[3] = {0, 0, 0};
    for (int k = 0; k < steps; k++) {
        int terminated;
        double t0 = now_ns();
        CHECK(set_reals(f, inputs, n_inputs, values), "SetReal");
        double t1 = now_ns();
        CHECK(do_step(f, k * H, H, 1, &terminated), "DoStep");
        double t2 = now_ns();
        CHECK(get_reals(f, o->vr, o->n_vr, read, o->n_values), "GetReal");
        double t3 = now_ns();
        spent[0] += t1 - t0;
        spent[1] += t2 - t1;
        spent[2] += t3 - t2;
    }
    printf("per call (ns): setReal %.1f doStep %.1f getReal %.1f\n", spent[0] / steps, spent[1] / steps,
           spent[2] / steps);
    fflush(stdout); /* before the exit, which crashes some binaries */
    return 0;
}

static int same(const double *a, const double *b, size_t n, const char *what) {
    if (memcmp(a, b, n * sizeof *a) == 0) return 0;
    fprintf(stderr, "fmu_host: %s: the outputs differ\n", what);
    return 1;
}

static int bad(const Fmu *f, const Setting *settings, int n_settings) {
    CHECK(enter_initialization(f), "EnterInitializationMode");
    CHECK(apply(f, settings, n_settings), "setting a parameter");
    int status = exit_initialization(f);
    return status != ERROR || errors_logged == 0 ? fail("ExitInitializationMode (bad parameter)", status) : 0;
}

static int failing_step(const Fmu *f, int steps, const Outputs *o, const Setting *settings, int n_settings,
                        double *first, double *again) {
    unsigned int inputs[MAX_VARS];
    double good[MAX_VARS];
    for (int i = 0; i < n_settings; i++) {
        if (settings[i].kind != 'r') {
            fprintf(stderr, "fmu_host: the fail scenario sets Real inputs only\n");
            return 1;
        }
        inputs[i] = settings[i].vr;
    }
    void *before = NULL, *refused = NULL;
    size_t size = (size_t)steps * o->n_values;
    if (initialise(f, NULL, 0) || run_steps(f, 0, steps, o, first)) return 1;
    CHECK(get_state(f, &before), "GetFMUState");
    if (run_steps(f, steps, steps, o, first)) return 1; /* the reference */
    CHECK(set_state(f, before), "SetFMUState");
    CHECK(get_reals(f, inputs, (size_t)n_settings, good, (size_t)n_settings), "GetReal (the inputs)");
    CHECK(apply(f, settings, n_settings), "setting the bad input");
    int terminated = 1;
    int status = do_step(f, steps * H, H, 0, &terminated);
    if (status != DISCARD || errors_logged == 0) return fail("DoStep (bad input)", status);
    if (terminated) {
        fprintf(stderr, "fmu_host: the FMU terminated after a refused step\n");
        return 1;
    }
    /* The state the refused step left, with the good inputs: the same steps as the reference. */
    CHECK(get_state(f, &refused), "GetFMUState (after the refused step)");
    CHECK(set_state(f, refused), "SetFMUState (after the refused step)");
    CHECK(set_reals(f, inputs, (size_t)n_settings, good), "SetReal (the inputs back)");
    if (run_steps(f, steps, steps, o, again) || same(first, again, size, "after the refused step")) return 1;
    /* Back to the state before the bad input: the same steps again. */
    CHECK(set_state(f, before), "SetFMUState");
    CHECK(free_state(f, &before), "FreeFMUState");
    CHECK(free_state(f, &refused), "FreeFMUState");
    return run_steps(f, steps, steps, o, again) || same(first, again, size, "restored after the refused step");
}

static int state(const Fmu *f, int steps, const Outputs *o, const Setting *settings, int n_settings, double *first,
                 double *again) {
    void *saved = NULL, *copy = NULL;
    size_t size = (size_t)steps * o->n_values;
    if (initialise(f, settings, n_settings) || run_steps(f, 0, steps, o, first)) return 1;
    CHECK(get_state(f, &saved), "GetFMUState");
    if (serialize_round_trip(f, saved, &copy)) return 1;
    if (run_steps(f, steps, steps, o, first)) return 1;
    CHECK(set_state(f, saved), "SetFMUState");
    if (run_steps(f, steps, steps, o, again) || same(first, again, size, "restored")) return 1;
    CHECK(set_state(f, copy), "SetFMUState (deserialised)");
    if (run_steps(f, steps, steps, o, again) || same(first, again, size, "deserialised")) return 1;
    CHECK(free_state(f, &saved), "FreeFMUState");
    CHECK(free_state(f, &copy), "FreeFMUState");
    return 0;
}

/* The structural parameters (kind s) in Configuration Mode. */
static int configure(const Fmu *f, const Setting *structural, int count) {
    if (count == 0) return 0;
    if (f->version != 3) {
        fprintf(stderr, "fmu_host: structural parameters (s:VR=VALUE) need an FMI 3.0 binary\n");
        return 1;
    }
    CHECK(f->v3.enter_configuration(f->instance), "fmi3EnterConfigurationMode");
    CHECK(apply(f, structural, count), "setting a structural parameter");
    CHECK(f->v3.exit_configuration(f->instance), "fmi3ExitConfigurationMode");
    return 0;
}

static int configuration(const Fmu *f, int steps, const Outputs *o, const Setting *settings, int n_settings,
                         double *record) {
    if (f->version != 3) {
        fprintf(stderr, "fmu_host: the config scenario needs an FMI 3.0 binary\n");
        return 1;
    }
    if (initialise(f, settings, n_settings) || run_steps(f, 0, steps, o, record)) return 1;
    size_t last = o->n_vr - 1;
    int status = get_reals(f, &o->vr[last], 1, record, o->size[last] + 1);
    return status != ERROR || errors_logged == 0 ? fail("fmi3GetFloat64 of one value too many", status) : 0;
}

static int derivatives(const Fmu *f, int steps, const Outputs *o, const Setting *settings, int n_settings,
                       double *y, double *d) {
    if (initialise(f, settings, n_settings)) return 1;
    for (int k = 0; k < steps; k++) {
        int terminated;
        CHECK(do_step(f, k * H, H, 0, &terminated), "DoStep");
        CHECK(get_reals(f, o->vr, o->n_vr, y + (size_t)k * o->n_values, o->n_values), "GetReal");
        CHECK(output_derivatives(f, o, d + (size_t)k * o->n_values), "GetOutputDerivatives");
    }
    for (int k = 1; k + 1 < steps; k++) {
        for (size_t i = 0; i < o->n_values; i++) {
            double derivative = d[(size_t)k * o->n_values + i];
            double central = (y[(size_t)(k + 1) * o->n_values + i] - y[(size_t)(k - 1) * o->n_values + i]) / (2 * H);
            if (!isfinite(derivative) || fabs(derivative - central) > 1e-3 * (1 + fabs(derivative))) {
                fprintf(stderr, "fmu_host: step %d, value %zu: derivative %.17g, central difference %.17g\n", k, i,
                        derivative, central);
                return 1;
            }
        }
    }
    return 0;
}

static int scenario(const Fmu *f, const char *name, int steps, const Outputs *o, const Setting *structural,
                    int n_structural, const Setting *settings, int n_settings) {
    size_t size = (size_t)steps * o->n_values;
    double *first = calloc(size + 1, sizeof *first), *again = calloc(size + 1, sizeof *again);
    int result = 1;
    if (!first || !again) {
        fprintf(stderr, "fmu_host: out of memory\n");
    } else if (configure(f, structural, n_structural)) {
        result = 1;
    } else if (strcmp(name, "clean") == 0) {
        result = initialise(f, settings, n_settings) || run_steps(f, 0, steps, o, first);
    } else if (strcmp(name, "bad") == 0) {
        result = bad(f, settings, n_settings);
    } else if (strcmp(name, "fail") == 0) {
        result = failing_step(f, steps, o, settings, n_settings, first, again);
    } else if (strcmp(name, "state") == 0) {
        result = state(f, steps, o, settings, n_settings, first, again);
    } else if (strcmp(name, "config") == 0) {
        result = configuration(f, steps, o, settings, n_settings, first);
    } else if (strcmp(name, "derivatives") == 0) {
        result = derivatives(f, steps, o, settings, n_settings, first, again);
    } else if (strcmp(name, "calls") == 0) {
        result = calls(f, steps, o, settings, n_settings);
    } else {
        fprintf(stderr, "fmu_host: unknown scenario %s\n", name);
    }
    free(first);
    free(again);
    return result;
}

/* ---- command line ------------------------------------------------------------------------- */

static int parse_outputs(char *text, Outputs *o) {
    o->n_vr = o->n_values = 0;
    for (char *item = strtok(text, ","); item; item = strtok(NULL, ",")) {
        if (o->n_vr == MAX_VARS) return 1;
        char *colon = strchr(item, ':');
        o->vr[o->n_vr] = (unsigned int)strtoul(item, NULL, 10);
        o->size[o->n_vr] = colon ? strtoul(colon + 1, NULL, 10) : 1;
        o->n_values += o->size[o->n_vr++];
    }
    return o->n_vr == 0;
}

static int parse_setting(const char *text, Setting *s) {
    const char *equals = strchr(text, '=');
    if (strlen(text) < 4 || text[1] != ':' || !equals || !strchr("rilus", text[0])) return 1;
    s->kind = text[0];
    s->vr = (unsigned int)strtoul(text + 2, NULL, 10);
    s->value = strtod(equals + 1, NULL);
    return 0;
}

int main(int argc, char **argv) {
    Outputs outputs;
    if (argc < 7 || parse_outputs(argv[6], &outputs)) {
        fprintf(stderr, "usage: fmu_host BINARY RESOURCES TOKEN SCENARIO STEPS OUTPUTS(VR[:N],...) "
                        "[r|i|l|u|s:VR=VALUE...]\n");
        return 2;
    }
    Setting settings[MAX_VARS], structural[MAX_VARS];
    int n_settings = 0, n_structural = 0;
    for (int i = 7; i < argc && n_settings + n_structural < MAX_VARS; i++) {
        Setting s;
        if (parse_setting(argv[i], &s)) {
            fprintf(stderr, "fmu_host: bad setting %s\n", argv[i]);
            return 2;
        }
        if (s.kind == 's') structural[n_structural++] = s;
        else settings[n_settings++] = s;
    }
    Fmu fmu;
    memset(&fmu, 0, sizeof fmu);
    if (load(&fmu, argv[1])) return 1;
    if (instantiate(&fmu, argv[2], argv[3])) {
        fprintf(stderr, "fmu_host: fmi%dInstantiate%s returned NULL\n", fmu.version, fmu.version == 3 ? "CoSimulation" : "");
        return 1;
    }
    int result = scenario(&fmu, argv[4], atoi(argv[5]), &outputs, structural, n_structural, settings, n_settings);
    int terminated = terminate(&fmu);
    free_instance(&fmu);
    if (dlclose(fmu.library) != 0) result = fail("dlclose", 0); /* unloaded, as libcosim does */
    if (result == 0 && terminated != OK) result = fail("Terminate", terminated);
    if (result == 0) printf("fmu_host: %s passed\n", argv[4]);
    return result;
}
