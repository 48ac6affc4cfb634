/* fmi_run: one fixed co-simulation call sequence on an FMU binary, for comparing the binaries
 * of one FMU built for different platforms (native, Windows under Wine, aarch64 under
 * qemu-user): instantiate, initialize, STEPS doSteps of size H with the inputs set before each,
 * the outputs read after initialization and after every step.
 *
 *   fmi_run FMI_VERSION LIBRARY TOKEN STEPS H INPUTS OUTPUTS
 *     INPUTS   "-" (none) or comma-separated vr:offset:amplitude:period, the input offset + amplitude * w(k)
 *              at step k, w a triangle wave of `period` steps in [-1, 1] (exact in IEEE
 *              arithmetic: the inputs are the same bits on every platform)
 *     OUTPUTS  comma-separated value references of Float64 (FMI 2 Real) outputs
 *
 * Prints one line per read: the step index and the outputs as the hex digits of their IEEE
 * bits (exact, whatever the platform's printf does with decimals). Exit code 0; 1 on any
 * status other than OK (printed with the function name), 2 on bad arguments or loading. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi_load.h"

#define MAX_VARS 64

typedef struct { unsigned vr; double offset, amplitude; long period; } input_spec;

static input_spec inputs[MAX_VARS];
static unsigned input_vrs[MAX_VARS], output_vrs[MAX_VARS];
static size_t n_inputs, n_outputs;

static double triangle(long k, long period) {
    const long phase = k % period;
    const double x = (double)phase / (double)period;      /* [0, 1) */
    return x < 0.5 ? 4.0 * x - 1.0 : 3.0 - 4.0 * x;
}

static int parse_inputs(char *text) {
    char *item;
    if (strcmp(text, "-") == 0) return 1;            /* no inputs */
    for (item = strtok(text, ","); item; item = strtok(NULL, ",")) {
        input_spec *in = &inputs[n_inputs];
        if (n_inputs == MAX_VARS ||
            sscanf(item, "%u:%lf:%lf:%ld", &in->vr, &in->offset, &in->amplitude, &in->period) != 4 ||
            in->period <= 0)
            return 0;
        input_vrs[n_inputs++] = in->vr;
    }
    return 1;
}

static int parse_outputs(char *text) {
    char *item;
    for (item = strtok(text, ","); item; item = strtok(NULL, ",")) {
        if (n_outputs == MAX_VARS || sscanf(item, "%u", &output_vrs[n_outputs]) != 1) return 0;
        n_outputs++;
    }
    return n_outputs > 0;
}

static void input_values(long k, double *values) {
    size_t i;
    for (i = 0; i < n_inputs; i++)
        values[i] = inputs[i].offset + inputs[i].amplitude * triangle(k, inputs[i].period);
}

static void print_row(long k, const double *values) {
    size_t i;
    printf("%ld", k);
    for (i = 0; i < n_outputs; i++) {
        unsigned long long bits;
        memcpy(&bits, &values[i], sizeof bits);
        printf(" %016llx", bits);
    }
    printf("\n");
}

static int failed(const char *function, int status) {
    printf("status %s %d\n", function, status);
    return 1;
}

/* ---- FMI 2 ---- */

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                    fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "[%s %d %s] ", name ? name : "?", (int)status, category ? category : "?");
    va_start(args, message);
    if (message) vfprintf(stderr, message, args);
    va_end(args);
    fprintf(stderr, "\n");
}

static int run_fmi2(fmu_library lib, const char *token, long steps, double h) {
    static fmi2InstantiateTYPE *fmi2Instantiate;
    static fmi2SetupExperimentTYPE *fmi2SetupExperiment;
    static fmi2EnterInitializationModeTYPE *fmi2EnterInitializationMode;
    static fmi2ExitInitializationModeTYPE *fmi2ExitInitializationMode;
    static fmi2SetRealTYPE *fmi2SetReal;
    static fmi2GetRealTYPE *fmi2GetReal;
    static fmi2DoStepTYPE *fmi2DoStep;
    static fmi2TerminateTYPE *fmi2Terminate;
    static fmi2FreeInstanceTYPE *fmi2FreeInstance;
    fmi2CallbackFunctions callbacks = {logger2, calloc, free, NULL, NULL};
    double in[MAX_VARS], out[MAX_VARS];
    fmi2Component c;
    fmi2Status s;
    long k;

    FMU_LOAD(lib, fmi2Instantiate); FMU_LOAD(lib, fmi2SetupExperiment);
    FMU_LOAD(lib, fmi2EnterInitializationMode); FMU_LOAD(lib, fmi2ExitInitializationMode);
    FMU_LOAD(lib, fmi2SetReal); FMU_LOAD(lib, fmi2GetReal); FMU_LOAD(lib, fmi2DoStep);
    FMU_LOAD(lib, fmi2Terminate); FMU_LOAD(lib, fmi2FreeInstance);
    if (!fmi2Instantiate || !fmi2SetupExperiment || !fmi2EnterInitializationMode ||
        !fmi2ExitInitializationMode || !fmi2SetReal || !fmi2GetReal || !fmi2DoStep ||
        !fmi2Terminate || !fmi2FreeInstance) {
        fprintf(stderr, "fmi_run: an FMI 2 co-simulation function is missing\n");
        return 2;
    }
    c = fmi2Instantiate("fmi_run", fmi2CoSimulation, token, "file:///", &callbacks, fmi2False, fmi2False);
    if (!c) return failed("fmi2Instantiate", -1);
    if ((s = fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0)) != fmi2OK)
        return failed("fmi2SetupExperiment", s);
    input_values(0, in);
    if ((s = fmi2SetReal(c, input_vrs, n_inputs, in)) != fmi2OK) return failed("fmi2SetReal", s);
    if ((s = fmi2EnterInitializationMode(c)) != fmi2OK) return failed("fmi2EnterInitializationMode", s);
    if ((s = fmi2ExitInitializationMode(c)) != fmi2OK) return failed("fmi2ExitInitializationMode", s);
    if ((s = fmi2GetReal(c, output_vrs, n_outputs, out)) != fmi2OK) return failed("fmi2GetReal", s);
    print_row(0, out);
    for (k = 0; k < steps; k++) {
        input_values(k, in);
        if ((s = fmi2SetReal(c, input_vrs, n_inputs, in)) != fmi2OK) return failed("fmi2SetReal", s);
        if ((s = fmi2DoStep(c, (double)k * h, h, fmi2True)) != fmi2OK) return failed("fmi2DoStep", s);
        if ((s = fmi2GetReal(c, output_vrs, n_outputs, out)) != fmi2OK) return failed("fmi2GetReal", s);
        print_row(k + 1, out);
    }
    if ((s = fmi2Terminate(c)) != fmi2OK) return failed("fmi2Terminate", s);
    fmi2FreeInstance(c);
    return 0;
}

/* ---- FMI 3 ---- */

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                    fmi3String message) {
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category ? category : "?", message ? message : "");
}

static int run_fmi3(fmu_library lib, const char *token, long steps, double h) {
    static fmi3InstantiateCoSimulationTYPE *fmi3InstantiateCoSimulation;
    static fmi3EnterInitializationModeTYPE *fmi3EnterInitializationMode;
    static fmi3ExitInitializationModeTYPE *fmi3ExitInitializationMode;
    static fmi3SetFloat64TYPE *fmi3SetFloat64;
    static fmi3GetFloat64TYPE *fmi3GetFloat64;
    static fmi3DoStepTYPE *fmi3DoStep;
    static fmi3TerminateTYPE *fmi3Terminate;
    static fmi3FreeInstanceTYPE *fmi3FreeInstance;
    double in[MAX_VARS], out[MAX_VARS];
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    fmi3Instance c;
    fmi3Status s;
    long k;

    FMU_LOAD(lib, fmi3InstantiateCoSimulation); FMU_LOAD(lib, fmi3EnterInitializationMode);
    FMU_LOAD(lib, fmi3ExitInitializationMode); FMU_LOAD(lib, fmi3SetFloat64);
    FMU_LOAD(lib, fmi3GetFloat64); FMU_LOAD(lib, fmi3DoStep); FMU_LOAD(lib, fmi3Terminate);
    FMU_LOAD(lib, fmi3FreeInstance);
    if (!fmi3InstantiateCoSimulation || !fmi3EnterInitializationMode || !fmi3ExitInitializationMode ||
        !fmi3SetFloat64 || !fmi3GetFloat64 || !fmi3DoStep || !fmi3Terminate || !fmi3FreeInstance) {
        fprintf(stderr, "fmi_run: an FMI 3 co-simulation function is missing\n");
        return 2;
    }
    c = fmi3InstantiateCoSimulation("fmi_run", token, NULL, fmi3False, fmi3False, fmi3False, fmi3False,
                                    NULL, 0, NULL, logger3, NULL);
    if (!c) return failed("fmi3InstantiateCoSimulation", -1);
    input_values(0, in);
    if ((s = fmi3SetFloat64(c, input_vrs, n_inputs, in, n_inputs)) != fmi3OK) return failed("fmi3SetFloat64", s);
    if ((s = fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0)) != fmi3OK)
        return failed("fmi3EnterInitializationMode", s);
    if ((s = fmi3ExitInitializationMode(c)) != fmi3OK) return failed("fmi3ExitInitializationMode", s);
    if ((s = fmi3GetFloat64(c, output_vrs, n_outputs, out, n_outputs)) != fmi3OK)
        return failed("fmi3GetFloat64", s);
    print_row(0, out);
    for (k = 0; k < steps; k++) {
        input_values(k, in);
        if ((s = fmi3SetFloat64(c, input_vrs, n_inputs, in, n_inputs)) != fmi3OK)
            return failed("fmi3SetFloat64", s);
        s = fmi3DoStep(c, (double)k * h, h, fmi3True, &event, &terminate, &early, &last);
        if (s != fmi3OK) return failed("fmi3DoStep", s);
        if ((s = fmi3GetFloat64(c, output_vrs, n_outputs, out, n_outputs)) != fmi3OK)
            return failed("fmi3GetFloat64", s);
        print_row(k + 1, out);
    }
    if ((s = fmi3Terminate(c)) != fmi3OK) return failed("fmi3Terminate", s);
    fmi3FreeInstance(c);
    return 0;
}

int main(int argc, char **argv) {
    fmu_library lib;
    long steps;
    double h;
    int version, code;
    if (argc != 8) {
        fprintf(stderr, "usage: fmi_run FMI_VERSION LIBRARY TOKEN STEPS H INPUTS OUTPUTS\n");
        return 2;
    }
    version = atoi(argv[1]);
    steps = atol(argv[4]);
    h = atof(argv[5]);
    if ((version != 2 && version != 3) || steps < 0 || !(h > 0.0) || !parse_inputs(argv[6]) ||
        !parse_outputs(argv[7])) {
        fprintf(stderr, "fmi_run: bad arguments\n");
        return 2;
    }
    lib = fmu_open(argv[2]);
    if (!lib) {
        fprintf(stderr, "fmi_run: cannot load %s\n", argv[2]);
        return 2;
    }
    code = version == 2 ? run_fmi2(lib, argv[3], steps, h) : run_fmi3(lib, argv[3], steps, h);
    fflush(stdout);
    fmu_close(lib);
    return code;
}
