/* A bare FMI 2.0 co-simulation host in C99, as a tool vendor's importer would be: dlopen the
 * FMU's linux64 binary, run one scenario, free the instance, dlclose it and return from main
 * (the exit status is the verdict). Compiled by
 * the tests (tests/test_native.py) with the system cc against FMPy's fmi2Functions.h.
 *
 *   fmu_host BINARY RESOURCE_URI GUID SCENARIO STEPS OUTPUTS [SETTING...]
 *
 * OUTPUTS: comma-separated value references of Real outputs to read after every step.
 * SETTING: r:VR=VALUE (Real) or i:VR=VALUE (Integer), applied as the scenario says:
 *   clean    settings in initialisation mode; STEPS steps of 0.01; every status fmi2OK
 *   bad      settings in initialisation mode; fmi2ExitInitializationMode must return fmi2Error
 *            with an error message logged; then terminate and free
 *   fail     STEPS good steps, save the state, STEPS more (the reference), restore; the
 *            settings, then a step that must return fmi2Discard (or fmi2Error) with an error
 *            logged and fmi2Terminated false; restore again: the STEPS steps must read
 *            bit for bit as the reference
 *   state    STEPS steps, save the state (and a serialised copy), STEPS steps read, restore,
 *            the same STEPS steps must read bit for bit the same; again from the deserialised copy
 *   calls    (benchmarks/run.py) STEPS rounds of fmi2SetReal of the settings' Real inputs, one
 *            fmi2DoStep of 0.01 and fmi2GetReal of the outputs, after the initialisation; prints
 *            the mean wall time per call of each function: "per call (ns): setReal A doStep B
 *            getReal C"
 * Log messages are printed as "[status] instance: message". Exit status 0: all as expected.
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

#define H 0.01
#define MAX_VARS 32

typedef struct {
    void *library;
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
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
} Api;

typedef struct {
    char kind; /* 'r' or 'i' */
    fmi2ValueReference vr;
    double value;
} Setting;

static int errors_logged;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env, (void)category;
    char text[8192];
    va_list arguments;
    va_start(arguments, message);
    vsnprintf(text, sizeof text, message, arguments);
    va_end(arguments);
    if (status >= fmi2Error) errors_logged++;
    printf("[%d] %s: %s\n", (int)status, instance, text);
}

static int fail(const char *what, int status) {
    fprintf(stderr, "fmu_host: %s returned status %d\n", what, status);
    return 1;
}

#define CHECK(call, what)                              \
    do {                                               \
        fmi2Status status_ = (call);                   \
        if (status_ != fmi2OK) return fail(what, status_); \
    } while (0)

static int load(Api *api, const char *path) {
    void *library = api->library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "fmu_host: dlopen: %s\n", dlerror());
        return 1;
    }
    struct { void **slot; const char *name; } table[] = {
        {(void **)&api->instantiate, "fmi2Instantiate"},
        {(void **)&api->free_instance, "fmi2FreeInstance"},
        {(void **)&api->setup_experiment, "fmi2SetupExperiment"},
        {(void **)&api->enter_initialization, "fmi2EnterInitializationMode"},
        {(void **)&api->exit_initialization, "fmi2ExitInitializationMode"},
        {(void **)&api->terminate, "fmi2Terminate"},
        {(void **)&api->get_real, "fmi2GetReal"},
        {(void **)&api->set_real, "fmi2SetReal"},
        {(void **)&api->set_integer, "fmi2SetInteger"},
        {(void **)&api->do_step, "fmi2DoStep"},
        {(void **)&api->get_boolean_status, "fmi2GetBooleanStatus"},
        {(void **)&api->get_state, "fmi2GetFMUstate"},
        {(void **)&api->set_state, "fmi2SetFMUstate"},
        {(void **)&api->free_state, "fmi2FreeFMUstate"},
        {(void **)&api->serialized_size, "fmi2SerializedFMUstateSize"},
        {(void **)&api->serialize, "fmi2SerializeFMUstate"},
        {(void **)&api->deserialize, "fmi2DeSerializeFMUstate"},
    };
    for (size_t i = 0; i < sizeof table / sizeof table[0]; i++) {
        *table[i].slot = dlsym(library, table[i].name);
        if (!*table[i].slot) {
            fprintf(stderr, "fmu_host: %s missing\n", table[i].name);
            return 1;
        }
    }
    return 0;
}

static fmi2Status apply(const Api *api, fmi2Component c, const Setting *settings, int count) {
    for (int i = 0; i < count; i++) {
        fmi2Status status;
        if (settings[i].kind == 'i') {
            fmi2Integer value = (fmi2Integer)settings[i].value;
            status = api->set_integer(c, &settings[i].vr, 1, &value);
        } else {
            status = api->set_real(c, &settings[i].vr, 1, &settings[i].value);
        }
        if (status != fmi2OK) return status;
    }
    return fmi2OK;
}

/* `steps` steps from step index `first`, reading the outputs into `record` after each. */
static int run_steps(const Api *api, fmi2Component c, int first, int steps, const fmi2ValueReference *outputs,
                     int n_outputs, double *record) {
    for (int k = 0; k < steps; k++) {
        CHECK(api->do_step(c, (first + k) * H, H, fmi2False), "fmi2DoStep");
        CHECK(api->get_real(c, outputs, (size_t)n_outputs, record + (size_t)k * n_outputs), "fmi2GetReal");
    }
    return 0;
}

static int initialise(const Api *api, fmi2Component c, const Setting *settings, int count) {
    CHECK(api->setup_experiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
    CHECK(api->enter_initialization(c), "fmi2EnterInitializationMode");
    CHECK(apply(api, c, settings, count), "setting a parameter");
    CHECK(api->exit_initialization(c), "fmi2ExitInitializationMode");
    return 0;
}

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

/* The benchmark: per-call wall time of setReal, doStep and getReal on the hot path. */
static int calls(const Api *api, fmi2Component c, int steps, const fmi2ValueReference *outputs, int n_outputs,
                 const Setting *settings, int n_settings) {
    fmi2ValueReference inputs[MAX_VARS];
    double values[MAX_VARS], read[MAX_VARS];
    int n_inputs = 0;
    for (int i = 0; i < n_settings; i++) {
        if (settings[i].kind == 'r') {
            inputs[n_inputs] = settings[i].vr;
            values[n_inputs++] = settings[i].value;
        }
    }
    if (initialise(api, c, NULL, 0)) return 1;
    double spent[3] = {0, 0, 0};
    for (int k = 0; k < steps; k++) {
        double t0 = now_ns();
        CHECK(api->set_real(c, inputs, (size_t)n_inputs, values), "fmi2SetReal");
        double t1 = now_ns();
        CHECK(api->do_step(c, k * H, H, fmi2True), "fmi2DoStep");
        double t2 = now_ns();
        CHECK(api->get_real(c, outputs, (size_t)n_outputs, read), "fmi2GetReal");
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

static int scenario(const Api *api, fmi2Component c, const char *name, int steps, const fmi2ValueReference *outputs,
                    int n_outputs, const Setting *settings, int n_settings) {
    size_t size = (size_t)steps * (size_t)n_outputs;
    double *first = calloc(size + 1, sizeof *first), *again = calloc(size + 1, sizeof *again);
    int result = 1;
    if (!first || !again) goto done;
    if (strcmp(name, "clean") == 0) {
        result = initialise(api, c, settings, n_settings) || run_steps(api, c, 0, steps, outputs, n_outputs, first);
    } else if (strcmp(name, "bad") == 0) {
        CHECK(api->setup_experiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
        CHECK(api->enter_initialization(c), "fmi2EnterInitializationMode");
        CHECK(apply(api, c, settings, n_settings), "setting a parameter");
        fmi2Status status = api->exit_initialization(c);
        result = status != fmi2Error || errors_logged == 0 ? fail("fmi2ExitInitializationMode (bad parameter)", status)
                                                          : 0;
    } else if (strcmp(name, "fail") == 0) {
        fmi2FMUstate before = NULL;
        fmi2Boolean terminated = fmi2True;
        if (initialise(api, c, NULL, 0) || run_steps(api, c, 0, steps, outputs, n_outputs, first)) goto done;
        CHECK(api->get_state(c, &before), "fmi2GetFMUstate");
        if (run_steps(api, c, steps, steps, outputs, n_outputs, first)) goto done; /* the reference */
        CHECK(api->set_state(c, before), "fmi2SetFMUstate");
        CHECK(apply(api, c, settings, n_settings), "setting the bad input");
        fmi2Status status = api->do_step(c, steps * H, H, fmi2False);
        if ((status != fmi2Discard && status != fmi2Error) || errors_logged == 0) {
            result = fail("fmi2DoStep (bad input)", status);
            goto done;
        }
        CHECK(api->get_boolean_status(c, fmi2Terminated, &terminated), "fmi2GetBooleanStatus");
        if (terminated != fmi2False) {
            fprintf(stderr, "fmu_host: fmi2Terminated is true after a refused step\n");
            goto done;
        }
        /* Back to the state before the bad input: the same steps must read as the reference. */
        CHECK(api->set_state(c, before), "fmi2SetFMUstate");
        CHECK(api->free_state(c, &before), "fmi2FreeFMUstate");
        result = run_steps(api, c, steps, steps, outputs, n_outputs, again) || same(first, again, size, "after the refused step");
    } else if (strcmp(name, "state") == 0) {
        fmi2FMUstate saved = NULL, copy = NULL;
        size_t bytes = 0;
        if (initialise(api, c, settings, n_settings) || run_steps(api, c, 0, steps, outputs, n_outputs, first)) goto done;
        CHECK(api->get_state(c, &saved), "fmi2GetFMUstate");
        CHECK(api->serialized_size(c, saved, &bytes), "fmi2SerializedFMUstateSize");
        fmi2Byte *blob = malloc(bytes ? bytes : 1);
        if (!blob) goto done;
        CHECK(api->serialize(c, saved, blob, bytes), "fmi2SerializeFMUstate");
        CHECK(api->deserialize(c, blob, bytes, &copy), "fmi2DeSerializeFMUstate");
        free(blob);
        if (run_steps(api, c, steps, steps, outputs, n_outputs, first)) goto done;
        CHECK(api->set_state(c, saved), "fmi2SetFMUstate");
        if (run_steps(api, c, steps, steps, outputs, n_outputs, again) || same(first, again, size, "restored")) goto done;
        CHECK(api->set_state(c, copy), "fmi2SetFMUstate (deserialised)");
        if (run_steps(api, c, steps, steps, outputs, n_outputs, again) || same(first, again, size, "deserialised"))
            goto done;
        CHECK(api->free_state(c, &saved), "fmi2FreeFMUstate");
        CHECK(api->free_state(c, &copy), "fmi2FreeFMUstate");
        result = 0;
    } else if (strcmp(name, "calls") == 0) {
        result = calls(api, c, steps, outputs, n_outputs, settings, n_settings);
    } else {
        fprintf(stderr, "fmu_host: unknown scenario %s\n", name);
    }
done:
    free(first);
    free(again);
    return result;
}

int main(int argc, char **argv) {
    if (argc < 7) {
        fprintf(stderr, "usage: fmu_host BINARY RESOURCE_URI GUID SCENARIO STEPS OUTPUTS [r:VR=VALUE|i:VR=VALUE...]\n");
        return 2;
    }
    fmi2ValueReference outputs[MAX_VARS];
    int n_outputs = 0;
    for (char *item = strtok(argv[6], ","); item && n_outputs < MAX_VARS;
         item = strtok(NULL, ",")) {
        outputs[n_outputs++] = (fmi2ValueReference)strtoul(item, NULL, 10);
    }
    Setting settings[MAX_VARS];
    int n_settings = 0;
    for (int i = 7; i < argc && n_settings < MAX_VARS; i++, n_settings++) {
        char *equals = strchr(argv[i], '=');
        if (strlen(argv[i]) < 4 || argv[i][1] != ':' || !equals) {
            fprintf(stderr, "fmu_host: bad setting %s\n", argv[i]);
            return 2;
        }
        settings[n_settings].kind = argv[i][0];
        settings[n_settings].vr = (fmi2ValueReference)strtoul(argv[i] + 2, NULL, 10);
        settings[n_settings].value = strtod(equals + 1, NULL);
    }
    Api api;
    if (load(&api, argv[1])) return 1;
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = api.instantiate("host", fmi2CoSimulation, argv[3], argv[2], &callbacks, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fmu_host: fmi2Instantiate returned NULL\n");
        return 1;
    }
    int result = scenario(&api, c, argv[4], atoi(argv[5]), outputs, n_outputs, settings, n_settings);
    fmi2Status terminated = api.terminate(c);
    api.free_instance(c);
    if (dlclose(api.library) != 0) result = fail("dlclose", 0); /* unloaded, as libcosim does */
    if (result == 0 && terminated != fmi2OK) result = fail("fmi2Terminate", terminated);
    if (result == 0) printf("fmu_host: %s passed\n", argv[4]);
    return result;
}
