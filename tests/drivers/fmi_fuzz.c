/* fmi_fuzz: a seeded, reproducible fuzzer of FMI 2 and FMI 3 co-simulation call sequences.
 *
 *   fmi_fuzz FMI_VERSION LIBRARY TOKEN SEED CALLS VARIABLES [OPTIONS]
 *     VARIABLES  comma-separated vr:TC, T the type (r Real/Float64, i Integer/Int32,
 *                b Boolean, s String), C the causality (p parameter, i input, o output,
 *                x independent, l anything else), as in the FMU's modelDescription.xml
 *     OPTIONS    -v          print every call
 *                -keepstates free instances with FMU states still allocated (FMI allows it;
 *                            the FMU must free them: LeakSanitizer checks)
 *                -range VR:LO:HI  a Float64 variable whose documented range is [LO, HI] (the
 *                            modelDescription's min/max): a Set returning OK for a value outside
 *                            it (or NaN) is a finding; values at and beyond its ends are tried
 *
 * Loads the binary (dlopen / LoadLibrary) and issues CALLS FMI calls chosen by a PRNG seeded
 * with SEED: mostly a valid sequence (instantiate, initialize, steps, get/set, FMU states,
 * serialize/deserialize, terminate, reset, free) with random arguments (NaN, inf, huge,
 * negative or zero step sizes, communication points off the FMU's time, wrong value references
 * and types, corrupted serialized states, short buffers announced as such), mixed with calls in
 * the wrong order. The fuzzer itself never does what no FMU can defend against (a freed
 * instance or FMU state used again, a buffer shorter than the size it passes, a NULL array
 * with a non-zero count).
 *
 * Checks: nothing crashes (run it under ASan/UBSan); every Float64 output the FMU returns with
 * status OK is finite (after every successful doStep, initialization, setFMUState and
 * deserialization all outputs are read); no getter or setter returns OK for a value reference
 * the model description does not list with that type; no Set returns OK for a value outside a
 * -range; no doStep returns OK for a step that ends at a non-finite time (DBL_MAX + DBL_MAX) or
 * from a communication point off the FMU's time (start times near DBL_MAX, huge h). The first findings are printed with the
 * seed, the call index and the calls before them; the last line is a summary with a checksum of
 * the whole sequence (the same for the same seed and FMU). Exit code: 0, 3 with findings,
 * 2 on bad arguments. */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi_load.h"

#define MAX_VARS 256
#define SLOTS 2
#define STATES 3
#define BLOBS 3
#define TRACE 24
#define MAX_FINDINGS 10

/* ---- PRNG (xorshift64*; splitmix64 seeding) ---- */

static uint64_t rng_state;

static void rng_seed(uint64_t seed) {
    uint64_t z = seed + 0x9E3779B97F4A7C15ull;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    rng_state = (z ^ (z >> 31)) | 1u;
}

static uint64_t rng_next(void) {
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return rng_state * 0x2545F4914F6CDD1Dull;
}

static unsigned rnd(unsigned n) { return n ? (unsigned)(rng_next() % n) : 0; }
static int chance(unsigned percent) { return rnd(100) < percent; }
static double uniform(double lo, double hi) { return lo + (hi - lo) * (double)(rng_next() >> 11) * 0x1p-53; }

/* ---- the variables of the FMU ---- */

typedef struct { unsigned vr; char type, causality; } variable;
typedef struct { unsigned vr; double lo, hi; } value_range;
#define MAX_RANGES 16
static value_range ranges[MAX_RANGES];
static size_t n_ranges;

static variable vars[MAX_VARS];
static size_t n_vars;

static int parse_variables(char *text) {
    char *item;
    for (item = strtok(text, ","); item; item = strtok(NULL, ",")) {
        char tc[3] = {0, 0, 0};
        if (n_vars == MAX_VARS || sscanf(item, "%u:%2s", &vars[n_vars].vr, tc) != 2 || !tc[1]) return 0;
        vars[n_vars].type = tc[0];
        vars[n_vars].causality = tc[1];
        n_vars++;
    }
    return n_vars > 0;
}

static int is_listed(unsigned vr, char type) {
    size_t i;
    for (i = 0; i < n_vars; i++)
        if (vars[i].vr == vr && vars[i].type == type) return 1;
    return 0;
}

static int is_output(unsigned vr) {
    size_t i;
    for (i = 0; i < n_vars; i++)
        if (vars[i].vr == vr && vars[i].causality == 'o') return 1;
    return 0;
}

/* a value reference: mostly one of `type` (preferring `causality` when given), else any listed
 * one (another type), else one that does not exist */
static unsigned pick_vr(char type, char causality) {
    unsigned k = rnd(100);
    size_t i, n = 0;
    unsigned candidates[MAX_VARS];
    if (k < 80) {
        for (i = 0; i < n_vars; i++)
            if (vars[i].type == type && (!causality || vars[i].causality == causality || chance(20)))
                candidates[n++] = vars[i].vr;
        if (n) return candidates[rnd((unsigned)n)];
    }
    if (k < 90 && n_vars) return vars[rnd((unsigned)n_vars)].vr;
    switch (rnd(4)) {
    case 0: return 0xFFFFFFFFu;
    case 1: return 1000000u + rnd(10);
    case 2: return (unsigned)n_vars + 1 + rnd(5);
    default: return rnd(64);
    }
}

/* a count of value references: 0 .. all of them, sometimes more */
static size_t pick_count(void) {
    unsigned k = rnd(100);
    if (k < 10) return 0;
    if (k < 60) return 1;
    if (k < 95) return 1 + rnd(6);
    return 1 + rnd(40);
}

/* ---- values ---- */

static double nasty_double(void) {
    static const double pool[] = {0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 1e-3, -1e-3, 1e-300, -1e-300,
                                  5e-324, 1e300, -1e300, DBL_MAX, -DBL_MAX, 1e9, 1e11, 6.0, 0.3};
    unsigned k = rnd(100);
    if (k < 45) return uniform(-5.0, 5.0);
    if (k < 55) return INFINITY * (chance(50) ? 1.0 : -1.0);
    if (k < 65) return NAN;
    if (k < 75) return (chance(50) ? 1.0 : -1.0) * pow(10.0, uniform(-30.0, 30.0));
    return pool[rnd((unsigned)(sizeof pool / sizeof pool[0]))];
}

static double step_size(void) {
    static const double pool[] = {1e-3, 1e-3, 1e-3, 1e-3, 1e-2, 1e-6, 0.1, 1.0, 10.0, 0.0, -1e-3,
                                  -1.0, 1e-300, 5e-324, 1e300, DBL_MAX, 1e20, 0x1p1023, DBL_MAX / 2};
    unsigned k = rnd(100);
    if (k < 5) return NAN;
    if (k < 8) return INFINITY;
    if (k < 10) return -INFINITY;
    return pool[rnd((unsigned)(sizeof pool / sizeof pool[0]))];
}

/* a start time: mostly 0, often near the ends of the double range (a step from there overflows) */
static double start_time(void) {
    static const double pool[] = {DBL_MAX, -DBL_MAX, 0x1p1023, DBL_MAX / 2, 1e300, 1e20, -1e20, 1e16};
    unsigned k = rnd(100);
    if (k < 70) return 0.0;
    if (k < 85) return pool[rnd((unsigned)(sizeof pool / sizeof pool[0]))];
    return nasty_double();
}

/* a value for a variable with a documented range: its ends, just beyond them, far beyond */
static double range_probe(const value_range *r) {
    const double pool[] = {r->lo, r->hi, nextafter(r->lo, -INFINITY), nextafter(r->hi, INFINITY), 0.0, -r->hi,
                           1.0, 2.0, 1e300, DBL_MAX, NAN, INFINITY, 0.5 * (r->lo + r->hi)};
    return pool[rnd((unsigned)(sizeof pool / sizeof pool[0]))];
}

static float nasty_float(void) {
    static const float pool[] = {0.0f, -1.0f, 1e-30f, 3.4e38f, -3.4e38f};
    unsigned k = rnd(10);
    return k < 5 ? (float)uniform(-5.0, 5.0) : k < 6 ? NAN : k < 7 ? INFINITY : pool[rnd(5)];
}

static int nasty_int(void) {
    static const int pool[] = {0, 1, -1, 2, 100, -100, 2147483647, -2147483647 - 1};
    return chance(50) ? (int)rnd(5) - 2 : pool[rnd(8)];
}

static const char *nasty_string(void) {
    static const char *pool[] = {"", "a", "fuzz", "%s%s%s%s%n", "%d %x %p", "\xff\xfe\x80",
                                 "quote\"and\\back", "line\nbreak", "logAll", "logStatusError"};
    return pool[rnd(10)];
}

/* ---- trace, findings, checksum ---- */

static char trace[TRACE][256];
static unsigned long long n_calls, limit, findings, statuses[6];
static unsigned long long oom_calls;
static uint64_t checksum = 1469598103934665603ull;
static uint64_t seed_value;
static int verbose;
static const char *fuzz_token;

static void mix(uint64_t v) {
    int i;
    for (i = 0; i < 8; i++) {
        checksum ^= (v >> (8 * i)) & 0xFF;
        checksum *= 1099511628211ull;
    }
}

/* "vr=value" of the first values of a Set call, for the trace */
static const char *pairs(const unsigned *vrs, const double *values, size_t n) {
    static char text[200];
    size_t i, used = 0;
    text[0] = '\0';
    for (i = 0; i < n && used < sizeof text - 40; i++)
        used += (size_t)snprintf(text + used, sizeof text - used, "%s%u=%.17g", i ? " " : "", vrs[i], values[i]);
    if (i < n) snprintf(text + used, sizeof text - used, " ...");
    return text;
}

static void record(const char *fmt, ...) {
    va_list args;
    char *line = trace[n_calls % TRACE];
    va_start(args, fmt);
    vsnprintf(line, sizeof trace[0], fmt, args);
    va_end(args);
    if (verbose) printf("#%llu %s\n", n_calls, line);
}

static void finding(const char *what) {
    unsigned long long k, first;
    findings++;
    if (findings > MAX_FINDINGS) return;
    printf("FINDING %llu: seed %llu, call %llu: %s\n", findings, (unsigned long long)seed_value, n_calls, what);
    first = n_calls >= TRACE ? n_calls - TRACE + 1 : 0;
    for (k = first; k <= n_calls; k++) printf("    #%llu %s\n", k, trace[k % TRACE]);
}

static int status_of(int s) {
    statuses[(s >= 0 && s <= 4) ? s : 5]++;
    mix((uint64_t)(unsigned)s);
    return s;
}

/* after the call: `ok` is the status OK; vrs/n: the value references it took; `type` their
 * type. An OK for an unlisted (or other-type) value reference is a finding. */
static void check_vrs(int ok, const unsigned *vrs, size_t n, char type, const char *function) {
    size_t i;
    char what[160];
    if (!ok) return;
    for (i = 0; i < n; i++)
        if (!is_listed(vrs[i], type)) {
            snprintf(what, sizeof what, "%s returned OK for value reference %u, which is not a variable of type %c",
                     function, vrs[i], type);
            finding(what);
            return;
        }
}

static void check_finite(int ok, const unsigned *vrs, const double *values, size_t n, const char *function) {
    size_t i;
    char what[160];
    if (!ok) return;                  /* values are undefined unless the status is OK */
    for (i = 0; i < n; i++) {
        uint64_t bits;
        memcpy(&bits, &values[i], sizeof bits);
        mix(bits);
        if (is_output(vrs[i]) && !isfinite(values[i])) {
            snprintf(what, sizeof what, "%s returned OK with output vr %u = %g", function, vrs[i], values[i]);
            finding(what);
            return;
        }
    }
}

/* a Set returned OK: every value of a variable with a documented range must lie in it */
static void check_ranges(int ok, const unsigned *vrs, const double *values, size_t n, const char *function) {
    size_t i, j;
    char what[200];
    if (!ok) return;
    for (i = 0; i < n; i++)
        for (j = 0; j < n_ranges; j++)
            if (vrs[i] == ranges[j].vr && !(values[i] >= ranges[j].lo && values[i] <= ranges[j].hi)) {
                snprintf(what, sizeof what, "%s returned OK for vr %u = %.17g outside its range [%.17g, %.17g]",
                         function, vrs[i], values[i], ranges[j].lo, ranges[j].hi);
                finding(what);
                return;
            }
}

/* a doStep from t over h returned OK: it must end at a finite later time, and start from the FMU's
 * own time when the fuzzer knows it (within 1e-9 relative: the FMUs allow 1e-13) */
static void check_step(int ok, int time_known, double fmu_time, double t, double h, const char *function) {
    char what[200];
    if (!ok) return;
    if (!isfinite(t + h) || !(t + h > t)) {
        snprintf(what, sizeof what, "%s returned OK for a step of %.17g from %.17g, which ends at %.17g",
                 function, h, t, t + h);
        finding(what);
    } else if (time_known && !(fabs(t - fmu_time) <= 1e-9 * fmax(1.0, fabs(fmu_time)))) {
        snprintf(what, sizeof what, "%s returned OK for the communication point %.17g, but the FMU's time is %.17g",
                 function, t, fmu_time);
        finding(what);
    }
}

/* with a documented range, sometimes aim the first value of a Set at it */
static void aim_at_range(unsigned *vrs, double *values, size_t n) {
    if (n && n_ranges && chance(20)) {
        const value_range *r = &ranges[rnd((unsigned)n_ranges)];
        vrs[0] = r->vr;
        values[0] = range_probe(r);
    }
}

/* ---- callbacks ---- */

static unsigned long long log_messages;
static int oom_armed;          /* the next allocation through the callbacks fails */

static void *fuzz_calloc(size_t n, size_t size) {
    if (oom_armed) {
        oom_armed = 0;
        oom_calls++;
        return NULL;
    }
    return calloc(n, size);
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    char text[1024];
    va_list args;
    (void)env;
    log_messages++;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "(null message)", args);
    va_end(args);
    if (verbose) printf("    log %s %d %s: %s\n", name ? name : "(null)", (int)status, category ? category : "(null)", text);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    log_messages++;
    if (verbose) printf("    log %d %s: %s\n", (int)status, category ? category : "(null)", message ? message : "(null)");
    if (message) mix(strlen(message));
}

/* ---- shared per-instance bookkeeping ---- */

enum { S_NONE, S_INSTANTIATED, S_INIT, S_STEP, S_TERMINATED };
static const char *state_names[] = {"none", "instantiated", "init", "step", "terminated"};

typedef struct {
    void *instance;
    int state;
    double time;
    int time_known;             /* 0 after an FMU state was set: time is the state's, unknown here */
    void *fmu_states[STATES];
} slot_t;

static slot_t slots[SLOTS];
static unsigned char *blobs[BLOBS];
static size_t blob_sizes[BLOBS];

static const char *instance_name(void) {
    static char longname[5000];
    unsigned k = rnd(100);
    if (k < 70) return "fuzz";
    if (k < 80) return "%s%n%s%n";
    if (k < 85) return "";
    if (k < 90) return NULL;
    if (k < 95) return "name with \"quotes\" and \xc3\xa9";
    memset(longname, 'x', sizeof longname - 1);
    longname[sizeof longname - 1] = '\0';
    return longname;
}

/* a copy of a serialized state, corrupted or not; *size is the size of the returned buffer */
static unsigned char *corrupted_blob(size_t *size) {
    unsigned char *copy;
    size_t n, i, k = rnd(BLOBS), mode = rnd(100);
    if (!blobs[k]) {
        n = 1 + rnd(256);
        copy = malloc(n);
        for (i = 0; i < n; i++) copy[i] = (unsigned char)rnd(256);
        *size = n;
        return copy;
    }
    n = blob_sizes[k];
    if (mode >= 90 && n > 1) n = rnd((unsigned)n);           /* truncated */
    else if (mode >= 85) n += 1 + rnd(64);                   /* longer than written */
    copy = malloc(n ? n : 1);
    memset(copy, 0, n ? n : 1);
    memcpy(copy, blobs[k], n < blob_sizes[k] ? n : blob_sizes[k]);
    if (mode < 40) {
        /* intact */
    } else if (mode < 60) {                                   /* flip some bits */
        for (i = 0; i < 1 + rnd(4) && n; i++) copy[rnd((unsigned)n)] ^= (unsigned char)(1u << rnd(8));
    } else if (mode < 80) {                                   /* doubles replaced by garbage */
        for (i = 0; i < 1 + rnd(3) && n >= 8; i++) {
            double v = nasty_double();
            memcpy(copy + 8 * rnd((unsigned)(n / 8)), &v, 8);
        }
    } else if (mode < 85) {                                   /* random bytes */
        for (i = 0; i < n; i++) copy[i] = (unsigned char)rnd(256);
    }
    *size = n;
    return copy;
}

static void keep_blob(const unsigned char *data, size_t size) {
    size_t k = rnd(BLOBS);
    free(blobs[k]);
    blobs[k] = malloc(size ? size : 1);
    memcpy(blobs[k], data, size);
    blob_sizes[k] = size;
}

static int keep_states_at_free;

/* ================================ FMI 2 ================================ */

static fmi2GetVersionTYPE *fmi2GetVersion;
static fmi2GetTypesPlatformTYPE *fmi2GetTypesPlatform;
static fmi2InstantiateTYPE *fmi2Instantiate;
static fmi2FreeInstanceTYPE *fmi2FreeInstance;
static fmi2SetDebugLoggingTYPE *fmi2SetDebugLogging;
static fmi2SetupExperimentTYPE *fmi2SetupExperiment;
static fmi2EnterInitializationModeTYPE *fmi2EnterInitializationMode;
static fmi2ExitInitializationModeTYPE *fmi2ExitInitializationMode;
static fmi2TerminateTYPE *fmi2Terminate;
static fmi2ResetTYPE *fmi2Reset;
static fmi2GetRealTYPE *fmi2GetReal;
static fmi2GetIntegerTYPE *fmi2GetInteger;
static fmi2GetBooleanTYPE *fmi2GetBoolean;
static fmi2GetStringTYPE *fmi2GetString;
static fmi2SetRealTYPE *fmi2SetReal;
static fmi2SetIntegerTYPE *fmi2SetInteger;
static fmi2SetBooleanTYPE *fmi2SetBoolean;
static fmi2SetStringTYPE *fmi2SetString;
static fmi2GetFMUstateTYPE *fmi2GetFMUstate;
static fmi2SetFMUstateTYPE *fmi2SetFMUstate;
static fmi2FreeFMUstateTYPE *fmi2FreeFMUstate;
static fmi2SerializedFMUstateSizeTYPE *fmi2SerializedFMUstateSize;
static fmi2SerializeFMUstateTYPE *fmi2SerializeFMUstate;
static fmi2DeSerializeFMUstateTYPE *fmi2DeSerializeFMUstate;
static fmi2GetDirectionalDerivativeTYPE *fmi2GetDirectionalDerivative;
static fmi2SetRealInputDerivativesTYPE *fmi2SetRealInputDerivatives;
static fmi2GetRealOutputDerivativesTYPE *fmi2GetRealOutputDerivatives;
static fmi2DoStepTYPE *fmi2DoStep;
static fmi2CancelStepTYPE *fmi2CancelStep;
static fmi2GetStatusTYPE *fmi2GetStatus;
static fmi2GetRealStatusTYPE *fmi2GetRealStatus;
static fmi2GetIntegerStatusTYPE *fmi2GetIntegerStatus;
static fmi2GetBooleanStatusTYPE *fmi2GetBooleanStatus;
static fmi2GetStringStatusTYPE *fmi2GetStringStatus;

static const fmi2CallbackFunctions callbacks2 = {logger2, fuzz_calloc, free, NULL, NULL};

static int load2(fmu_library lib) {
    FMU_LOAD(lib, fmi2GetVersion); FMU_LOAD(lib, fmi2GetTypesPlatform); FMU_LOAD(lib, fmi2Instantiate);
    FMU_LOAD(lib, fmi2FreeInstance); FMU_LOAD(lib, fmi2SetDebugLogging); FMU_LOAD(lib, fmi2SetupExperiment);
    FMU_LOAD(lib, fmi2EnterInitializationMode); FMU_LOAD(lib, fmi2ExitInitializationMode);
    FMU_LOAD(lib, fmi2Terminate); FMU_LOAD(lib, fmi2Reset); FMU_LOAD(lib, fmi2GetReal);
    FMU_LOAD(lib, fmi2GetInteger); FMU_LOAD(lib, fmi2GetBoolean); FMU_LOAD(lib, fmi2GetString);
    FMU_LOAD(lib, fmi2SetReal); FMU_LOAD(lib, fmi2SetInteger); FMU_LOAD(lib, fmi2SetBoolean);
    FMU_LOAD(lib, fmi2SetString); FMU_LOAD(lib, fmi2GetFMUstate); FMU_LOAD(lib, fmi2SetFMUstate);
    FMU_LOAD(lib, fmi2FreeFMUstate); FMU_LOAD(lib, fmi2SerializedFMUstateSize);
    FMU_LOAD(lib, fmi2SerializeFMUstate); FMU_LOAD(lib, fmi2DeSerializeFMUstate);
    FMU_LOAD(lib, fmi2GetDirectionalDerivative); FMU_LOAD(lib, fmi2SetRealInputDerivatives);
    FMU_LOAD(lib, fmi2GetRealOutputDerivatives); FMU_LOAD(lib, fmi2DoStep); FMU_LOAD(lib, fmi2CancelStep);
    FMU_LOAD(lib, fmi2GetStatus); FMU_LOAD(lib, fmi2GetRealStatus); FMU_LOAD(lib, fmi2GetIntegerStatus);
    FMU_LOAD(lib, fmi2GetBooleanStatus); FMU_LOAD(lib, fmi2GetStringStatus);
    return fmi2Instantiate && fmi2FreeInstance && fmi2DoStep && fmi2GetReal && fmi2SetReal &&
           fmi2EnterInitializationMode && fmi2ExitInitializationMode && fmi2SetupExperiment;
}

/* every Float64 output after a call that must leave them finite */
static void outputs2(slot_t *s, const char *after) {
    unsigned vrs[MAX_VARS];
    double values[MAX_VARS];
    size_t i, n = 0;
    int st;
    char function[64];
    for (i = 0; i < n_vars; i++)
        if (vars[i].type == 'r' && vars[i].causality == 'o') vrs[n++] = vars[i].vr;
    if (!n || n_calls >= limit) return;
    n_calls++;
    record("fmi2GetReal(all outputs) after %s", after);
    st = status_of(fmi2GetReal(s->instance, vrs, n, values));
    snprintf(function, sizeof function, "fmi2GetReal after %s", after);
    check_finite(st == fmi2OK, vrs, values, n, function);
}

static void free_slot2(slot_t *s) {
    int k;
    for (k = 0; k < STATES; k++) {
        if (s->fmu_states[k] && !keep_states_at_free && fmi2FreeFMUstate) {
            n_calls++;
            record("fmi2FreeFMUstate(state %d) before fmi2FreeInstance", k);
            status_of(fmi2FreeFMUstate(s->instance, (fmi2FMUstate *)&s->fmu_states[k]));
        }
        s->fmu_states[k] = NULL;      /* freed by the FMU with the instance, never used again */
    }
    n_calls++;
    record("fmi2FreeInstance");
    fmi2FreeInstance(s->instance);
    s->instance = NULL;
    s->state = S_NONE;
}

enum { A_INSTANTIATE, A_FREE, A_SETUP, A_ENTER_INIT, A_EXIT_INIT, A_TERMINATE, A_RESET, A_DOSTEP,
       A_SET_REAL, A_GET_REAL, A_SET_INT, A_GET_INT, A_SET_BOOL, A_GET_BOOL, A_SET_STRING,
       A_GET_STRING, A_GET_STATE, A_SET_STATE, A_FREE_STATE, A_SERIALIZE, A_DESERIALIZE,
       A_LOGGING, A_CANCEL, A_STATUS, A_DERIVATIVES, A_VERSION, N_ACTIONS };

/* weights of the actions in a valid sequence, by the instance's state */
static unsigned valid_weight(int action, int state) {
    switch (state) {
    case S_NONE: return action == A_INSTANTIATE ? 10 : action == A_VERSION ? 1 : 0;
    case S_INSTANTIATED:
        switch (action) {
        case A_SETUP: return 6; case A_SET_REAL: return 6; case A_ENTER_INIT: return 6;
        case A_GET_REAL: return 2; case A_FREE: return 1; case A_SET_INT: case A_SET_BOOL: return 1;
        default: return 0;
        }
    case S_INIT:
        switch (action) {
        case A_SET_REAL: return 4; case A_GET_REAL: return 3; case A_EXIT_INIT: return 6;
        case A_GET_INT: return 1; default: return 0;
        }
    case S_STEP:
        switch (action) {
        case A_DOSTEP: return 40; case A_SET_REAL: return 15; case A_GET_REAL: return 10;
        case A_GET_INT: case A_GET_BOOL: case A_GET_STRING: return 2;
        case A_GET_STATE: return 4; case A_SET_STATE: return 4; case A_FREE_STATE: return 2;
        case A_SERIALIZE: return 3; case A_DESERIALIZE: return 4; case A_STATUS: return 1;
        case A_TERMINATE: return 1; case A_RESET: return 1; case A_FREE: return 1;
        case A_LOGGING: return 1; case A_DERIVATIVES: return 1; default: return 0;
        }
    case S_TERMINATED:
        switch (action) {
        case A_FREE: return 4; case A_RESET: return 3; case A_GET_REAL: return 2; default: return 0;
        }
    }
    return 0;
}

static int choose_action(int state) {
    unsigned total = 0, w, pick;
    int a;
    if (chance(15)) return (int)rnd(N_ACTIONS);       /* any call, in any order */
    for (a = 0; a < N_ACTIONS; a++) total += valid_weight(a, state);
    pick = rnd(total);
    for (a = 0; a < N_ACTIONS; a++) {
        w = valid_weight(a, state);
        if (pick < w) return a;
        pick -= w;
    }
    return A_INSTANTIATE;
}

static void fill_vrs(unsigned *vrs, size_t n, char type, char causality) {
    size_t i;
    for (i = 0; i < n; i++) vrs[i] = pick_vr(type, causality);
}

/* whether the FMU exports what `action` calls (the required functions always are) */
static int available2(int action) {
    switch (action) {
    case A_VERSION: return fmi2GetVersion || fmi2GetTypesPlatform;
    case A_TERMINATE: return fmi2Terminate != NULL;
    case A_RESET: return fmi2Reset != NULL;
    case A_SET_INT: return fmi2SetInteger != NULL;
    case A_GET_INT: return fmi2GetInteger != NULL;
    case A_SET_BOOL: return fmi2SetBoolean != NULL;
    case A_GET_BOOL: return fmi2GetBoolean != NULL;
    case A_SET_STRING: return fmi2SetString != NULL;
    case A_GET_STRING: return fmi2GetString != NULL;
    case A_GET_STATE: return fmi2GetFMUstate != NULL;
    case A_SET_STATE: return fmi2SetFMUstate != NULL;
    case A_FREE_STATE: return fmi2FreeFMUstate != NULL;
    case A_SERIALIZE: return fmi2SerializedFMUstateSize && fmi2SerializeFMUstate;
    case A_DESERIALIZE: return fmi2DeSerializeFMUstate != NULL;
    case A_LOGGING: return fmi2SetDebugLogging != NULL;
    case A_CANCEL: return fmi2CancelStep != NULL;
    case A_STATUS: return fmi2GetStatus && fmi2GetRealStatus && fmi2GetIntegerStatus &&
                          fmi2GetBooleanStatus && fmi2GetStringStatus;
    case A_DERIVATIVES: return fmi2GetDirectionalDerivative && fmi2SetRealInputDerivatives &&
                               fmi2GetRealOutputDerivatives;
    default: return 1;
    }
}

static void step2(void) {
    slot_t *s = &slots[chance(80) ? 0 : 1];
    int action = choose_action(s->state), st = 0;
    unsigned vrs[64];
    size_t n = pick_count(), i;
    if (n > 64) n = 64;

    if (!s->instance && action != A_INSTANTIATE && action != A_VERSION) action = A_INSTANTIATE;
    if (s->instance && action == A_INSTANTIATE) action = A_FREE;
    if (!available2(action)) return;           /* not a call: nothing counted */
    n_calls++;
    switch (action) {
    case A_VERSION:
        record("fmi2GetVersion / fmi2GetTypesPlatform");
        if (fmi2GetVersion) mix(strlen(fmi2GetVersion()));
        if (fmi2GetTypesPlatform) mix(strlen(fmi2GetTypesPlatform()));
        return;
    case A_INSTANTIATE: {
        const char *name = instance_name();
        const char *token = chance(85) ? fuzz_token : chance(50) ? "{00000000-0000-0000-0000-000000000000}" : "";
        fmi2Type type = chance(90) ? fmi2CoSimulation : fmi2ModelExchange;
        int null_token = chance(3);
        oom_armed = chance(3);
        record("fmi2Instantiate(name=%.20s%s, type=%d, token=%s)", name ? name : "NULL",
               name && strlen(name) > 20 ? "..." : "", (int)type, null_token ? "NULL" : token);
        s->instance = fmi2Instantiate(name, type, null_token ? NULL : token, "file:///", &callbacks2,
                                      fmi2False, chance(50) ? fmi2True : fmi2False);
        oom_armed = 0;
        mix(s->instance != NULL);
        s->state = s->instance ? S_INSTANTIATED : S_NONE;
        s->time = 0.0;
        s->time_known = 1;
        return;
    }
    case A_FREE:
        n_calls--;
        free_slot2(s);
        return;
    case A_SETUP: {
        double tol = chance(70) ? 1e-6 : nasty_double(), start = start_time();
        double stop = chance(50) ? 20.0 : nasty_double();
        int stop_defined = chance(50);
        record("fmi2SetupExperiment(tol=%g, start=%.17g, stop=%s%.17g)", tol, start, stop_defined ? "" : "undefined ", stop);
        st = status_of(fmi2SetupExperiment(s->instance, chance(50), tol, start, stop_defined, stop));
        if (st == fmi2OK) { s->time = start; s->time_known = 1; }
        return;
    }
    case A_ENTER_INIT:
        record("fmi2EnterInitializationMode");
        st = status_of(fmi2EnterInitializationMode(s->instance));
        if (st == fmi2OK) s->state = S_INIT;
        return;
    case A_EXIT_INIT:
        record("fmi2ExitInitializationMode");
        st = status_of(fmi2ExitInitializationMode(s->instance));
        if (st == fmi2OK) {
            s->state = S_STEP;
            outputs2(s, "fmi2ExitInitializationMode");
        }
        return;
    case A_TERMINATE:
        record("fmi2Terminate");
        st = status_of(fmi2Terminate(s->instance));
        if (st == fmi2OK) s->state = S_TERMINATED;
        return;
    case A_RESET:
        record("fmi2Reset");
        st = status_of(fmi2Reset(s->instance));
        if (st == fmi2OK) { s->state = S_INSTANTIATED; s->time = 0.0; s->time_known = 1; }
        return;
    case A_DOSTEP: {
        double h = step_size(), t = s->time;
        unsigned k = rnd(100);
        if (k < 8) t = nasty_double();
        else if (k < 12) t = s->time + h;                     /* ahead of the FMU */
        else if (k < 15) t = s->time - 1e-3;                  /* behind */
        else if (k < 19) { h = chance(50) ? DBL_MAX : 1e300; if (chance(50)) t = s->time + 1.0; }   /* huge h */
        record("fmi2DoStep(t=%.17g, h=%.17g) [FMU time %.17g]", t, h, s->time);
        st = status_of(fmi2DoStep(s->instance, t, h, chance(50) ? fmi2True : fmi2False));
        check_step(st == fmi2OK || st == fmi2Warning, s->time_known, s->time, t, h, "fmi2DoStep");
        if (st == fmi2OK || st == fmi2Warning) {
            s->time = t + h;
            if (st == fmi2OK) outputs2(s, "fmi2DoStep");
        }
        return;
    }
    case A_SET_REAL: {
        double values[64];
        fill_vrs(vrs, n, 'r', chance(70) ? 'i' : 'p');
        for (i = 0; i < n; i++) values[i] = chance(70) ? uniform(-3.0, 3.0) : nasty_double();
        aim_at_range(vrs, values, n);
        record("fmi2SetReal(n=%zu: %s)", n, pairs(vrs, values, n));
        st = status_of(fmi2SetReal(s->instance, n ? vrs : NULL, n, n ? values : NULL));
        check_vrs(st == fmi2OK, vrs, n, 'r', "fmi2SetReal");
        check_ranges(st == fmi2OK, vrs, values, n, "fmi2SetReal");
        return;
    }
    case A_GET_REAL: {
        double *values = malloc((n ? n : 1) * sizeof *values);     /* exact size: ASan sees overruns */
        fill_vrs(vrs, n, 'r', 'o');
        record("fmi2GetReal(n=%zu, vr0=%u)", n, n ? vrs[0] : 0);
        st = status_of(fmi2GetReal(s->instance, n ? vrs : NULL, n, n ? values : NULL));
        check_vrs(st == fmi2OK, vrs, n, 'r', "fmi2GetReal");
        check_finite(st == fmi2OK, vrs, values, st == fmi2OK ? n : 0, "fmi2GetReal");
        free(values);
        return;
    }
    case A_SET_INT: case A_SET_BOOL: {
        int values[64];
        char type = action == A_SET_INT ? 'i' : 'b';
        fill_vrs(vrs, n, type, 0);
        for (i = 0; i < n; i++) values[i] = nasty_int();
        record("fmi2Set%s(n=%zu, vr0=%u, v0=%d)", type == 'i' ? "Integer" : "Boolean", n, n ? vrs[0] : 0, n ? values[0] : 0);
        st = status_of(type == 'i' ? fmi2SetInteger(s->instance, n ? vrs : NULL, n, n ? values : NULL)
                                   : fmi2SetBoolean(s->instance, n ? vrs : NULL, n, n ? values : NULL));
        check_vrs(st == fmi2OK, vrs, n, type, type == 'i' ? "fmi2SetInteger" : "fmi2SetBoolean");
        return;
    }
    case A_GET_INT: case A_GET_BOOL: {
        int *values = malloc((n ? n : 1) * sizeof *values);
        char type = action == A_GET_INT ? 'i' : 'b';
        fill_vrs(vrs, n, type, 'o');
        record("fmi2Get%s(n=%zu, vr0=%u)", type == 'i' ? "Integer" : "Boolean", n, n ? vrs[0] : 0);
        st = status_of(type == 'i' ? fmi2GetInteger(s->instance, n ? vrs : NULL, n, n ? values : NULL)
                                   : fmi2GetBoolean(s->instance, n ? vrs : NULL, n, n ? values : NULL));
        check_vrs(st == fmi2OK, vrs, n, type, type == 'i' ? "fmi2GetInteger" : "fmi2GetBoolean");
        if (st == fmi2OK) for (i = 0; i < n; i++) mix((uint64_t)(unsigned)values[i]);
        free(values);
        return;
    }
    case A_SET_STRING: {
        fmi2String values[64];
        fill_vrs(vrs, n, 's', 0);
        for (i = 0; i < n; i++) values[i] = nasty_string();
        record("fmi2SetString(n=%zu, vr0=%u)", n, n ? vrs[0] : 0);
        st = status_of(fmi2SetString(s->instance, n ? vrs : NULL, n, n ? values : NULL));
        check_vrs(st == fmi2OK, vrs, n, 's', "fmi2SetString");
        return;
    }
    case A_GET_STRING: {
        fmi2String *values = malloc((n ? n : 1) * sizeof *values);
        fill_vrs(vrs, n, 's', 0);
        record("fmi2GetString(n=%zu, vr0=%u)", n, n ? vrs[0] : 0);
        st = status_of(fmi2GetString(s->instance, n ? vrs : NULL, n, n ? values : NULL));
        check_vrs(st == fmi2OK, vrs, n, 's', "fmi2GetString");
        if (st == fmi2OK) for (i = 0; i < n; i++) mix(values[i] ? strlen(values[i]) : 0xDEAD);
        free(values);
        return;
    }
    case A_GET_STATE: {
        int k = (int)rnd(STATES);
        if (!fmi2GetFMUstate) break;
        record("fmi2GetFMUstate(state %d, %s)", k, s->fmu_states[k] ? "overwrite" : "new");
        oom_armed = chance(3);
        st = status_of(fmi2GetFMUstate(s->instance, (fmi2FMUstate *)&s->fmu_states[k]));
        oom_armed = 0;
        return;
    }
    case A_SET_STATE: {
        int k = (int)rnd(STATES);
        if (!fmi2SetFMUstate) break;
        record("fmi2SetFMUstate(state %d%s)", k, s->fmu_states[k] ? "" : " = NULL");
        st = status_of(fmi2SetFMUstate(s->instance, s->fmu_states[k]));
        if (st == fmi2OK) { s->time_known = 0; outputs2(s, "fmi2SetFMUstate"); }
        return;
    }
    case A_FREE_STATE: {
        int k = (int)rnd(STATES);
        if (!fmi2FreeFMUstate) break;
        record("fmi2FreeFMUstate(state %d%s)", k, s->fmu_states[k] ? "" : " = NULL");
        st = status_of(fmi2FreeFMUstate(s->instance, (fmi2FMUstate *)&s->fmu_states[k]));
        s->fmu_states[k] = NULL;        /* never used again, whatever the status */
        return;
    }
    case A_SERIALIZE: {
        int k = (int)rnd(STATES);
        size_t size = 0, claimed;
        unsigned char *buffer;
        if (!fmi2SerializedFMUstateSize || !fmi2SerializeFMUstate) break;
        record("fmi2SerializedFMUstateSize(state %d%s)", k, s->fmu_states[k] ? "" : " = NULL");
        st = status_of(fmi2SerializedFMUstateSize(s->instance, s->fmu_states[k], &size));
        if (st != fmi2OK || n_calls >= limit) return;
        if (size > (1u << 24)) { finding("fmi2SerializedFMUstateSize returned more than 16 MiB"); return; }
        claimed = chance(85) ? size : rnd((unsigned)size + 1);          /* sometimes too small */
        buffer = malloc(claimed ? claimed : 1);
        n_calls++;
        record("fmi2SerializeFMUstate(state %d, size %zu of %zu)", k, claimed, size);
        st = status_of(fmi2SerializeFMUstate(s->instance, s->fmu_states[k], (fmi2Byte *)buffer, claimed));
        if (st == fmi2OK) keep_blob(buffer, claimed);
        free(buffer);
        return;
    }
    case A_DESERIALIZE: {
        int k = (int)rnd(STATES);
        size_t size;
        unsigned char *bytes;
        if (!fmi2DeSerializeFMUstate) break;
        bytes = corrupted_blob(&size);
        record("fmi2DeSerializeFMUstate(%zu bytes into state %d)", size, k);
        st = status_of(fmi2DeSerializeFMUstate(s->instance, (const fmi2Byte *)bytes, size,
                                               (fmi2FMUstate *)&s->fmu_states[k]));
        free(bytes);
        if (st == fmi2OK && chance(70) && n_calls < limit) {
            n_calls++;
            record("fmi2SetFMUstate(deserialized state %d)", k);
            st = status_of(fmi2SetFMUstate(s->instance, s->fmu_states[k]));
            if (st == fmi2OK) { s->time_known = 0; outputs2(s, "fmi2SetFMUstate of a deserialized state"); }
        }
        return;
    }
    case A_LOGGING: {
        fmi2String categories[4];
        size_t nc = rnd(5);
        for (i = 0; i < nc; i++) categories[i] = nasty_string();
        record("fmi2SetDebugLogging(n=%zu)", nc);
        if (fmi2SetDebugLogging) status_of(fmi2SetDebugLogging(s->instance, chance(50), nc, nc ? categories : NULL));
        return;
    }
    case A_CANCEL:
        record("fmi2CancelStep");
        if (fmi2CancelStep) status_of(fmi2CancelStep(s->instance));
        return;
    case A_STATUS: {
        fmi2StatusKind kind = (fmi2StatusKind)rnd(4);
        fmi2Status status_value;
        fmi2Real real_value;
        fmi2Integer int_value;
        fmi2Boolean bool_value;
        fmi2String string_value = NULL;
        record("fmi2Get*Status(kind %d)", (int)kind);
        switch (rnd(5)) {
        case 0: if (fmi2GetStatus) status_of(fmi2GetStatus(s->instance, kind, &status_value)); break;
        case 1: if (fmi2GetRealStatus) status_of(fmi2GetRealStatus(s->instance, kind, &real_value)); break;
        case 2: if (fmi2GetIntegerStatus) status_of(fmi2GetIntegerStatus(s->instance, kind, &int_value)); break;
        case 3: if (fmi2GetBooleanStatus) status_of(fmi2GetBooleanStatus(s->instance, kind, &bool_value)); break;
        default: if (fmi2GetStringStatus) status_of(fmi2GetStringStatus(s->instance, kind, &string_value)); break;
        }
        return;
    }
    case A_DERIVATIVES: {
        unsigned knowns[64];
        double seed_values[64], *out = malloc((n ? n : 1) * sizeof *out);
        fmi2Integer orders[64];
        fill_vrs(vrs, n, 'r', 'o');
        fill_vrs(knowns, n, 'r', 'i');
        for (i = 0; i < n; i++) { seed_values[i] = nasty_double(); orders[i] = nasty_int(); }
        switch (rnd(3)) {
        case 0:
            record("fmi2GetDirectionalDerivative(n=%zu)", n);
            if (fmi2GetDirectionalDerivative)
                status_of(fmi2GetDirectionalDerivative(s->instance, n ? vrs : NULL, n, n ? knowns : NULL, n,
                                                       n ? seed_values : NULL, n ? out : NULL));
            break;
        case 1:
            record("fmi2SetRealInputDerivatives(n=%zu)", n);
            if (fmi2SetRealInputDerivatives)
                status_of(fmi2SetRealInputDerivatives(s->instance, n ? knowns : NULL, n, n ? orders : NULL,
                                                      n ? seed_values : NULL));
            break;
        default:
            record("fmi2GetRealOutputDerivatives(n=%zu)", n);
            if (fmi2GetRealOutputDerivatives)
                status_of(fmi2GetRealOutputDerivatives(s->instance, n ? vrs : NULL, n, n ? orders : NULL,
                                                       n ? out : NULL));
            break;
        }
        free(out);
        return;
    }
    }
    record("(skipped: function not exported)");
}

/* ================================ FMI 3 ================================ */

static fmi3GetVersionTYPE *fmi3GetVersion;
static fmi3InstantiateCoSimulationTYPE *fmi3InstantiateCoSimulation;
static fmi3InstantiateModelExchangeTYPE *fmi3InstantiateModelExchange;
static fmi3FreeInstanceTYPE *fmi3FreeInstance;
static fmi3SetDebugLoggingTYPE *fmi3SetDebugLogging;
static fmi3EnterInitializationModeTYPE *fmi3EnterInitializationMode;
static fmi3ExitInitializationModeTYPE *fmi3ExitInitializationMode;
static fmi3EnterEventModeTYPE *fmi3EnterEventMode;
static fmi3EnterStepModeTYPE *fmi3EnterStepMode;
static fmi3EnterConfigurationModeTYPE *fmi3EnterConfigurationMode;
static fmi3ExitConfigurationModeTYPE *fmi3ExitConfigurationMode;
static fmi3TerminateTYPE *fmi3Terminate;
static fmi3ResetTYPE *fmi3Reset;
static fmi3GetFloat64TYPE *fmi3GetFloat64;
static fmi3SetFloat64TYPE *fmi3SetFloat64;
static fmi3GetFloat32TYPE *fmi3GetFloat32;
static fmi3SetFloat32TYPE *fmi3SetFloat32;
static fmi3GetInt32TYPE *fmi3GetInt32;
static fmi3SetInt32TYPE *fmi3SetInt32;
static fmi3GetUInt64TYPE *fmi3GetUInt64;
static fmi3SetUInt64TYPE *fmi3SetUInt64;
static fmi3GetInt8TYPE *fmi3GetInt8;
static fmi3GetBooleanTYPE *fmi3GetBoolean;
static fmi3SetBooleanTYPE *fmi3SetBoolean;
static fmi3GetStringTYPE *fmi3GetString;
static fmi3SetStringTYPE *fmi3SetString;
static fmi3GetBinaryTYPE *fmi3GetBinary;
static fmi3SetBinaryTYPE *fmi3SetBinary;
static fmi3GetClockTYPE *fmi3GetClock;
static fmi3GetFMUStateTYPE *fmi3GetFMUState;
static fmi3SetFMUStateTYPE *fmi3SetFMUState;
static fmi3FreeFMUStateTYPE *fmi3FreeFMUState;
static fmi3SerializedFMUStateSizeTYPE *fmi3SerializedFMUStateSize;
static fmi3SerializeFMUStateTYPE *fmi3SerializeFMUState;
static fmi3DeserializeFMUStateTYPE *fmi3DeserializeFMUState;
static fmi3GetDirectionalDerivativeTYPE *fmi3GetDirectionalDerivative;
static fmi3GetAdjointDerivativeTYPE *fmi3GetAdjointDerivative;
static fmi3GetOutputDerivativesTYPE *fmi3GetOutputDerivatives;
static fmi3GetNumberOfVariableDependenciesTYPE *fmi3GetNumberOfVariableDependencies;
static fmi3UpdateDiscreteStatesTYPE *fmi3UpdateDiscreteStates;
static fmi3DoStepTYPE *fmi3DoStep;

static int load3(fmu_library lib) {
    FMU_LOAD(lib, fmi3GetVersion); FMU_LOAD(lib, fmi3InstantiateCoSimulation);
    FMU_LOAD(lib, fmi3InstantiateModelExchange); FMU_LOAD(lib, fmi3FreeInstance);
    FMU_LOAD(lib, fmi3SetDebugLogging); FMU_LOAD(lib, fmi3EnterInitializationMode);
    FMU_LOAD(lib, fmi3ExitInitializationMode); FMU_LOAD(lib, fmi3EnterEventMode);
    FMU_LOAD(lib, fmi3EnterStepMode); FMU_LOAD(lib, fmi3EnterConfigurationMode);
    FMU_LOAD(lib, fmi3ExitConfigurationMode); FMU_LOAD(lib, fmi3Terminate); FMU_LOAD(lib, fmi3Reset);
    FMU_LOAD(lib, fmi3GetFloat64); FMU_LOAD(lib, fmi3SetFloat64); FMU_LOAD(lib, fmi3GetFloat32);
    FMU_LOAD(lib, fmi3SetFloat32); FMU_LOAD(lib, fmi3GetInt32); FMU_LOAD(lib, fmi3SetInt32);
    FMU_LOAD(lib, fmi3GetUInt64); FMU_LOAD(lib, fmi3SetUInt64); FMU_LOAD(lib, fmi3GetInt8);
    FMU_LOAD(lib, fmi3GetBoolean); FMU_LOAD(lib, fmi3SetBoolean); FMU_LOAD(lib, fmi3GetString);
    FMU_LOAD(lib, fmi3SetString); FMU_LOAD(lib, fmi3GetBinary); FMU_LOAD(lib, fmi3SetBinary);
    FMU_LOAD(lib, fmi3GetClock); FMU_LOAD(lib, fmi3GetFMUState); FMU_LOAD(lib, fmi3SetFMUState);
    FMU_LOAD(lib, fmi3FreeFMUState); FMU_LOAD(lib, fmi3SerializedFMUStateSize);
    FMU_LOAD(lib, fmi3SerializeFMUState); FMU_LOAD(lib, fmi3DeserializeFMUState);
    FMU_LOAD(lib, fmi3GetDirectionalDerivative); FMU_LOAD(lib, fmi3GetAdjointDerivative);
    FMU_LOAD(lib, fmi3GetOutputDerivatives); FMU_LOAD(lib, fmi3GetNumberOfVariableDependencies);
    FMU_LOAD(lib, fmi3UpdateDiscreteStates); FMU_LOAD(lib, fmi3DoStep);
    return fmi3InstantiateCoSimulation && fmi3FreeInstance && fmi3DoStep && fmi3GetFloat64 &&
           fmi3SetFloat64 && fmi3EnterInitializationMode && fmi3ExitInitializationMode;
}

static void outputs3(slot_t *s, const char *after) {
    unsigned vrs[MAX_VARS];
    double values[MAX_VARS];
    size_t i, n = 0;
    int st;
    char function[80];
    for (i = 0; i < n_vars; i++)
        if (vars[i].type == 'r' && vars[i].causality == 'o') vrs[n++] = vars[i].vr;
    if (!n || n_calls >= limit) return;
    n_calls++;
    record("fmi3GetFloat64(all outputs) after %s", after);
    st = status_of(fmi3GetFloat64(s->instance, vrs, n, values, n));
    snprintf(function, sizeof function, "fmi3GetFloat64 after %s", after);
    check_finite(st == fmi3OK, vrs, values, n, function);
}

static void free_slot3(slot_t *s) {
    int k;
    for (k = 0; k < STATES; k++) {
        if (s->fmu_states[k] && !keep_states_at_free && fmi3FreeFMUState) {
            n_calls++;
            record("fmi3FreeFMUState(state %d) before fmi3FreeInstance", k);
            status_of(fmi3FreeFMUState(s->instance, &s->fmu_states[k]));
        }
        s->fmu_states[k] = NULL;
    }
    n_calls++;
    record("fmi3FreeInstance");
    fmi3FreeInstance(s->instance);
    s->instance = NULL;
    s->state = S_NONE;
}

/* a fmi3 getter/setter of a numeric type that has no variables here (or Int32): arrays of
 * exactly nValues elements, nValues sometimes too small */
#define TYPED_GET(fn, ctype, tcode)                                                          \
    do {                                                                                     \
        size_t nv = chance(80) ? n : rnd((unsigned)n + 2);                                   \
        ctype *values = malloc((nv ? nv : 1) * sizeof(ctype));                               \
        fill_vrs(vrs, n, tcode, 'o');                                                        \
        record(#fn "(n=%zu, nValues=%zu, vr0=%u)", n, nv, n ? vrs[0] : 0);                   \
        st = status_of(fn(s->instance, n ? vrs : NULL, n, nv ? values : NULL, nv));          \
        check_vrs(st == fmi3OK, vrs, n, tcode, #fn);                                         \
        free(values);                                                                        \
    } while (0)

#define TYPED_SET(fn, ctype, tcode, value)                                                   \
    do {                                                                                     \
        size_t nv = chance(80) ? n : rnd((unsigned)n + 2);                                   \
        ctype *values = malloc((nv ? nv : 1) * sizeof(ctype));                               \
        for (i = 0; i < nv; i++) values[i] = (ctype)(value);                                 \
        fill_vrs(vrs, n, tcode, 'i');                                                        \
        record(#fn "(n=%zu, nValues=%zu, vr0=%u)", n, nv, n ? vrs[0] : 0);                   \
        st = status_of(fn(s->instance, n ? vrs : NULL, n, nv ? values : NULL, nv));          \
        check_vrs(st == fmi3OK, vrs, n, tcode, #fn);                                         \
        free(values);                                                                        \
    } while (0)

enum { B_INSTANTIATE, B_FREE, B_ENTER_INIT, B_EXIT_INIT, B_TERMINATE, B_RESET, B_DOSTEP,
       B_SET_F64, B_GET_F64, B_SET_I32, B_GET_I32, B_SET_BOOL, B_GET_BOOL, B_SET_STRING, B_GET_STRING,
       B_OTHER_TYPES, B_GET_STATE, B_SET_STATE, B_FREE_STATE, B_SERIALIZE, B_DESERIALIZE, B_LOGGING,
       B_MODES, B_DERIVATIVES, B_VERSION, N_ACTIONS3 };

static unsigned valid_weight3(int action, int state) {
    switch (state) {
    case S_NONE: return action == B_INSTANTIATE ? 10 : action == B_VERSION ? 1 : 0;
    case S_INSTANTIATED:
        switch (action) {
        case B_SET_F64: return 6; case B_ENTER_INIT: return 8; case B_GET_F64: return 2;
        case B_FREE: return 1; case B_SET_I32: case B_SET_BOOL: return 1; default: return 0;
        }
    case S_INIT:
        switch (action) {
        case B_SET_F64: return 4; case B_GET_F64: return 3; case B_EXIT_INIT: return 6;
        case B_GET_I32: return 1; default: return 0;
        }
    case S_STEP:
        switch (action) {
        case B_DOSTEP: return 40; case B_SET_F64: return 15; case B_GET_F64: return 10;
        case B_GET_I32: case B_GET_BOOL: case B_GET_STRING: return 2; case B_OTHER_TYPES: return 2;
        case B_GET_STATE: return 4; case B_SET_STATE: return 4; case B_FREE_STATE: return 2;
        case B_SERIALIZE: return 3; case B_DESERIALIZE: return 4; case B_MODES: return 1;
        case B_TERMINATE: return 1; case B_RESET: return 1; case B_FREE: return 1;
        case B_LOGGING: return 1; case B_DERIVATIVES: return 1; default: return 0;
        }
    case S_TERMINATED:
        switch (action) {
        case B_FREE: return 4; case B_RESET: return 3; case B_GET_F64: return 2; default: return 0;
        }
    }
    return 0;
}

static int choose_action3(int state) {
    unsigned total = 0, w, pick;
    int a;
    if (chance(15)) return (int)rnd(N_ACTIONS3);
    for (a = 0; a < N_ACTIONS3; a++) total += valid_weight3(a, state);
    pick = rnd(total);
    for (a = 0; a < N_ACTIONS3; a++) {
        w = valid_weight3(a, state);
        if (pick < w) return a;
        pick -= w;
    }
    return B_INSTANTIATE;
}

static int available3(int action) {
    switch (action) {
    case B_VERSION: return fmi3GetVersion != NULL;
    case B_TERMINATE: return fmi3Terminate != NULL;
    case B_RESET: return fmi3Reset != NULL;
    case B_SET_I32: return fmi3SetInt32 != NULL;
    case B_GET_I32: return fmi3GetInt32 != NULL;
    case B_SET_BOOL: return fmi3SetBoolean != NULL;
    case B_GET_BOOL: return fmi3GetBoolean != NULL;
    case B_SET_STRING: return fmi3SetString != NULL;
    case B_GET_STRING: return fmi3GetString != NULL;
    case B_OTHER_TYPES: return fmi3GetFloat32 && fmi3SetFloat32 && fmi3GetUInt64 && fmi3SetUInt64 &&
                               fmi3GetInt8 && fmi3GetBinary;
    case B_GET_STATE: return fmi3GetFMUState != NULL;
    case B_SET_STATE: return fmi3SetFMUState != NULL;
    case B_FREE_STATE: return fmi3FreeFMUState != NULL;
    case B_SERIALIZE: return fmi3SerializedFMUStateSize && fmi3SerializeFMUState;
    case B_DESERIALIZE: return fmi3DeserializeFMUState != NULL;
    case B_LOGGING: return fmi3SetDebugLogging != NULL;
    case B_MODES: return fmi3EnterEventMode && fmi3EnterStepMode && fmi3EnterConfigurationMode &&
                         fmi3ExitConfigurationMode && fmi3UpdateDiscreteStates &&
                         fmi3GetNumberOfVariableDependencies && fmi3GetClock;
    case B_DERIVATIVES: return fmi3GetDirectionalDerivative && fmi3GetAdjointDerivative &&
                               fmi3GetOutputDerivatives;
    default: return 1;
    }
}

static void step3(void) {
    slot_t *s = &slots[chance(80) ? 0 : 1];
    int action = choose_action3(s->state), st = 0;
    unsigned vrs[64];
    size_t n = pick_count(), i;
    if (n > 64) n = 64;

    if (!s->instance && action != B_INSTANTIATE && action != B_VERSION) action = B_INSTANTIATE;
    if (s->instance && action == B_INSTANTIATE) action = B_FREE;
    if (!available3(action)) return;
    n_calls++;
    switch (action) {
    case B_VERSION:
        record("fmi3GetVersion");
        if (fmi3GetVersion) mix(strlen(fmi3GetVersion()));
        return;
    case B_INSTANTIATE: {
        const char *name = instance_name();
        const char *token = chance(85) ? fuzz_token : chance(50) ? "{00000000-0000-0000-0000-000000000000}" : "";
        int me = chance(5) && fmi3InstantiateModelExchange, null_token = chance(3);
        fmi3LogMessageCallback log = chance(85) ? logger3 : NULL;      /* NULL: allowed in FMI 3 */
        record("fmi3Instantiate%s(name=%.20s%s, token=%s, logger=%s)", me ? "ModelExchange" : "CoSimulation",
               name ? name : "NULL", name && strlen(name) > 20 ? "..." : "", null_token ? "NULL" : token,
               log ? "yes" : "NULL");
        if (me)
            s->instance = fmi3InstantiateModelExchange(name, null_token ? NULL : token, NULL, fmi3False,
                                                       chance(50), NULL, log);
        else
            s->instance = fmi3InstantiateCoSimulation(name, null_token ? NULL : token, NULL, fmi3False,
                                                      chance(50), chance(10), chance(10), NULL, 0, NULL, log, NULL);
        mix(s->instance != NULL);
        s->state = s->instance ? S_INSTANTIATED : S_NONE;
        s->time = 0.0;
        s->time_known = 1;
        return;
    }
    case B_FREE:
        n_calls--;
        free_slot3(s);
        return;
    case B_ENTER_INIT: {
        double tol = chance(70) ? 1e-6 : nasty_double(), start = start_time();
        double stop = chance(50) ? 20.0 : nasty_double();
        int stop_defined = chance(50);
        record("fmi3EnterInitializationMode(tol=%g, start=%.17g, stop=%s%.17g)", tol, start,
               stop_defined ? "" : "undefined ", stop);
        st = status_of(fmi3EnterInitializationMode(s->instance, chance(50), tol, start, stop_defined, stop));
        if (st == fmi3OK) { s->state = S_INIT; s->time = start; s->time_known = 1; }
        return;
    }
    case B_EXIT_INIT:
        record("fmi3ExitInitializationMode");
        st = status_of(fmi3ExitInitializationMode(s->instance));
        if (st == fmi3OK) {
            s->state = S_STEP;
            outputs3(s, "fmi3ExitInitializationMode");
        }
        return;
    case B_TERMINATE:
        record("fmi3Terminate");
        st = status_of(fmi3Terminate(s->instance));
        if (st == fmi3OK) s->state = S_TERMINATED;
        return;
    case B_RESET:
        record("fmi3Reset");
        st = status_of(fmi3Reset(s->instance));
        if (st == fmi3OK) { s->state = S_INSTANTIATED; s->time = 0.0; s->time_known = 1; }
        return;
    case B_DOSTEP: {
        double h = step_size(), t = s->time, last = 0.0;
        fmi3Boolean event = 0, terminate = 0, early = 0;
        unsigned k = rnd(100);
        if (k < 8) t = nasty_double();
        else if (k < 12) t = s->time + h;
        else if (k < 15) t = s->time - 1e-3;
        else if (k < 19) { h = chance(50) ? DBL_MAX : 1e300; if (chance(50)) t = s->time + 1.0; }   /* huge h */
        record("fmi3DoStep(t=%.17g, h=%.17g) [FMU time %.17g]", t, h, s->time);
        st = status_of(fmi3DoStep(s->instance, t, h, chance(50), &event, &terminate, &early, &last));
        check_step(st == fmi3OK || st == fmi3Warning, s->time_known, s->time, t, h, "fmi3DoStep");
        if (st == fmi3OK || st == fmi3Warning) {
            s->time = t + h;
            if (st == fmi3OK) outputs3(s, "fmi3DoStep");
        }
        return;
    }
    case B_SET_F64: {
        size_t nv = chance(80) ? n : rnd((unsigned)n + 2);
        double *values = malloc((nv ? nv : 1) * sizeof *values);
        for (i = 0; i < nv; i++) values[i] = chance(70) ? uniform(-3.0, 3.0) : nasty_double();
        fill_vrs(vrs, n, 'r', chance(70) ? 'i' : 'p');
        if (nv >= n) aim_at_range(vrs, values, n);
        record("fmi3SetFloat64(n=%zu, nValues=%zu: %s)", n, nv, pairs(vrs, values, nv < n ? nv : n));
        st = status_of(fmi3SetFloat64(s->instance, n ? vrs : NULL, n, nv ? values : NULL, nv));
        check_vrs(st == fmi3OK, vrs, n, 'r', "fmi3SetFloat64");
        check_ranges(st == fmi3OK && nv >= n, vrs, values, n, "fmi3SetFloat64");
        free(values);
        return;
    }
    case B_GET_F64: {
        size_t nv = chance(85) ? n : rnd((unsigned)n + 2);
        double *values = malloc((nv ? nv : 1) * sizeof *values);
        fill_vrs(vrs, n, 'r', 'o');
        record("fmi3GetFloat64(n=%zu, nValues=%zu, vr0=%u)", n, nv, n ? vrs[0] : 0);
        st = status_of(fmi3GetFloat64(s->instance, n ? vrs : NULL, n, nv ? values : NULL, nv));
        check_vrs(st == fmi3OK, vrs, n, 'r', "fmi3GetFloat64");
        check_finite(st == fmi3OK, vrs, values, st == fmi3OK ? (nv < n ? nv : n) : 0, "fmi3GetFloat64");
        free(values);
        return;
    }
    case B_SET_I32:
        TYPED_SET(fmi3SetInt32, fmi3Int32, 'i', nasty_int());
        return;
    case B_GET_I32:
        TYPED_GET(fmi3GetInt32, fmi3Int32, 'i');
        return;
    case B_SET_BOOL:
        TYPED_SET(fmi3SetBoolean, fmi3Boolean, 'b', chance(50));
        return;
    case B_GET_BOOL:
        TYPED_GET(fmi3GetBoolean, fmi3Boolean, 'b');
        return;
    case B_SET_STRING:
        TYPED_SET(fmi3SetString, fmi3String, 's', nasty_string());
        return;
    case B_GET_STRING:
        TYPED_GET(fmi3GetString, fmi3String, 's');
        return;
    case B_OTHER_TYPES:         /* types without variables here: every value reference is foreign */
        switch (rnd(6)) {
        case 0: if (fmi3GetFloat32) TYPED_GET(fmi3GetFloat32, fmi3Float32, 'f'); break;
        case 1: if (fmi3SetFloat32) TYPED_SET(fmi3SetFloat32, fmi3Float32, 'f', nasty_float()); break;
        case 2: if (fmi3GetUInt64) TYPED_GET(fmi3GetUInt64, fmi3UInt64, 'u'); break;
        case 3: if (fmi3SetUInt64) TYPED_SET(fmi3SetUInt64, fmi3UInt64, 'u', rng_next()); break;
        case 4: if (fmi3GetInt8) TYPED_GET(fmi3GetInt8, fmi3Int8, '8'); break;
        default:
            if (fmi3GetBinary) {
                size_t *sizes = malloc((n ? n : 1) * sizeof *sizes);
                fmi3Binary *values = malloc((n ? n : 1) * sizeof *values);
                fill_vrs(vrs, n, 'y', 0);
                record("fmi3GetBinary(n=%zu)", n);
                st = status_of(fmi3GetBinary(s->instance, n ? vrs : NULL, n, n ? sizes : NULL, n ? values : NULL, n));
                check_vrs(st == fmi3OK, vrs, n, 'y', "fmi3GetBinary");
                free(sizes);
                free(values);
            } else {
                record("(skipped: fmi3GetBinary not exported)");
            }
        }
        return;
    case B_GET_STATE: {
        int k = (int)rnd(STATES);
        if (!fmi3GetFMUState) break;
        record("fmi3GetFMUState(state %d, %s)", k, s->fmu_states[k] ? "overwrite" : "new");
        st = status_of(fmi3GetFMUState(s->instance, &s->fmu_states[k]));
        return;
    }
    case B_SET_STATE: {
        int k = (int)rnd(STATES);
        if (!fmi3SetFMUState) break;
        record("fmi3SetFMUState(state %d%s)", k, s->fmu_states[k] ? "" : " = NULL");
        st = status_of(fmi3SetFMUState(s->instance, s->fmu_states[k]));
        if (st == fmi3OK) { s->time_known = 0; outputs3(s, "fmi3SetFMUState"); }
        return;
    }
    case B_FREE_STATE: {
        int k = (int)rnd(STATES);
        if (!fmi3FreeFMUState) break;
        record("fmi3FreeFMUState(state %d%s)", k, s->fmu_states[k] ? "" : " = NULL");
        st = status_of(fmi3FreeFMUState(s->instance, &s->fmu_states[k]));
        s->fmu_states[k] = NULL;
        return;
    }
    case B_SERIALIZE: {
        int k = (int)rnd(STATES);
        size_t size = 0, claimed;
        unsigned char *buffer;
        if (!fmi3SerializedFMUStateSize || !fmi3SerializeFMUState) break;
        record("fmi3SerializedFMUStateSize(state %d%s)", k, s->fmu_states[k] ? "" : " = NULL");
        st = status_of(fmi3SerializedFMUStateSize(s->instance, s->fmu_states[k], &size));
        if (st != fmi3OK || n_calls >= limit) return;
        if (size > (1u << 24)) { finding("fmi3SerializedFMUStateSize returned more than 16 MiB"); return; }
        claimed = chance(85) ? size : rnd((unsigned)size + 1);
        buffer = malloc(claimed ? claimed : 1);
        n_calls++;
        record("fmi3SerializeFMUState(state %d, size %zu of %zu)", k, claimed, size);
        st = status_of(fmi3SerializeFMUState(s->instance, s->fmu_states[k], buffer, claimed));
        if (st == fmi3OK) keep_blob(buffer, claimed);
        free(buffer);
        return;
    }
    case B_DESERIALIZE: {
        int k = (int)rnd(STATES);
        size_t size;
        unsigned char *bytes;
        if (!fmi3DeserializeFMUState) break;
        bytes = corrupted_blob(&size);
        record("fmi3DeserializeFMUState(%zu bytes into state %d)", size, k);
        st = status_of(fmi3DeserializeFMUState(s->instance, bytes, size, &s->fmu_states[k]));
        free(bytes);
        if (st == fmi3OK && chance(70) && n_calls < limit) {
            n_calls++;
            record("fmi3SetFMUState(deserialized state %d)", k);
            st = status_of(fmi3SetFMUState(s->instance, s->fmu_states[k]));
            if (st == fmi3OK) { s->time_known = 0; outputs3(s, "fmi3SetFMUState of a deserialized state"); }
        }
        return;
    }
    case B_LOGGING: {
        fmi3String categories[4];
        size_t nc = rnd(5);
        for (i = 0; i < nc; i++) categories[i] = nasty_string();
        record("fmi3SetDebugLogging(n=%zu)", nc);
        if (fmi3SetDebugLogging) status_of(fmi3SetDebugLogging(s->instance, chance(50), nc, nc ? categories : NULL));
        return;
    }
    case B_MODES: {
        fmi3Boolean a = 0, b = 0, c = 0, d = 0, e = 0;
        fmi3Float64 next = 0.0;
        size_t deps = 0;
        fmi3Clock clocks[4];
        switch (rnd(6)) {
        case 0: record("fmi3EnterEventMode"); if (fmi3EnterEventMode) status_of(fmi3EnterEventMode(s->instance)); break;
        case 1: record("fmi3EnterStepMode"); if (fmi3EnterStepMode) status_of(fmi3EnterStepMode(s->instance)); break;
        case 2:
            record("fmi3EnterConfigurationMode + fmi3ExitConfigurationMode");
            if (fmi3EnterConfigurationMode) status_of(fmi3EnterConfigurationMode(s->instance));
            if (fmi3ExitConfigurationMode) status_of(fmi3ExitConfigurationMode(s->instance));
            break;
        case 3:
            record("fmi3UpdateDiscreteStates");
            if (fmi3UpdateDiscreteStates) status_of(fmi3UpdateDiscreteStates(s->instance, &a, &b, &c, &d, &e, &next));
            break;
        case 4:
            record("fmi3GetNumberOfVariableDependencies");
            if (fmi3GetNumberOfVariableDependencies)
                status_of(fmi3GetNumberOfVariableDependencies(s->instance, pick_vr('r', 'o'), &deps));
            break;
        default:
            fill_vrs(vrs, 4, 'c', 0);
            record("fmi3GetClock(n=4)");
            if (fmi3GetClock) {
                st = status_of(fmi3GetClock(s->instance, vrs, 4, clocks));
                check_vrs(st == fmi3OK, vrs, 4, 'c', "fmi3GetClock");
            }
        }
        return;
    }
    case B_DERIVATIVES: {
        unsigned knowns[64];
        double seed_values[64], *out;
        fmi3Int32 orders[64];
        size_t nout = chance(80) ? n : rnd((unsigned)n + 1);
        out = malloc((nout ? nout : 1) * sizeof *out);
        fill_vrs(vrs, n, 'r', 'o');
        fill_vrs(knowns, n, 'r', 'i');
        for (i = 0; i < n; i++) { seed_values[i] = nasty_double(); orders[i] = nasty_int(); }
        switch (rnd(3)) {
        case 0:
            record("fmi3GetDirectionalDerivative(n=%zu, nSensitivity=%zu)", n, nout);
            if (fmi3GetDirectionalDerivative)
                status_of(fmi3GetDirectionalDerivative(s->instance, n ? vrs : NULL, n, n ? knowns : NULL, n,
                                                       n ? seed_values : NULL, n, nout ? out : NULL, nout));
            break;
        case 1:
            record("fmi3GetAdjointDerivative(n=%zu, nSensitivity=%zu)", n, nout);
            if (fmi3GetAdjointDerivative)
                status_of(fmi3GetAdjointDerivative(s->instance, n ? vrs : NULL, n, n ? knowns : NULL, n,
                                                   n ? seed_values : NULL, n, nout ? out : NULL, nout));
            break;
        default:
            record("fmi3GetOutputDerivatives(n=%zu, nValues=%zu)", n, nout);
            if (fmi3GetOutputDerivatives)
                status_of(fmi3GetOutputDerivatives(s->instance, n ? vrs : NULL, n, n ? orders : NULL,
                                                   nout ? out : NULL, nout));
            break;
        }
        free(out);
        return;
    }
    }
    record("(skipped: function not exported)");
}

/* ================================ main ================================ */

int main(int argc, char **argv) {
    fmu_library lib;
    int version, k, a;
    if (argc < 7) {
        fprintf(stderr, "usage: fmi_fuzz FMI_VERSION LIBRARY TOKEN SEED CALLS VARIABLES [-v] [-keepstates] "
                "[-range VR:LO:HI ...]\n");
        return 2;
    }
    version = atoi(argv[1]);
    fuzz_token = argv[3];
    seed_value = strtoull(argv[4], NULL, 10);
    limit = strtoull(argv[5], NULL, 10);
    for (a = 7; a < argc; a++) {
        if (strcmp(argv[a], "-v") == 0) verbose = 1;
        else if (strcmp(argv[a], "-keepstates") == 0) keep_states_at_free = 1;
        else if (strcmp(argv[a], "-range") == 0 && a + 1 < argc && n_ranges < MAX_RANGES &&
                 sscanf(argv[a + 1], "%u:%lf:%lf", &ranges[n_ranges].vr, &ranges[n_ranges].lo,
                        &ranges[n_ranges].hi) == 3) { n_ranges++; a++; }
        else { fprintf(stderr, "fmi_fuzz: unknown option %s\n", argv[a]); return 2; }
    }
    if ((version != 2 && version != 3) || !parse_variables(argv[6])) {
        fprintf(stderr, "fmi_fuzz: bad arguments\n");
        return 2;
    }
    lib = fmu_open(argv[2]);
    if (!lib) { fprintf(stderr, "fmi_fuzz: cannot load %s\n", argv[2]); return 2; }
    if (!(version == 2 ? load2(lib) : load3(lib))) {
        fprintf(stderr, "fmi_fuzz: a co-simulation function is missing\n");
        return 2;
    }
    rng_seed(seed_value);
    while (n_calls < limit) {
        if (version == 2) step2(); else step3();
    }
    for (k = 0; k < SLOTS; k++)
        if (slots[k].instance) {
            if (version == 2) free_slot2(&slots[k]); else free_slot3(&slots[k]);
        }
    for (k = 0; k < BLOBS; k++) free(blobs[k]);
    /* the library stays loaded: LeakSanitizer then names the FMU's functions in its reports */
    (void)fmu_close;
    printf("seed %llu calls %llu ok %llu warning %llu discard %llu error %llu fatal %llu other %llu "
           "log_messages %llu failed_allocations %llu findings %llu checksum %016llx\n",
           (unsigned long long)seed_value, n_calls, statuses[0], statuses[1], statuses[2], statuses[3],
           statuses[4], statuses[5], log_messages, oom_calls, findings, (unsigned long long)checksum);
    (void)state_names;
    return findings ? 3 : 0;
}
