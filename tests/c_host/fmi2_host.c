/*
 * A minimal FMI 2.0 co-simulation host in C, for tests/test_interop.py.
 *
 * It is deliberately not a Python program and is not linked against libpython: it shows that
 * a patched pythonfmu binary loads by itself (build_fmu/native.py).
 *
 * usage: fmi2_host BINARY RESOURCES_URI GUID STOP STEP VR [VR=VALUE ...]
 *
 *   BINARY         binaries/linux64/<modelIdentifier>.so of an unpacked FMU
 *   RESOURCES_URI  file:///.../resources of the same FMU
 *   GUID           the guid attribute of its modelDescription.xml
 *   STOP, STEP     stop time and communication step [s]; steps are t = n * STEP
 *   VR             value reference of the Real variable to print
 *   VR=VALUE       Real start values set before initialization (e.g. rotor speeds)
 *
 * Call order: dlopen, fmi2Instantiate, fmi2SetReal (start values), fmi2SetupExperiment,
 * fmi2EnterInitializationMode, fmi2ExitInitializationMode, then fmi2DoStep / fmi2GetReal
 * up to STOP, fmi2Terminate, fmi2FreeInstance. It prints "t value" after initialization and
 * after every step, then "done", and leaves with _exit so that the binary's exit handlers
 * (PITFALLS, pythonfmu 9) cannot change the exit status. Exit status: 0 success, 2 usage,
 * 3 dlopen/dlsym failed, 4 an FMI call failed.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* The few FMI 2.0 types this host needs (fmi2TypesPlatform.h, fmi2FunctionTypes.h). */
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

typedef fmi2Component (*fmi2InstantiateTYPE)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                             const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*fmi2SetupExperimentTYPE)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean,
                                              fmi2Real);
typedef fmi2Status (*fmi2ComponentTYPE)(fmi2Component);
typedef void (*fmi2FreeInstanceTYPE)(fmi2Component);
typedef fmi2Status (*fmi2DoStepTYPE)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*fmi2GetRealTYPE)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);
typedef fmi2Status (*fmi2SetRealTYPE)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Real[]);

static void log_message(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    va_list args;
    (void)env;
    fprintf(stderr, "[%s] status %d %s: ", instance ? instance : "?", (int)status, category ? category : "");
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static void leave(int code)
{
    fflush(stdout);
    fflush(stderr);
    _exit(code);
}

static void *symbol(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "dlsym %s: %s\n", name, dlerror());
        leave(3);
    }
    return f;
}

static void check(fmi2Status status, const char *call, double t)
{
    if (status > fmi2Warning) {
        fprintf(stderr, "%s returned status %d at t = %g s\n", call, (int)status, t);
        leave(4);
    }
}

int main(int argc, char **argv)
{
    if (argc < 7) {
        fprintf(stderr, "usage: %s BINARY RESOURCES_URI GUID STOP STEP VR [VR=VALUE ...]\n", argv[0]);
        return 2;
    }
    const char *binary = argv[1], *resources = argv[2], *guid = argv[3];
    const double stop = atof(argv[4]), step = atof(argv[5]);
    const fmi2ValueReference out_vr = (fmi2ValueReference)strtoul(argv[6], NULL, 10);
    if (!(step > 0.0) || !(stop > 0.0)) {
        fprintf(stderr, "STOP and STEP must be > 0\n");
        return 2;
    }

    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        leave(3);
    }
    fmi2InstantiateTYPE instantiate = (fmi2InstantiateTYPE)symbol(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE setup = (fmi2SetupExperimentTYPE)symbol(lib, "fmi2SetupExperiment");
    fmi2ComponentTYPE enter_init = (fmi2ComponentTYPE)symbol(lib, "fmi2EnterInitializationMode");
    fmi2ComponentTYPE exit_init = (fmi2ComponentTYPE)symbol(lib, "fmi2ExitInitializationMode");
    fmi2ComponentTYPE terminate = (fmi2ComponentTYPE)symbol(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE free_instance = (fmi2FreeInstanceTYPE)symbol(lib, "fmi2FreeInstance");
    fmi2DoStepTYPE do_step = (fmi2DoStepTYPE)symbol(lib, "fmi2DoStep");
    fmi2GetRealTYPE get_real = (fmi2GetRealTYPE)symbol(lib, "fmi2GetReal");
    fmi2SetRealTYPE set_real = (fmi2SetRealTYPE)symbol(lib, "fmi2SetReal");

    fmi2CallbackFunctions callbacks = {log_message, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("c_host", fmi2CoSimulation, guid, resources, &callbacks, 0, 1);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate returned NULL\n");
        leave(4);
    }
    for (int i = 7; i < argc; i++) {
        char *eq = strchr(argv[i], '=');
        if (!eq) {
            fprintf(stderr, "start value %s is not VR=VALUE\n", argv[i]);
            leave(2);
        }
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
        fmi2Real value = atof(eq + 1);
        check(set_real(c, &vr, 1, &value), "fmi2SetReal", 0.0);
    }
    check(setup(c, 0, 0.0, 0.0, 1, stop), "fmi2SetupExperiment", 0.0);
    check(enter_init(c), "fmi2EnterInitializationMode", 0.0);
    check(exit_init(c), "fmi2ExitInitializationMode", 0.0);

    fmi2Real value;
    check(get_real(c, &out_vr, 1, &value), "fmi2GetReal", 0.0);
    printf("%.17g %.17g\n", 0.0, value);
    const long n_steps = (long)(stop / step + 0.5);
    for (long n = 0; n < n_steps; n++) {
        const double t = n * step;
        check(do_step(c, t, step, 1), "fmi2DoStep", t);
        check(get_real(c, &out_vr, 1, &value), "fmi2GetReal", t + step);
        printf("%.17g %.17g\n", (n + 1) * step, value);
    }
    check(terminate(c), "fmi2Terminate", stop);
    free_instance(c);
    printf("done\n");
    leave(0);
    return 0;
}
