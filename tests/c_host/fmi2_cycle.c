/*
 * A C FMI 2.0 co-simulation host that treats FMUs the way fmusim does (tests/test_bridge.py and
 * tests/test_interop.py).
 *
 * For each FMU named on the command line, in order: dlopen, fmi2Instantiate, start values,
 * fmi2SetupExperiment, fmi2Enter/ExitInitializationMode, fmi2DoStep and fmi2GetReal up to STOP,
 * fmi2Terminate, fmi2FreeInstance, dlclose; then the next FMU (the same FMU may be named again:
 * it is loaded a second time). It returns from main normally, so that the C runtime's exit
 * handlers and every library destructor run, as they do after fmusim.
 *
 * usage: fmi2_cycle [--threads] STOP STEP FMU...
 *   FMU        BINARY|RESOURCES_URI|GUID|OUT_VR[|VR=VALUE,...]: an unpacked FMU's Linux binary,
 *              its resources as a file URI, its GUID, the Real output to print, Real start values
 *   --threads  all FMUs at once: each is loaded and instantiated in the main thread, stepped in a
 *              thread of its own (as libcosim's worker pool does), then freed and closed in the
 *              main thread
 *
 * Output: "NAME t value" lines, "NAME status CALL CODE" for a call that returned more than
 * fmi2Warning (the host then terminates if allowed, frees and closes that FMU and goes on), and
 * "NAME done" after the FMU was closed. Exit status: 0 when every call returned OK or Warning,
 * 1 when some call failed, 2 for a usage error, 3 when dlopen or dlsym failed.
 */
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef struct {
    char name[32];
    char *binary, *uri, *guid, *sets;
    fmi2ValueReference out_vr;
    double stop, step;
    void *lib;
    fmi2Component c;
    int failed;
    fmi2CallbackFunctions cb;
    fmi2Component (*instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                 fmi2Boolean, fmi2Boolean);
    fmi2Status (*setup)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
    fmi2Status (*enter_init)(fmi2Component);
    fmi2Status (*exit_init)(fmi2Component);
    fmi2Status (*terminate)(fmi2Component);
    void (*free_instance)(fmi2Component);
    fmi2Status (*do_step)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
    fmi2Status (*get_real)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);
    fmi2Status (*set_real)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Real[]);
} Fmu;

static pthread_mutex_t out_lock = PTHREAD_MUTEX_INITIALIZER;

static void say(const char *fmt, ...)
{
    va_list ap;
    pthread_mutex_lock(&out_lock);
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    fflush(stdout);
    pthread_mutex_unlock(&out_lock);
}

static void log_message(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    va_list args;
    (void)env;
    pthread_mutex_lock(&out_lock);
    fprintf(stderr, "[%s] status %d %s: ", instance ? instance : "?", (int)status, category ? category : "");
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
    pthread_mutex_unlock(&out_lock);
}

static int ok(Fmu *f, fmi2Status s, const char *call)
{
    if (s <= fmi2Warning) return 1;
    say("%s status %s %d\n", f->name, call, (int)s);
    f->failed = 1;
    return 0;
}

static int load(Fmu *f)
{
    f->lib = dlopen(f->binary, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "dlopen %s: %s\n", f->binary, dlerror());
        return 0;
    }
#define SYM(field, name)                                                                                \
    do {                                                                                                \
        *(void **)(&f->field) = dlsym(f->lib, name);                                                    \
        if (!f->field) {                                                                                \
            fprintf(stderr, "dlsym %s: %s\n", name, dlerror());                                         \
            return 0;                                                                                   \
        }                                                                                               \
    } while (0)
    SYM(instantiate, "fmi2Instantiate");
    SYM(setup, "fmi2SetupExperiment");
    SYM(enter_init, "fmi2EnterInitializationMode");
    SYM(exit_init, "fmi2ExitInitializationMode");
    SYM(terminate, "fmi2Terminate");
    SYM(free_instance, "fmi2FreeInstance");
    SYM(do_step, "fmi2DoStep");
    SYM(get_real, "fmi2GetReal");
    SYM(set_real, "fmi2SetReal");
    f->cb = (fmi2CallbackFunctions){log_message, calloc, free, NULL, NULL};
    f->c = f->instantiate(f->name, fmi2CoSimulation, f->guid, f->uri, &f->cb, 0, 0);
    if (!f->c) {
        say("%s status fmi2Instantiate NULL\n", f->name);
        f->failed = 1;
    }
    return 1;
}

/* Start values, initialization, the steps; returns after the last step or the first failure. */
static void run(Fmu *f)
{
    if (!f->c) return;
    char *sets = f->sets ? strdup(f->sets) : NULL;
    for (char *tok = sets ? strtok(sets, ",") : NULL; tok; tok = strtok(NULL, ",")) {
        char *eq = strchr(tok, '=');
        if (!eq) continue;
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(tok, NULL, 10);
        fmi2Real v = atof(eq + 1);
        if (!ok(f, f->set_real(f->c, &vr, 1, &v), "fmi2SetReal")) break;
    }
    free(sets);
    if (f->failed) return;
    if (!ok(f, f->setup(f->c, 0, 0.0, 0.0, 1, f->stop), "fmi2SetupExperiment")) return;
    if (!ok(f, f->enter_init(f->c), "fmi2EnterInitializationMode")) return;
    if (!ok(f, f->exit_init(f->c), "fmi2ExitInitializationMode")) return;
    fmi2Real value;
    if (!ok(f, f->get_real(f->c, &f->out_vr, 1, &value), "fmi2GetReal")) return;
    say("%s %.17g %.17g\n", f->name, 0.0, value);
    const long n_steps = (long)(f->stop / f->step + 0.5);
    for (long n = 0; n < n_steps; n++) {
        if (!ok(f, f->do_step(f->c, n * f->step, f->step, 1), "fmi2DoStep")) return;
        if (!ok(f, f->get_real(f->c, &f->out_vr, 1, &value), "fmi2GetReal")) return;
        say("%s %.17g %.17g\n", f->name, (n + 1) * f->step, value);
    }
}

static void finish(Fmu *f)
{
    if (f->c) {
        fmi2Status s = f->terminate(f->c); /* also after a failure: allowed in the error state */
        if (!f->failed) ok(f, s, "fmi2Terminate");
        f->free_instance(f->c);
        f->c = NULL;
    }
    if (f->lib && dlclose(f->lib) != 0) {
        fprintf(stderr, "dlclose %s: %s\n", f->binary, dlerror());
        f->failed = 1;
    }
    f->lib = NULL;
    say("%s done\n", f->name);
}

static void *thread_main(void *arg)
{
    run((Fmu *)arg);
    return NULL;
}

static int parse(Fmu *f, char *spec, int i, double stop, double step)
{
    memset(f, 0, sizeof *f);
    snprintf(f->name, sizeof f->name, "fmu%d", i);
    f->stop = stop;
    f->step = step;
    char *fields[5] = {0};
    int n = 0;
    for (char *p = spec; n < 5; n++) {
        fields[n] = p;
        char *bar = strchr(p, '|');
        if (!bar) {
            n++;
            break;
        }
        *bar = '\0';
        p = bar + 1;
    }
    if (n < 4) return 0;
    f->binary = fields[0];
    f->uri = fields[1];
    f->guid = fields[2];
    f->out_vr = (fmi2ValueReference)strtoul(fields[3], NULL, 10);
    f->sets = n > 4 ? fields[4] : NULL;
    return 1;
}

int main(int argc, char **argv)
{
    int threads = 0, a = 1;
    if (a < argc && strcmp(argv[a], "--threads") == 0) {
        threads = 1;
        a++;
    }
    if (argc - a < 3) {
        fprintf(stderr, "usage: %s [--threads] STOP STEP BINARY|URI|GUID|OUT_VR[|VR=VALUE,...]...\n", argv[0]);
        return 2;
    }
    const double stop = atof(argv[a]), step = atof(argv[a + 1]);
    a += 2;
    const int n = argc - a;
    if (!(stop > 0.0) || !(step > 0.0)) {
        fprintf(stderr, "STOP and STEP must be > 0\n");
        return 2;
    }
    Fmu *fmus = calloc((size_t)n, sizeof *fmus);
    for (int i = 0; i < n; i++) {
        if (!parse(&fmus[i], argv[a + i], i, stop, step)) {
            fprintf(stderr, "FMU %d is not BINARY|URI|GUID|OUT_VR[|SETS]\n", i);
            return 2;
        }
    }
    int failed = 0;
    if (!threads) {
        for (int i = 0; i < n; i++) {
            if (!load(&fmus[i])) return 3;
            run(&fmus[i]);
            finish(&fmus[i]);
            failed |= fmus[i].failed;
        }
    } else {
        pthread_t *tid = calloc((size_t)n, sizeof *tid);
        for (int i = 0; i < n; i++)
            if (!load(&fmus[i])) return 3;
        for (int i = 0; i < n; i++) pthread_create(&tid[i], NULL, thread_main, &fmus[i]);
        for (int i = 0; i < n; i++) pthread_join(tid[i], NULL);
        for (int i = 0; i < n; i++) {
            finish(&fmus[i]);
            failed |= fmus[i].failed;
        }
        free(tid);
    }
    free(fmus);
    return failed ? 1 : 0;
}
