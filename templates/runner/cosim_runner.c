/* The compiled co-simulation runner of lpvfmu (generator/interop/engine_c.py loads it with
 * ctypes). It runs the master algorithm of generator/sim/master.py over FMUs loaded with
 * dlopen (LoadLibrary on Windows): the Python side computes the exchange plan (sim/plan.py),
 * the value slots, the time grid and the held signal samples exactly as the master does; this
 * file only replays them, call for call, so that the FMUs see the same calls with the same
 * arguments in the same order and the trajectories are the same bits.
 *
 * One step k: the signal samples of step k into their slots; per plan stage the copies of
 * connected values followed by one fmiGet/fmiSet call on a contiguous range of slots; a record
 * (every slot) when k is a record step; fmiDoStep(t_k, h_k) on every FMU in order; FMI 3's
 * terminateSimulation checked after all of them. After the last step, the exchange at t_N and
 * the last record, without doStep.
 *
 * Batches: one instance per FMU serves every run of a call and of later calls. Between runs
 * an instance is terminated and reset (fmi2Reset / fmi3Reset); when the FMU can serialize its
 * state, the serialized state after the reset is compared byte for byte with the one taken
 * right after instantiation, and a mismatch (a reset that does not restore the initial state)
 * frees the instance and instantiates a fresh one. Without serialization every run gets a
 * fresh instance (an unchecked reset is never trusted). A run that fails frees its instances.
 *
 * Errors: a status above warning stops the run, with the fmpy message of that call
 * ("fmi2DoStep failed with status 3 (error)."), the FMU's log messages kept per run. A crash
 * (SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT) inside an FMU call is caught on POSIX systems:
 * the run reports the signal, the instances of the crashed call are abandoned (never called
 * again, their memory is not freed) and the next run instantiates fresh ones.
 *
 * Watchdog: with a timeout, a watchdog thread gives every run that many seconds of wall-clock
 * time; a run over it is interrupted by WATCHDOG_SIGNAL sent to the running thread (an FMU
 * looping inside doStep never returns), caught like a crash and reported as timed out.
 */
#ifndef _WIN32
#define _XOPEN_SOURCE 700
#endif

#ifndef _WIN32
#include <pthread.h>
#endif
#include <errno.h>
#include <setjmp.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#ifdef _WIN32
#include <windows.h>
#define RUNNER_EXPORT __declspec(dllexport)
typedef HMODULE library_t;
static library_t open_library(const char *path) { return LoadLibraryA(path); }
static void *library_symbol(library_t lib, const char *name) {
    FARPROC proc = GetProcAddress(lib, name);
    void *p;
    memcpy(&p, &proc, sizeof p);
    return p;
}
#else
#include <dlfcn.h>
#define RUNNER_EXPORT __attribute__((visibility("default")))
typedef void *library_t;
static library_t open_library(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *library_symbol(library_t lib, const char *name) { return dlsym(lib, name); }
#endif

#define MAX_LOG_MESSAGES 200      /* per instance and run, as the fmpy binding (sim/fmi.py) */
#define MESSAGE_SIZE 1024

/* outcome of a run (status[0]) */
enum { RUN_OK = 0, RUN_INIT_FAILED = 1, RUN_FAILED = 2, RUN_TERMINATED = 3, RUN_CRASHED = 4,
       RUN_NO_MEMORY = 5, RUN_TIMED_OUT = 6 };
/* instance states */
enum { INST_NONE = 0, INST_READY = 1, INST_RUNNING = 2, INST_TERMINATED = 3, INST_FAILED = 4 };
/* types of the values read at the end */
enum { TYPE_FLOAT64 = 0, TYPE_INT32 = 1, TYPE_BOOLEAN = 2, TYPE_INT64 = 3, TYPE_UINT32 = 4,
       TYPE_UINT64 = 5 };

typedef struct {
    int fmi;                      /* 2 or 3 */
    char *name, *token, *resource;
    int can_serialize;
    library_t lib;
    /* FMI 2 */
    fmi2InstantiateTYPE *i2;
    fmi2FreeInstanceTYPE *free2;
    fmi2SetupExperimentTYPE *setup2;
    fmi2EnterInitializationModeTYPE *enter2;
    fmi2ExitInitializationModeTYPE *exit2;
    fmi2TerminateTYPE *term2;
    fmi2ResetTYPE *reset2;
    fmi2GetRealTYPE *get2;
    fmi2SetRealTYPE *set2;
    fmi2GetIntegerTYPE *geti2;
    fmi2GetBooleanTYPE *getb2;
    fmi2DoStepTYPE *step2;
    fmi2GetFMUstateTYPE *gets2;
    fmi2FreeFMUstateTYPE *frees2;
    fmi2SerializedFMUstateSizeTYPE *sizes2;
    fmi2SerializeFMUstateTYPE *ser2;
    fmi2CallbackFunctions callbacks2;
    /* FMI 3 */
    fmi3InstantiateCoSimulationTYPE *i3;
    fmi3FreeInstanceTYPE *free3;
    fmi3EnterInitializationModeTYPE *enter3;
    fmi3ExitInitializationModeTYPE *exit3;
    fmi3TerminateTYPE *term3;
    fmi3ResetTYPE *reset3;
    fmi3GetFloat64TYPE *get3;
    fmi3SetFloat64TYPE *set3;
    fmi3GetInt32TYPE *geti3;
    fmi3GetInt64TYPE *getl3;
    fmi3GetUInt32TYPE *getu3;
    fmi3GetUInt64TYPE *getul3;
    fmi3GetBooleanTYPE *getb3;
    fmi3DoStepTYPE *step3;
    fmi3GetFMUStateTYPE *gets3;
    fmi3FreeFMUStateTYPE *frees3;
    fmi3SerializedFMUStateSizeTYPE *sizes3;
    fmi3SerializeFMUStateTYPE *ser3;
    fmi3Boolean event, terminate, early;
    fmi3Float64 last_time;
    /* the instance */
    void *component;
    int state;
    unsigned char *snapshot;      /* serialized state right after instantiation */
    size_t snapshot_size;
    int no_reset;                 /* instantiate fresh for every run */
    long resets, fresh, reset_mismatches;
    /* the log of the current run */
    char *log;
    size_t log_len, log_cap;
    int log_count;
} Fmu;

typedef struct {
    int set;                      /* 0: get outputs, 1: set inputs */
    int fmu, n, first;            /* n values at slots first..first+n-1 */
    unsigned int *vr;
    int n_copies;
    int *copy_dst, *copy_src;
} Stage;

typedef struct {
    int n_fmus, n_slots;
    Fmu *fmus;
    int n_stages;
    Stage *stages;
    int n_feeds;
    int *feed_slot;
    int n_starts;                 /* start values: per FMU one set call, in the given order */
    int *start_fmu;
    unsigned int *start_vr;
    int n_finals;
    int *final_fmu, *final_type;
    unsigned int *final_vr;
    double *values;
    /* per run of the last call */
    int n_runs;
    char **messages;
    char **logs;                  /* n_runs * n_fmus */
    /* where the current run is, for the error and crash reports */
    volatile long at_step, at_record;
    volatile int at_fmu;
    const char *volatile at_call;
    char error[MESSAGE_SIZE];
} Runner;

/* ---- small helpers -------------------------------------------------------------------------- */

static char *copy_text(const char *s) {
    size_t n = strlen(s ? s : "");
    char *d = (char *)malloc(n + 1);
    if (d) memcpy(d, s ? s : "", n + 1);
    return d;
}

static const char *status_label(int status) {
    static const char *labels[] = {"ok", "warning", "discard", "error", "fatal", "pending"};
    return status >= 0 && status <= 5 ? labels[status] : "illegal return code";
}

static void append_log(Fmu *f, int status, const char *category, const char *text) {
    static const char *labels[] = {"OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"};
    char line[MESSAGE_SIZE];
    char number[16];
    const char *label = labels[0];
    size_t n;
    if (f->log_count >= MAX_LOG_MESSAGES) return;
    if (status >= 0 && status <= 5) label = labels[status];
    else {
        snprintf(number, sizeof number, "%d", status);
        label = number;
    }
    n = (size_t)snprintf(line, sizeof line, "[%s] %s%s%s\n", label, category && category[0] ? category : "",
                         category && category[0] ? ": " : "", text ? text : "");
    if (n >= sizeof line) n = sizeof line - 1;
    if (f->log_len + n + 1 > f->log_cap) {
        size_t cap = f->log_cap ? 2 * f->log_cap : 4096;
        char *p;
        while (cap < f->log_len + n + 1) cap *= 2;
        p = (char *)realloc(f->log, cap);
        if (!p) return;
        f->log = p;
        f->log_cap = cap;
    }
    memcpy(f->log + f->log_len, line, n);
    f->log_len += n;
    f->log[f->log_len] = '\0';
    f->log_count++;
}

static void logger2(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    char text[MESSAGE_SIZE];
    va_list args;
    (void)instance;
    if (!env) return;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    append_log((Fmu *)env, (int)status, category, text);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    if (env) append_log((Fmu *)env, (int)status, category, message);
}

#define LOAD(f, var, name) do {                                                 \
        void *sym_ = library_symbol((f)->lib, name);                            \
        memcpy(&(var), &sym_, sizeof(var));                                     \
    } while (0)

/* ---- building a runner -------------------------------------------------------------------- */

RUNNER_EXPORT Runner *lpv_runner_new(int n_fmus, int n_slots) {
    Runner *r = (Runner *)calloc(1, sizeof *r);
    if (!r) return NULL;
    r->n_fmus = n_fmus;
    r->n_slots = n_slots;
    r->fmus = (Fmu *)calloc((size_t)(n_fmus > 0 ? n_fmus : 1), sizeof(Fmu));
    r->values = (double *)calloc((size_t)(n_slots > 0 ? n_slots : 1), sizeof(double));
    if (!r->fmus || !r->values) {
        free(r->fmus);
        free(r->values);
        free(r);
        return NULL;
    }
    return r;
}

RUNNER_EXPORT const char *lpv_runner_error(Runner *r) { return r->error; }

/* Load FMU i's library and its functions; 0 (and lpv_runner_error) when one is missing. */
RUNNER_EXPORT int lpv_runner_fmu(Runner *r, int i, int fmi, const char *library, const char *name,
                                 const char *token, const char *resource, int can_serialize) {
    Fmu *f = &r->fmus[i];
    const char *missing = NULL;
    f->fmi = fmi;
    f->name = copy_text(name);
    f->token = copy_text(token);
    f->resource = copy_text(resource);
    f->can_serialize = can_serialize;
    f->no_reset = !can_serialize;
    if (!f->name || !f->token || !f->resource) {
        snprintf(r->error, sizeof r->error, "out of memory");
        return 0;
    }
    f->lib = open_library(library);
    if (!f->lib) {
#ifdef _WIN32
        snprintf(r->error, sizeof r->error, "%s: cannot load %s", name, library);
#else
        snprintf(r->error, sizeof r->error, "%s: cannot load %s: %s", name, library, dlerror());
#endif
        return 0;
    }
#define NEED(var, sym) do { LOAD(f, var, sym); if (!(var) && !missing) missing = sym; } while (0)
#define WANT(var, sym) LOAD(f, var, sym)
    if (fmi == 2) {
        NEED(f->i2, "fmi2Instantiate");
        NEED(f->free2, "fmi2FreeInstance");
        NEED(f->setup2, "fmi2SetupExperiment");
        NEED(f->enter2, "fmi2EnterInitializationMode");
        NEED(f->exit2, "fmi2ExitInitializationMode");
        NEED(f->term2, "fmi2Terminate");
        NEED(f->get2, "fmi2GetReal");
        NEED(f->set2, "fmi2SetReal");
        NEED(f->step2, "fmi2DoStep");
        WANT(f->reset2, "fmi2Reset");
        WANT(f->geti2, "fmi2GetInteger");
        WANT(f->getb2, "fmi2GetBoolean");
        WANT(f->gets2, "fmi2GetFMUstate");
        WANT(f->frees2, "fmi2FreeFMUstate");
        WANT(f->sizes2, "fmi2SerializedFMUstateSize");
        WANT(f->ser2, "fmi2SerializeFMUstate");
        if (!f->reset2 || !f->gets2 || !f->frees2 || !f->sizes2 || !f->ser2) f->no_reset = 1;
        f->callbacks2.logger = logger2;
        f->callbacks2.allocateMemory = calloc;
        f->callbacks2.freeMemory = free;
        f->callbacks2.stepFinished = NULL;
        f->callbacks2.componentEnvironment = f;
    } else {
        NEED(f->i3, "fmi3InstantiateCoSimulation");
        NEED(f->free3, "fmi3FreeInstance");
        NEED(f->enter3, "fmi3EnterInitializationMode");
        NEED(f->exit3, "fmi3ExitInitializationMode");
        NEED(f->term3, "fmi3Terminate");
        NEED(f->get3, "fmi3GetFloat64");
        NEED(f->set3, "fmi3SetFloat64");
        NEED(f->step3, "fmi3DoStep");
        WANT(f->reset3, "fmi3Reset");
        WANT(f->geti3, "fmi3GetInt32");
        WANT(f->getl3, "fmi3GetInt64");
        WANT(f->getu3, "fmi3GetUInt32");
        WANT(f->getul3, "fmi3GetUInt64");
        WANT(f->getb3, "fmi3GetBoolean");
        WANT(f->gets3, "fmi3GetFMUState");
        WANT(f->frees3, "fmi3FreeFMUState");
        WANT(f->sizes3, "fmi3SerializedFMUStateSize");
        WANT(f->ser3, "fmi3SerializeFMUState");
        if (!f->reset3 || !f->gets3 || !f->frees3 || !f->sizes3 || !f->ser3) f->no_reset = 1;
    }
#undef NEED
#undef WANT
    if (missing) {
        snprintf(r->error, sizeof r->error, "%s: %s does not export %s", name, library, missing);
        return 0;
    }
    return 1;
}

static void *copy_ints(const void *src, int n) {
    void *p = malloc((size_t)(n > 0 ? n : 1) * sizeof(int));
    if (p && n > 0) memcpy(p, src, (size_t)n * sizeof(int));
    return p;
}

/* The exchange plan: per stage (set?, fmu, n, first slot, offset into vrs, copies, offset into
 * the copy lists). */
RUNNER_EXPORT int lpv_runner_plan(Runner *r, int n_stages, const int *set, const int *fmu, const int *n,
                                  const int *first, const unsigned int *vrs, const int *n_copies,
                                  const int *copy_dst, const int *copy_src) {
    int s, vr_off = 0, copy_off = 0;
    r->stages = (Stage *)calloc((size_t)(n_stages > 0 ? n_stages : 1), sizeof(Stage));
    if (!r->stages) return 0;
    r->n_stages = n_stages;
    for (s = 0; s < n_stages; s++) {
        Stage *st = &r->stages[s];
        st->set = set[s];
        st->fmu = fmu[s];
        st->n = n[s];
        st->first = first[s];
        st->vr = (unsigned int *)copy_ints(vrs + vr_off, n[s]);
        st->n_copies = n_copies[s];
        st->copy_dst = (int *)copy_ints(copy_dst + copy_off, n_copies[s]);
        st->copy_src = (int *)copy_ints(copy_src + copy_off, n_copies[s]);
        if (!st->vr || !st->copy_dst || !st->copy_src) return 0;
        vr_off += n[s];
        copy_off += n_copies[s];
    }
    return 1;
}

RUNNER_EXPORT int lpv_runner_io(Runner *r, int n_feeds, const int *feed_slot, int n_starts, const int *start_fmu,
                                const unsigned int *start_vr, int n_finals, const int *final_fmu,
                                const unsigned int *final_vr, const int *final_type) {
    r->n_feeds = n_feeds;
    r->feed_slot = (int *)copy_ints(feed_slot, n_feeds);
    r->n_starts = n_starts;
    r->start_fmu = (int *)copy_ints(start_fmu, n_starts);
    r->start_vr = (unsigned int *)copy_ints(start_vr, n_starts);
    r->n_finals = n_finals;
    r->final_fmu = (int *)copy_ints(final_fmu, n_finals);
    r->final_vr = (unsigned int *)copy_ints(final_vr, n_finals);
    r->final_type = (int *)copy_ints(final_type, n_finals);
    return r->feed_slot && r->start_fmu && r->start_vr && r->final_fmu && r->final_vr && r->final_type;
}

/* ---- instances ------------------------------------------------------------------------------ */

static int instantiate(Fmu *f) {
    static const fmi3ValueReference none[1] = {0};
    if (f->fmi == 2)
        f->component = f->i2(f->name, fmi2CoSimulation, f->token, f->resource, &f->callbacks2, fmi2False, fmi2False);
    else
        f->component = f->i3(f->name, f->token, f->resource, fmi3False, fmi3False, fmi3False, fmi3False, none, 0,
                             (fmi3InstanceEnvironment)f, logger3, NULL);
    f->fresh++;
    f->state = f->component ? INST_READY : INST_NONE;
    return f->component != NULL;
}

static void free_instance(Fmu *f) {
    if (f->component) {
        if (f->fmi == 2) f->free2(f->component);
        else f->free3(f->component);
    }
    f->component = NULL;
    f->state = INST_NONE;
}

/* The serialized state of the instance now (malloc'd; NULL when the FMU cannot give it). */
static unsigned char *serialized_state(Fmu *f, size_t *size) {
    unsigned char *buffer = NULL;
    int ok;
    *size = 0;
    if (f->fmi == 2) {
        fmi2FMUstate s = NULL;
        if (f->gets2(f->component, &s) > fmi2Warning) return NULL;
        ok = f->sizes2(f->component, s, size) <= fmi2Warning && *size > 0 && (buffer = (unsigned char *)malloc(*size));
        if (ok && f->ser2(f->component, s, (fmi2Byte *)buffer, *size) > fmi2Warning) ok = 0;
        f->frees2(f->component, &s);
    } else {
        fmi3FMUState s = NULL;
        if (f->gets3(f->component, &s) > fmi3Warning) return NULL;
        ok = f->sizes3(f->component, s, size) <= fmi3Warning && *size > 0 && (buffer = (unsigned char *)malloc(*size));
        if (ok && f->ser3(f->component, s, (fmi3Byte *)buffer, *size) > fmi3Warning) ok = 0;
        f->frees3(f->component, &s);
    }
    if (!ok) {
        free(buffer);
        return NULL;
    }
    return buffer;
}

static int fresh_instance(Fmu *f) {
    if (!instantiate(f)) return 0;
    if (!f->no_reset && !f->snapshot) {
        f->snapshot = serialized_state(f, &f->snapshot_size);
        if (!f->snapshot) f->no_reset = 1;       /* cannot check a reset: never reset */
    }
    return 1;
}

/* An instance in its initial state for the next run: a reset one whose serialized state equals
 * the state right after instantiation, else a fresh one. */
static int ready_instance(Fmu *f) {
    if (f->state == INST_TERMINATED && !f->no_reset) {
        int status = f->fmi == 2 ? (int)f->reset2(f->component) : (int)f->reset3(f->component);
        if (status <= 1) {
            size_t size;
            unsigned char *now = serialized_state(f, &size);
            int same = now && size == f->snapshot_size && memcmp(now, f->snapshot, size) == 0;
            free(now);
            if (same) {
                f->resets++;
                f->state = INST_READY;
                return 1;
            }
            f->reset_mismatches++;
        }
    }
    if (f->state != INST_NONE) free_instance(f);
    return fresh_instance(f);
}

static void terminate_instance(Fmu *f) {
    if (f->state == INST_RUNNING) {
        int status = f->fmi == 2 ? (int)f->term2(f->component) : (int)f->term3(f->component);
        f->state = status <= 1 ? INST_TERMINATED : INST_FAILED;
    }
}

/* ---- crashes -------------------------------------------------------------------------------- */

#ifndef _WIN32
#define N_CRASH_SIGNALS 5
static const int crash_signals[N_CRASH_SIGNALS] = {SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT};
static __thread sigjmp_buf *crash_target;
static struct sigaction previous[N_CRASH_SIGNALS];
static struct sigaction previous_watchdog;
static __thread char *alternate_stack;
/* The handlers are process-wide, the jump targets per thread: threads running batches at the
 * same time (a campaign's worker threads) share one installation, counted under a mutex; the
 * last one to finish restores the previous handlers. */
static pthread_mutex_t crash_mutex = PTHREAD_MUTEX_INITIALIZER;
static int crash_users;

/* SIGVTALRM: neither Python nor pytest-timeout uses it, so no handler of theirs is replaced */
#define WATCHDOG_SIGNAL SIGVTALRM

static void on_crash(int sig) {
    int i;
    if (crash_target) siglongjmp(*crash_target, sig);
    /* a watchdog signal that arrives after its run ended: nothing to interrupt */
    if (sig == WATCHDOG_SIGNAL) return;
    /* not inside a run of this thread: restore the previous handlers, the fault repeats there */
    for (i = 0; i < N_CRASH_SIGNALS; i++) sigaction(crash_signals[i], &previous[i], NULL);
}

static void catch_crashes(void) {
    struct sigaction action;
    stack_t current;
    int i;
    if (sigaltstack(NULL, &current) == 0 && (current.ss_flags & SS_DISABLE) && !alternate_stack) {
        stack_t stack;
        alternate_stack = (char *)malloc(1 << 16);
        if (alternate_stack) {
            stack.ss_sp = alternate_stack;
            stack.ss_size = 1 << 16;
            stack.ss_flags = 0;
            sigaltstack(&stack, NULL);
        }
    }
    memset(&action, 0, sizeof action);
    action.sa_handler = on_crash;
    action.sa_flags = SA_ONSTACK | SA_NODEFER;
    sigemptyset(&action.sa_mask);
    pthread_mutex_lock(&crash_mutex);
    if (crash_users++ == 0) {
        for (i = 0; i < N_CRASH_SIGNALS; i++) sigaction(crash_signals[i], &action, &previous[i]);
        sigaction(WATCHDOG_SIGNAL, &action, &previous_watchdog);
    }
    pthread_mutex_unlock(&crash_mutex);
}

static void release_crashes(void) {
    int i;
    pthread_mutex_lock(&crash_mutex);
    if (--crash_users == 0) {
        for (i = 0; i < N_CRASH_SIGNALS; i++) sigaction(crash_signals[i], &previous[i], NULL);
        sigaction(WATCHDOG_SIGNAL, &previous_watchdog, NULL);
    }
    pthread_mutex_unlock(&crash_mutex);
}

/* ---- the watchdog: one thread per batch, re-armed for every run ------------------------------ */

typedef struct {
    pthread_mutex_t mutex;
    pthread_cond_t cond;
    pthread_t target;             /* the thread running the batch */
    struct timespec deadline;
    int armed, fired, done;
} Watchdog;

static void *watch(void *arg) {
    Watchdog *w = (Watchdog *)arg;
    pthread_mutex_lock(&w->mutex);
    while (!w->done) {
        if (!w->armed) {
            pthread_cond_wait(&w->cond, &w->mutex);
            continue;
        }
        if (pthread_cond_timedwait(&w->cond, &w->mutex, &w->deadline) == ETIMEDOUT && w->armed) {
            /* under the mutex: the run cannot disarm (and end) between the test and the kill */
            w->armed = 0;
            w->fired = 1;
            pthread_kill(w->target, WATCHDOG_SIGNAL);
        }
    }
    pthread_mutex_unlock(&w->mutex);
    return NULL;
}

static int watchdog_start(Watchdog *w) {
    memset(w, 0, sizeof *w);
    w->target = pthread_self();
    if (pthread_mutex_init(&w->mutex, NULL) != 0) return 0;
    {
        pthread_condattr_t attr;
        pthread_condattr_init(&attr);
        pthread_condattr_setclock(&attr, CLOCK_MONOTONIC);   /* immune to clock changes */
        if (pthread_cond_init(&w->cond, &attr) != 0) return 0;
        pthread_condattr_destroy(&attr);
    }
    return 1;
}

static void watchdog_arm(Watchdog *w, double seconds) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    pthread_mutex_lock(&w->mutex);
    w->deadline.tv_sec = now.tv_sec + (time_t)seconds;
    w->deadline.tv_nsec = now.tv_nsec + (long)((seconds - (double)(time_t)seconds) * 1e9);
    if (w->deadline.tv_nsec >= 1000000000L) {
        w->deadline.tv_sec += 1;
        w->deadline.tv_nsec -= 1000000000L;
    }
    w->armed = 1;
    w->fired = 0;
    pthread_cond_signal(&w->cond);
    pthread_mutex_unlock(&w->mutex);
}

/* whether the watchdog fired for the run that just ended */
static int watchdog_disarm(Watchdog *w) {
    int fired;
    pthread_mutex_lock(&w->mutex);
    w->armed = 0;
    fired = w->fired;
    pthread_cond_signal(&w->cond);
    pthread_mutex_unlock(&w->mutex);
    return fired;
}

static void watchdog_stop(Watchdog *w, pthread_t thread) {
    pthread_mutex_lock(&w->mutex);
    w->done = 1;
    pthread_cond_signal(&w->cond);
    pthread_mutex_unlock(&w->mutex);
    pthread_join(thread, NULL);
    pthread_cond_destroy(&w->cond);
    pthread_mutex_destroy(&w->mutex);
}
#endif

/* ---- one run -------------------------------------------------------------------------------- */

typedef struct {
    long n_steps;
    const double *times, *steps;
    double t_start, t_stop;
    const double *feeds;          /* n_feeds * (n_steps + 1) for this run */
    const double *starts;         /* n_starts for this run */
    long n_records;
    const long *record_steps;
    double *rec;                  /* n_records * n_slots for this run */
    double *finals;
    long *status;                 /* outcome, records, step, fmu, FMI status or signal, looping */
    char *message;
} RunArgs;

#define CALL(r, i, name) ((r)->at_fmu = (i), (r)->at_call = (name))

static int fail(Runner *r, RunArgs *a, int outcome, int status, const char *function) {
    Fmu *f = &r->fmus[r->at_fmu];
    a->status[0] = outcome;
    a->status[3] = r->at_fmu;
    a->status[4] = status;
    snprintf(a->message, MESSAGE_SIZE, "%s failed with status %d (%s).", function, status, status_label(status));
    f->state = INST_FAILED;
    return outcome;
}

static int exchange(Runner *r, RunArgs *a, long k) {
    double *v = r->values;
    int s, j;
    const long stride = a->n_steps + 1;
    for (j = 0; j < r->n_feeds; j++) v[r->feed_slot[j]] = a->feeds[j * stride + k];
    for (s = 0; s < r->n_stages; s++) {
        const Stage *st = &r->stages[s];
        Fmu *f = &r->fmus[st->fmu];
        int status;
        for (j = 0; j < st->n_copies; j++) v[st->copy_dst[j]] = v[st->copy_src[j]];
        if (f->fmi == 2) {
            if (st->set) {
                CALL(r, st->fmu, "fmi2SetReal");
                status = (int)f->set2(f->component, st->vr, (size_t)st->n, v + st->first);
            } else {
                CALL(r, st->fmu, "fmi2GetReal");
                status = (int)f->get2(f->component, st->vr, (size_t)st->n, v + st->first);
            }
        } else {
            if (st->set) {
                CALL(r, st->fmu, "fmi3SetFloat64");
                status = (int)f->set3(f->component, st->vr, (size_t)st->n, v + st->first, (size_t)st->n);
            } else {
                CALL(r, st->fmu, "fmi3GetFloat64");
                status = (int)f->get3(f->component, st->vr, (size_t)st->n, v + st->first, (size_t)st->n);
            }
        }
        if (status > 1) return fail(r, a, RUN_FAILED, status, r->at_call);
    }
    return RUN_OK;
}

static int read_final(Fmu *f, unsigned int vr, int type, double *out) {
    int status = 3;
    if (f->fmi == 2) {
        if (type == TYPE_FLOAT64) { fmi2Real x; status = (int)f->get2(f->component, &vr, 1, &x); *out = x; }
        else if (type == TYPE_INT32 && f->geti2) { fmi2Integer x; status = (int)f->geti2(f->component, &vr, 1, &x); *out = x; }
        else if (type == TYPE_BOOLEAN && f->getb2) { fmi2Boolean x; status = (int)f->getb2(f->component, &vr, 1, &x); *out = x; }
    } else {
        if (type == TYPE_FLOAT64) { fmi3Float64 x; status = (int)f->get3(f->component, &vr, 1, &x, 1); *out = x; }
        else if (type == TYPE_INT32 && f->geti3) { fmi3Int32 x; status = (int)f->geti3(f->component, &vr, 1, &x, 1); *out = x; }
        else if (type == TYPE_INT64 && f->getl3) { fmi3Int64 x; status = (int)f->getl3(f->component, &vr, 1, &x, 1); *out = (double)x; }
        else if (type == TYPE_UINT32 && f->getu3) { fmi3UInt32 x; status = (int)f->getu3(f->component, &vr, 1, &x, 1); *out = x; }
        else if (type == TYPE_UINT64 && f->getul3) { fmi3UInt64 x; status = (int)f->getul3(f->component, &vr, 1, &x, 1); *out = (double)x; }
        else if (type == TYPE_BOOLEAN && f->getb3) { fmi3Boolean x; status = (int)f->getb3(f->component, &vr, 1, &x, 1); *out = x; }
    }
    return status;
}

static int run_once(Runner *r, RunArgs *a) {
    const size_t row = (size_t)r->n_slots * sizeof(double);
    long k, n_rec = 0, next_rec;
    int i, j, status;

    /* instantiate (or reset), set the start values, initialize: FMU by FMU, as the master */
    for (i = 0; i < r->n_fmus; i++) {
        Fmu *f = &r->fmus[i];
        CALL(r, i, f->fmi == 2 ? "fmi2Instantiate" : "fmi3InstantiateCoSimulation");
        if (!ready_instance(f)) {
            a->status[0] = RUN_INIT_FAILED;
            a->status[3] = i;
            snprintf(a->message, MESSAGE_SIZE, "%s: initialization failed: Failed to instantiate FMU", f->name);
            return RUN_INIT_FAILED;
        }
        {
            unsigned int vrs[64];
            double vals[64];
            int m = 0;
            for (j = 0; j < r->n_starts; j++) {
                if (r->start_fmu[j] != i) continue;
                if (m == 64) break;
                vrs[m] = r->start_vr[j];
                vals[m++] = a->starts[j];
            }
            if (m > 0) {
                CALL(r, i, f->fmi == 2 ? "fmi2SetReal" : "fmi3SetFloat64");
                status = f->fmi == 2 ? (int)f->set2(f->component, vrs, (size_t)m, vals)
                                     : (int)f->set3(f->component, vrs, (size_t)m, vals, (size_t)m);
                if (status > 1) {
                    fail(r, a, RUN_INIT_FAILED, status, r->at_call);
                    snprintf(a->message, MESSAGE_SIZE, "%s: initialization failed: %s failed with status %d (%s).",
                             f->name, r->at_call, status, status_label(status));
                    return RUN_INIT_FAILED;
                }
            }
        }
        if (f->fmi == 2) {
            CALL(r, i, "fmi2SetupExperiment");
            status = (int)f->setup2(f->component, fmi2False, 0.0, a->t_start, fmi2True, a->t_stop);
            if (status <= 1) { CALL(r, i, "fmi2EnterInitializationMode"); status = (int)f->enter2(f->component); }
            if (status <= 1) { CALL(r, i, "fmi2ExitInitializationMode"); status = (int)f->exit2(f->component); }
        } else {
            CALL(r, i, "fmi3EnterInitializationMode");
            status = (int)f->enter3(f->component, fmi3False, 0.0, a->t_start, fmi3True, a->t_stop);
            if (status <= 1) { CALL(r, i, "fmi3ExitInitializationMode"); status = (int)f->exit3(f->component); }
        }
        if (status > 1) {
            fail(r, a, RUN_INIT_FAILED, status, r->at_call);
            snprintf(a->message, MESSAGE_SIZE, "%s: initialization failed: %s failed with status %d (%s).", f->name,
                     r->at_call, status, status_label(status));
            return RUN_INIT_FAILED;
        }
        f->state = INST_RUNNING;
    }

    a->status[5] = 1;             /* in the stepping loop */
    next_rec = a->record_steps[0];
    for (k = 0; k < a->n_steps; k++) {
        r->at_step = k;
        if ((status = exchange(r, a, k)) != RUN_OK) return status;
        if (k == next_rec) {
            memcpy(a->rec + (size_t)n_rec * (size_t)r->n_slots, r->values, row);
            r->at_record = ++n_rec;
            next_rec = n_rec < a->n_records ? a->record_steps[n_rec] : -1;
        }
        for (i = 0; i < r->n_fmus; i++) {
            Fmu *f = &r->fmus[i];
            if (f->fmi == 2) {
                CALL(r, i, "fmi2DoStep");
                status = (int)f->step2(f->component, a->times[k], a->steps[k], fmi2True);
            } else {
                CALL(r, i, "fmi3DoStep");
                status = (int)f->step3(f->component, a->times[k], a->steps[k], fmi3True, &f->event, &f->terminate,
                                       &f->early, &f->last_time);
            }
            if (status > 1) return fail(r, a, RUN_FAILED, status, r->at_call);
        }
        for (i = 0; i < r->n_fmus; i++) {
            if (r->fmus[i].fmi == 3 && r->fmus[i].terminate) {
                a->status[0] = RUN_TERMINATED;
                a->status[3] = i;
                return RUN_TERMINATED;
            }
        }
    }
    r->at_step = k;
    if ((status = exchange(r, a, k)) != RUN_OK) return status;
    memcpy(a->rec + (size_t)n_rec * (size_t)r->n_slots, r->values, row);
    r->at_record = ++n_rec;
    for (j = 0; j < r->n_finals; j++) {
        Fmu *f = &r->fmus[r->final_fmu[j]];
        CALL(r, r->final_fmu[j], "reading the outputs at the end");
        status = read_final(f, r->final_vr[j], r->final_type[j], &a->finals[j]);
        if (status > 1) return fail(r, a, RUN_FAILED, status, f->fmi == 2 ? "fmi2Get" : "fmi3Get");
    }
    return RUN_OK;
}

static const char *signal_name(int sig) {
#ifndef _WIN32
    switch (sig) {
    case SIGSEGV: return "SIGSEGV";
    case SIGBUS: return "SIGBUS";
    case SIGFPE: return "SIGFPE";
    case SIGILL: return "SIGILL";
    case SIGABRT: return "SIGABRT";
    case SIGVTALRM: return "SIGVTALRM";
    default: break;
    }
#endif
    (void)sig;
    return "signal";
}

/* run_once with crashes caught: the outcome, or minus the signal that interrupted it */
static int guarded_run(Runner *r, RunArgs *a) {
#ifndef _WIN32
    sigjmp_buf target;
    int sig = sigsetjmp(target, 1);
    if (sig != 0) {
        crash_target = NULL;
        return -sig;
    }
    crash_target = &target;
    sig = run_once(r, a);
    crash_target = NULL;
    return sig;
#else
    return run_once(r, a);
#endif
}

/* Run n_runs runs. Per run i: feeds + i * n_feeds * (n_steps + 1), starts + i * n_starts,
 * rec + i * n_records * n_slots, finals + i * n_finals, status + i * 6 (outcome, records
 * written, step reached, FMU index, FMI status or signal number, stepping started); lpv_runner_message
 * and lpv_runner_log give its message and each FMU's log. timeout > 0: the wall-clock seconds
 * each run may take (the watchdog; POSIX only). Returns the number of runs done. */
RUNNER_EXPORT int lpv_runner_run(Runner *r, int n_runs, long n_steps, const double *times, const double *steps,
                                 double t_start, double t_stop, const double *feeds, const double *starts,
                                 long n_records, const long *record_steps, double *rec, double *finals,
                                 long *status, double timeout) {
    int run, i;
#ifndef _WIN32
    Watchdog dog;
    pthread_t dog_thread;
    int watching = 0;
#else
    (void)timeout;                /* no watchdog on Windows: a looping FMU is not interrupted */
#endif
    for (run = 0; run < r->n_runs; run++) free(r->messages[run]);
    for (run = 0; run < r->n_runs * r->n_fmus; run++) free(r->logs[run]);
    free(r->messages);
    free(r->logs);
    r->n_runs = 0;
    r->messages = (char **)calloc((size_t)(n_runs > 0 ? n_runs : 1), sizeof(char *));
    r->logs = (char **)calloc((size_t)(n_runs > 0 ? n_runs : 1) * (size_t)r->n_fmus, sizeof(char *));
    if (!r->messages || !r->logs) return 0;
    r->n_runs = n_runs;
#ifndef _WIN32
    catch_crashes();
    if (timeout > 0 && watchdog_start(&dog)) {
        watching = pthread_create(&dog_thread, NULL, watch, &dog) == 0;
        if (!watching) {
            pthread_cond_destroy(&dog.cond);
            pthread_mutex_destroy(&dog.mutex);
        }
    }
#endif
    for (run = 0; run < n_runs; run++) {
        RunArgs a;
        int outcome;
        a.n_steps = n_steps;
        a.times = times;
        a.steps = steps;
        a.t_start = t_start;
        a.t_stop = t_stop;
        a.feeds = feeds + (size_t)run * (size_t)r->n_feeds * (size_t)(n_steps + 1);
        a.starts = starts + (size_t)run * (size_t)r->n_starts;
        a.n_records = n_records;
        a.record_steps = record_steps;
        a.rec = rec + (size_t)run * (size_t)n_records * (size_t)r->n_slots;
        a.finals = finals + (size_t)run * (size_t)r->n_finals;
        a.status = status + (size_t)run * 6;
        a.message = r->messages[run] = (char *)calloc(MESSAGE_SIZE, 1);
        if (!a.message) {
            a.status[0] = RUN_NO_MEMORY;
            continue;
        }
        memset(a.status, 0, 6 * sizeof(long));
        for (i = 0; i < r->n_fmus; i++) {
            r->fmus[i].log_len = 0;
            r->fmus[i].log_count = 0;
            if (r->fmus[i].log) r->fmus[i].log[0] = '\0';
        }
        r->at_step = 0;
        r->at_record = 0;
        r->at_fmu = 0;
        r->at_call = "";
#ifndef _WIN32
        if (watching) watchdog_arm(&dog, timeout);
#endif
        outcome = guarded_run(r, &a);
#ifndef _WIN32
        if (watching && watchdog_disarm(&dog) && outcome == -WATCHDOG_SIGNAL) {
            a.status[0] = RUN_TIMED_OUT;
            a.status[3] = r->at_fmu;
            a.status[4] = WATCHDOG_SIGNAL;
            snprintf(a.message, MESSAGE_SIZE, "stopped by the watchdog (%s) after %g s of wall-clock time in %s",
                     signal_name(WATCHDOG_SIGNAL), timeout, r->at_call);
            for (i = 0; i < r->n_fmus; i++) {   /* interrupted mid-call: abandoned as after a crash */
                r->fmus[i].component = NULL;
                r->fmus[i].state = INST_NONE;
            }
            outcome = RUN_TIMED_OUT;
        }
#endif
        if (outcome < 0) {
            int sig = -outcome;
            outcome = RUN_CRASHED;
            a.status[0] = RUN_CRASHED;
            a.status[3] = r->at_fmu;
            a.status[4] = sig;
            snprintf(a.message, MESSAGE_SIZE, "the FMU crashed with signal %d (%s) in %s", sig, signal_name(sig),
                     r->at_call);
            /* the crashed call's instances are left as they are: never called or freed again */
            for (i = 0; i < r->n_fmus; i++) {
                r->fmus[i].component = NULL;
                r->fmus[i].state = INST_NONE;
            }
        }
        a.status[1] = r->at_record;
        a.status[2] = r->at_step;
        for (i = 0; i < r->n_fmus; i++) {
            Fmu *f = &r->fmus[i];
            r->logs[(size_t)run * (size_t)r->n_fmus + (size_t)i] = copy_text(f->log ? f->log : "");
            if (outcome != RUN_OK && outcome != RUN_TERMINATED && f->state == INST_FAILED) {
                free_instance(f);         /* failed: freed without terminate, as the master */
            } else {
                terminate_instance(f);
            }
            if (f->state == INST_FAILED) free_instance(f);
        }
    }
#ifndef _WIN32
    if (watching) watchdog_stop(&dog, dog_thread);
    release_crashes();
#endif
    return n_runs;
}

RUNNER_EXPORT const char *lpv_runner_message(Runner *r, int run) {
    return run >= 0 && run < r->n_runs && r->messages[run] ? r->messages[run] : "";
}

RUNNER_EXPORT const char *lpv_runner_log(Runner *r, int run, int fmu) {
    if (run < 0 || run >= r->n_runs || fmu < 0 || fmu >= r->n_fmus) return "";
    return r->logs[(size_t)run * (size_t)r->n_fmus + (size_t)fmu] ? r->logs[(size_t)run * (size_t)r->n_fmus + (size_t)fmu] : "";
}

/* counts of FMU i: resets that restored the initial state, fresh instantiations, resets whose
 * state differed from the initial one, and whether resets are used at all */
RUNNER_EXPORT void lpv_runner_counts(Runner *r, int i, long *out) {
    out[0] = r->fmus[i].resets;
    out[1] = r->fmus[i].fresh;
    out[2] = r->fmus[i].reset_mismatches;
    out[3] = !r->fmus[i].no_reset;
}

/* Terminate and free every instance and the runner (the libraries stay loaded: an FMU's
 * atexit handlers or threads may still refer to its code). */
RUNNER_EXPORT void lpv_runner_free(Runner *r) {
    int i, s;
    if (!r) return;
    for (i = 0; i < r->n_fmus; i++) {
        Fmu *f = &r->fmus[i];
        terminate_instance(f);
        if (f->lib) free_instance(f);
        free(f->name);
        free(f->token);
        free(f->resource);
        free(f->snapshot);
        free(f->log);
    }
    for (s = 0; s < r->n_stages; s++) {
        free(r->stages[s].vr);
        free(r->stages[s].copy_dst);
        free(r->stages[s].copy_src);
    }
    for (i = 0; i < r->n_runs; i++) free(r->messages[i]);
    for (i = 0; i < r->n_runs * r->n_fmus; i++) free(r->logs[i]);
    free(r->messages);
    free(r->logs);
    free(r->stages);
    free(r->feed_slot);
    free(r->start_fmu);
    free(r->start_vr);
    free(r->final_fmu);
    free(r->final_vr);
    free(r->final_type);
    free(r->values);
    free(r->fmus);
    free(r);
}
