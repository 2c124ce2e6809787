/*
 * cosim_fmi2.c: an FMI 2.0 co-simulation library that runs pythonfmu slaves.
 *
 * Written for quadcopter-cosim; it serves any FMU laid out the way pythonfmu 0.7's builder lays
 * it out: resources/slavemodule.txt names the slave module, resources/<module>.py defines the
 * class on a line "class X(Fmi2Slave):", and the class is a pythonfmu Fmi2Slave (its methods
 * setup_experiment, enter/exit_initialization_mode, do_step, terminate, get_/set_<type>, and
 * its list log_queue of LogMsg objects with status, category and msg).
 *
 * What it guarantees, against the FMI 2.0.4 standard (sections 2.1 and 4.2):
 *
 * - State machine. Every call checks the instance's state (instantiated, initialization mode,
 *   step complete, step failed, terminated, error, fatal) and answers a call in the wrong state
 *   with fmi2Error and a message; nothing reaches the slave then.
 * - Statuses. A Python exception in a slave method is fmi2Error (the exception's type and text
 *   are logged; the instance enters the error state, from which fmi2Terminate, fmi2Reset,
 *   fmi2FreeInstance and the getters are allowed). do_step returning False is fmi2Discard.
 *   fmi2Fatal only when the interpreter or the slave is broken (MemoryError, SystemError, a
 *   slave that cannot be created again in fmi2Reset).
 * - Interpreter. A host that has a Python interpreter (fmpy, libcosimpy) keeps it if it is of the
 *   Python version this library was compiled for (checked first through Py_GetVersion, which
 *   resolves to the host's libpython; of another version, every fmi2Instantiate returns NULL
 *   with a message naming both versions, and nothing else of that interpreter is used): the
 *   library only takes the GIL per call (PyGILState_Ensure) and releases it before returning, from
 *   whichever thread calls. A host without one (fmusim, C and C++ tools) gets one started at the
 *   first fmi2Instantiate, without signal handlers, configured from the build's Python (the
 *   executable recorded at compile time, so a virtual environment's packages are found) unless
 *   PYTHONHOME is set. Compiled with COSIM_STANDALONE (the library of a standalone FMU, which
 *   carries libpython beside the library and its standard library under pythonX.Y/), it starts
 *   that runtime instead, isolated from the machine: PyConfig with home set, the module search
 *   path exactly the carried zip and extension folder, no site module, no environment variables,
 *   no user site, UTF-8 mode; later standalone FMUs in the process share it (one libpython by
 *   its soname) and add their own runtime folder to sys.path. That interpreter is never finalized: Py_FinalizeEx with extension modules
 *   loaded (numpy, scipy) corrupts the heap (docs/pitfalls.md, pythonfmu 11), and finalizing an
 *   interpreter makes every later instantiation in the process fail. Instead libpython is pinned
 *   (RTLD_NODELETE) so that dlclose of this library leaves the running interpreter intact and
 *   a later dlopen, of this FMU or another, reuses it; the process exits with it alive, as a
 *   Python program that calls os._exit does, and the C runtime's exit runs normally.
 * - Logging. Messages of status Warning and above always reach the host's logger callback, with
 *   the instance name and a category (the slave's, else logStatus<Status>); messages of status
 *   OK only with loggingOn or fmi2SetDebugLogging (filtered by the categories it names). The
 *   message is passed through the format argument with every '%' doubled.
 * - Values. A slave that offers the buffer protocol below is read and written without a Python
 *   object per value and without taking the GIL when its buffers are current; any other slave
 *   is called the way pythonfmu calls it (lists of value references and values).
 *
 * Buffer protocol (optional, version 1). The slave has a method fmi2_buffers() returning a
 * tuple (reals, ints, flags, kinds) of objects that support the buffer protocol:
 *   reals  writable, format 'd', one C double per value reference (Real values);
 *   ints   writable, format 'i', one C int per value reference (Integer and Boolean values);
 *   flags  writable, format 'i', two C ints: flags[0] is set to 1 by this library after it wrote
 *          an input into reals or ints; flags[1] is set by the slave when its buffers no longer
 *          hold its current outputs; while either is nonzero, a get first calls the slave's
 *          fmi2_sync(), which must take the inputs, bring every value up to date and clear both;
 *   kinds  format 'B', one byte per value reference: low nibble 1 Real, 2 Integer, 3 Boolean,
 *          4 String (0: no variable); bit 0x10: a set may write the buffer directly (inputs);
 *          other sets (parameters) go through the slave's set_<type> method, which must keep
 *          the buffers current.
 * The four buffers stay exported for the instance's life (fmi2Reset asks again). Strings always
 * go through get_string/set_string.
 * Copies between the buffers and the slave's attributes (optional): a slave with a method
 * fmi2_io_plans() returning (attributes, pull_names, pull_codes, push_names, push_codes,
 * all_names, all_codes, eager) leaves them to this library, which it asks right after
 * fmi2_buffers(): attributes the dict of its attributes, each *_names a tuple of str and each
 * *_codes bytes of one (value reference, kind) pair of native ints per name. The library then
 * stores the inputs it wrote into attributes (pull_*; Real as float, Integer as int, Boolean as
 * bool) before the slave's do_step or fmi2_sync, clearing flags[0] and, unless eager (no output
 * depends on an input), setting attributes["_dirty"]; and it writes the outputs back (push_*,
 * or all_* while attributes["_push_all"] is true, which it then clears; Integer and Boolean as C
 * ints, an error beyond one) after fmi2_sync and after the do_step of an eager slave, clearing
 * flags[1]. The slave's own do_step and fmi2_sync then copy nothing.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* ---- FMI 2.0 types, as the standard's headers define them ------------------------------------ */

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define fmi2True 1
#define fmi2False 0

#define EXPORT __attribute__((visibility("default")))

/* Version of this library's protocol with its slaves; hosts may look the symbol up to tell it apart. */
#define COSIM_BRIDGE_VERSION 1
EXPORT const int cosim_fmi2_bridge_version = COSIM_BRIDGE_VERSION;

#ifndef COSIM_BUILD_EXECUTABLE
#define COSIM_BUILD_EXECUTABLE ""
#endif
#ifndef COSIM_LIBPYTHON
#define COSIM_LIBPYTHON ""
#endif

/* ---- the instance -------------------------------------------------------------------------- */

enum State {
    S_INSTANTIATED = 1 << 0,
    S_INIT = 1 << 1,
    S_STEP_COMPLETE = 1 << 2,
    S_STEP_FAILED = 1 << 3,
    S_TERMINATED = 1 << 4,
    S_ERROR = 1 << 5,
    S_FATAL = 1 << 6,
};

static const char *state_name(int s)
{
    switch (s) {
    case S_INSTANTIATED: return "instantiated";
    case S_INIT: return "initialization mode";
    case S_STEP_COMPLETE: return "step complete";
    case S_STEP_FAILED: return "step failed";
    case S_TERMINATED: return "terminated";
    case S_ERROR: return "error";
    case S_FATAL: return "fatal";
    }
    return "unknown";
}

/* Which states allow which calls (FMI 2.0.4, section 4.2.4). */
#define ALLOW_SET_PARAM (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE)
#define ALLOW_GET (S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)
#define ALLOW_TERMINATE (S_STEP_COMPLETE | S_STEP_FAILED | S_ERROR)
#define ALLOW_RESET (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)

enum Kind { K_NONE = 0, K_REAL = 1, K_INTEGER = 2, K_BOOLEAN = 3, K_STRING = 4, K_DIRECT = 0x10 };

#define N_CATEGORIES 16

typedef struct {
    char *name;
    char *resources; /* a file system path */
    fmi2CallbackFunctions cb;
    int visible;
    int state;
    int logging_on;
    int n_categories; /* 0: every category when logging is on */
    char *categories[N_CATEGORIES];
    double time; /* the end of the last successful step */
    int terminate_requested;

    PyObject *cls;
    PyObject *slave;
    PyObject *log_queue;
    PyObject *m_do_step;
    PyObject *m_sync;
    PyObject *held_strings; /* keeps fmi2GetString's answers alive until the next call */

    int fast;
    Py_buffer b_real, b_int, b_flags, b_kinds;
    double *reals;
    int *ints;
    int *flags;
    const unsigned char *kinds;
    size_t n_vr;

    int io; /* the copies are this library's (fmi2_io_plans) */
    int io_eager;
    PyObject *io_attrs;
    PyObject *io_names[3]; /* pull, push (outputs), push (every value) */
    const int *io_pairs[3];
    Py_ssize_t io_n[3];
    PyObject *io_codes[3];
    PyObject *io_key_all, *io_key_dirty; /* "_push_all", "_dirty" */
} Instance;

/* ---- logging ----------------------------------------------------------------------------- */

static const char *status_category(fmi2Status s)
{
    switch (s) {
    case fmi2OK: return "logAll";
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    case fmi2Pending: return "logStatusPending";
    }
    return "logAll";
}

static int category_enabled(Instance *c, const char *category)
{
    if (!c->logging_on) return 0;
    if (c->n_categories == 0) return 1;
    for (int i = 0; i < c->n_categories; i++) {
        if (strcmp(c->categories[i], "logAll") == 0 || strcmp(c->categories[i], category) == 0) return 1;
    }
    return 0;
}

/* Send one message to the host: the text goes in the format argument, so '%' is doubled. */
static void emit(Instance *c, fmi2Status status, const char *category, const char *text)
{
    if (c == NULL || c->cb.logger == NULL) return;
    if (category == NULL || category[0] == '\0') category = status_category(status);
    if (status < fmi2Warning && !category_enabled(c, category)) return;
    size_t n = 0;
    for (const char *p = text; *p; p++) n += (*p == '%') ? 2 : 1;
    char stackbuf[1024];
    char *buf = n < sizeof stackbuf ? stackbuf : malloc(n + 1);
    if (buf == NULL) return;
    char *q = buf;
    for (const char *p = text; *p; p++) {
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, buf);
    if (buf != stackbuf) free(buf);
}

static void emitf(Instance *c, fmi2Status status, const char *category, const char *fmt, ...)
{
    char text[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    emit(c, status, category, text);
}

/* Forward and clear the slave's log queue (GIL held). Returns the highest status seen. */
static int drain_log(Instance *c)
{
    int worst = -1;
    if (c->log_queue == NULL || !PyList_Check(c->log_queue)) return worst;
    Py_ssize_t n = PyList_GET_SIZE(c->log_queue);
    if (n == 0) return worst;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *m = PyList_GET_ITEM(c->log_queue, i);
        PyObject *status = PyObject_GetAttrString(m, "status");
        PyObject *category = PyObject_GetAttrString(m, "category");
        PyObject *msg = PyObject_GetAttrString(m, "msg");
        long s = status ? PyLong_AsLong(status) : (long)fmi2OK;
        if (s < fmi2OK || s > fmi2Pending) s = fmi2OK;
        const char *cat = (category && PyUnicode_Check(category)) ? PyUnicode_AsUTF8(category) : NULL;
        PyObject *text = msg ? PyObject_Str(msg) : NULL;
        const char *t = text ? PyUnicode_AsUTF8(text) : NULL;
        if (PyErr_Occurred()) PyErr_Clear();
        if (t != NULL) emit(c, (fmi2Status)s, cat, t);
        if (s > worst) worst = (int)s;
        Py_XDECREF(status);
        Py_XDECREF(category);
        Py_XDECREF(msg);
        Py_XDECREF(text);
    }
    PyList_SetSlice(c->log_queue, 0, n, NULL);
    return worst;
}

/* ---- the interpreter ----------------------------------------------------------------------- */

static int mark_bridge(void);

static pthread_once_t python_once = PTHREAD_ONCE_INIT;
static int python_ready;
static char python_problem[512];

static int file_exists(const char *path)
{
    struct stat st;
    return path[0] != '\0' && stat(path, &st) == 0;
}

/* The running interpreter's version, "X.Y...", from the host's libpython (the first definition
 * of Py_GetVersion in the process): a host of another minor version has another ABI. */
static int host_version_matches(void)
{
    const char *running = Py_GetVersion();
    int major = 0, minor = 0;
    if (running == NULL || sscanf(running, "%d.%d", &major, &minor) != 2) running = "unknown";
    if (major == PY_MAJOR_VERSION && minor == PY_MINOR_VERSION) return 1;
    char shown[32];
    snprintf(shown, sizeof shown, "%.*s", (int)strcspn(running, " "), running);
    snprintf(python_problem, sizeof python_problem,
             "this FMU's Python code runs on Python %d.%d (it was built with Python %s), but the host process "
             "runs Python %s, whose interpreter it cannot use: run the FMU in a host with Python %d.%d, or in "
             "a host that is not a Python program (a standalone FMU carries its own runtime), or rebuild it "
             "with the host's Python",
             PY_MAJOR_VERSION, PY_MINOR_VERSION, PY_VERSION, shown, PY_MAJOR_VERSION, PY_MINOR_VERSION);
    return 0;
}

#ifdef COSIM_STANDALONE
/* The runtime a standalone FMU carries beside this library: <folder of this library>/pythonX.Y/,
 * holding lib/pythonXY.zip (the standard-library modules) and lib/pythonX.Y/lib-dynload/ (the
 * extension modules); libpythonX.Y.so.1.0 is beside the library (its run path is $ORIGIN). */
static char runtime_home[PATH_MAX], runtime_zip[PATH_MAX], runtime_dynload[PATH_MAX];

static int find_runtime(void)
{
    Dl_info info;
    char self[PATH_MAX];
    if (!dladdr((const void *)&cosim_fmi2_bridge_version, &info) || info.dli_fname == NULL ||
        realpath(info.dli_fname, self) == NULL) {
        snprintf(python_problem, sizeof python_problem, "cannot find this FMU's binary to find its Python runtime");
        return -1;
    }
    char *slash = strrchr(self, '/');
    if (slash != NULL) *slash = '\0';
    snprintf(runtime_home, sizeof runtime_home, "%.3900s/python%d.%d", self, PY_MAJOR_VERSION, PY_MINOR_VERSION);
    snprintf(runtime_zip, sizeof runtime_zip, "%.3950s/lib/python%d%d.zip", runtime_home, PY_MAJOR_VERSION, PY_MINOR_VERSION);
    snprintf(runtime_dynload, sizeof runtime_dynload, "%.3950s/lib/python%d.%d/lib-dynload", runtime_home, PY_MAJOR_VERSION,
             PY_MINOR_VERSION);
    if (!file_exists(runtime_zip) || !file_exists(runtime_dynload)) {
        snprintf(python_problem, sizeof python_problem, "this FMU's Python runtime is incomplete: %.200s or %.200s is missing",
                 runtime_zip, runtime_dynload);
        return -1;
    }
    return 0;
}

static PyStatus append_path(PyConfig *config, const char *path)
{
    wchar_t *w = Py_DecodeLocale(path, NULL);
    if (w == NULL) return PyStatus_Error("cannot decode a runtime path");
    PyStatus st = PyWideStringList_Append(&config->module_search_paths, w);
    PyMem_RawFree(w);
    return st;
}

/* Start the carried runtime isolated from the machine: no environment variables (PYTHONHOME,
 * PYTHONPATH, ...), no site module, no user site, no signal handlers, no bytecode written;
 * sys.path is exactly the runtime's zip and extension folder (the FMU's resources come later). */
static PyStatus start_runtime(void)
{
    PyPreConfig pre;
    PyPreConfig_InitIsolatedConfig(&pre);
    pre.utf8_mode = 1; /* an empty environment has the C locale: keep file names and text UTF-8 */
    PyStatus st = Py_PreInitialize(&pre);
    if (PyStatus_Exception(st)) return st;
    PyConfig config;
    PyConfig_InitIsolatedConfig(&config);
    config.install_signal_handlers = 0;
    config.site_import = 0;
    config.user_site_directory = 0;
    config.use_environment = 0;
    config.write_bytecode = 0;
    config.parse_argv = 0;
    config.pathconfig_warnings = 0;
    st = PyConfig_SetBytesString(&config, &config.home, runtime_home);
    config.module_search_paths_set = 1;
    if (!PyStatus_Exception(st)) st = append_path(&config, runtime_zip);
    if (!PyStatus_Exception(st)) st = append_path(&config, runtime_dynload);
    if (!PyStatus_Exception(st)) st = Py_InitializeFromConfig(&config);
    PyConfig_Clear(&config);
    return st;
}

/* An interpreter that a standalone FMU's library started (GIL held): put this FMU's runtime
 * first on sys.path too, so that a later import does not depend on the folder of the FMU that
 * started it, which its host may have deleted. The host's own interpreter is left alone. */
static int share_runtime(void)
{
    PyObject *modules = PyImport_GetModuleDict(); /* borrowed */
    PyObject *mark = PyDict_GetItemString(modules, "_cosim_fmi2_bridge"); /* borrowed */
    if (mark == NULL || !PyObject_HasAttrString(mark, "runtime")) return 0;
    PyObject *sys_path = PySys_GetObject("path"); /* borrowed */
    if (sys_path == NULL) return -1;
    const char *paths[] = {runtime_dynload, runtime_zip};
    for (int i = 0; i < 2; i++) {
        PyObject *p = PyUnicode_DecodeFSDefault(paths[i]);
        if (p == NULL) return -1;
        int present = PySequence_Contains(sys_path, p);
        if (present == 0) present = PyList_Insert(sys_path, 0, p);
        Py_DECREF(p);
        if (present < 0) return -1;
    }
    return 0;
}
#endif

static void start_python(void)
{
#ifdef COSIM_STANDALONE
    if (find_runtime() != 0) return;
#endif
    if (Py_IsInitialized()) { /* the host's interpreter (fmpy, libcosimpy): use it as it is */
        python_ready = host_version_matches();
        return;
    }
    /* Pin libpython: an interpreter this library starts outlives the library (see the header). */
    if (COSIM_LIBPYTHON[0] != '\0') dlopen(COSIM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE);
    Dl_info info;
    if (dladdr((void *)&Py_InitializeFromConfig, &info) && info.dli_fname != NULL) {
        /* extension modules (math, numpy) link no libpython: its symbols must be global */
        dlopen(info.dli_fname, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE | RTLD_NOLOAD);
    }
#ifdef COSIM_STANDALONE
    PyStatus st = start_runtime();
#else
    PyConfig config;
    PyConfig_InitPythonConfig(&config);
    config.install_signal_handlers = 0; /* the host's SIGINT stays the host's */
    config.parse_argv = 0;
    PyStatus st = PyStatus_Ok();
    const char *home = getenv("PYTHONHOME");
    if ((home == NULL || home[0] == '\0') && file_exists(COSIM_BUILD_EXECUTABLE)) {
        /* the build's python: its prefix, and its virtual environment's site-packages */
        st = PyConfig_SetBytesString(&config, &config.program_name, COSIM_BUILD_EXECUTABLE);
    }
    if (!PyStatus_Exception(st)) st = Py_InitializeFromConfig(&config);
    PyConfig_Clear(&config);
#endif
    if (PyStatus_Exception(st)) {
        snprintf(python_problem, sizeof python_problem, "cannot start a Python interpreter: %s%s%s",
                 st.func ? st.func : "", st.func ? ": " : "", st.err_msg ? st.err_msg : "unknown error");
        return;
    }
#ifdef COSIM_STANDALONE
    /* mark the interpreter as a carried runtime, which later standalone FMUs share */
    if (mark_bridge() != 0 ||
        PyObject_SetAttrString(PyDict_GetItemString(PyImport_GetModuleDict(), "_cosim_fmi2_bridge"), "runtime",
                               Py_True) != 0) {
        PyErr_Clear();
        snprintf(python_problem, sizeof python_problem, "cannot mark the started Python runtime");
        PyEval_SaveThread();
        return;
    }
#endif
    PyEval_SaveThread(); /* release the GIL: every call takes it for itself, from any thread */
    python_ready = 1;
}

static int python_check(Instance *c, const char *name, const fmi2CallbackFunctions *cb)
{
    pthread_once(&python_once, start_python);
    if (python_ready) return 1;
    Instance tmp = {0};
    tmp.name = (char *)name;
    if (cb) tmp.cb = *cb;
    emit(c ? c : &tmp, fmi2Fatal, "logStatusFatal", python_problem);
    return 0;
}

/* ---- exceptions -------------------------------------------------------------------------- */

/* Log the pending Python exception (GIL held) and return the status it maps to. */
static fmi2Status exception_status(Instance *c, const char *call, int slave_logged_error)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    fmi2Status status = fmi2Error;
    if (type != NULL && (PyErr_GivenExceptionMatches(type, PyExc_MemoryError) ||
                         PyErr_GivenExceptionMatches(type, PyExc_SystemError))) {
        status = fmi2Fatal;
    }
    const char *tname = type ? ((PyTypeObject *)type)->tp_name : "exception";
    PyObject *text = value ? PyObject_Str(value) : NULL;
    const char *t = text ? PyUnicode_AsUTF8(text) : NULL;
    if (PyErr_Occurred()) PyErr_Clear();
    /* a slave that logged its own Error already said what is wrong: the exception is detail */
    const char *cat = (slave_logged_error && status == fmi2Error) ? "logDebug" : status_category(status);
    fmi2Status shown = (slave_logged_error && status == fmi2Error) ? fmi2OK : status;
    emitf(c, shown, cat, "%s: %s: %s", call, tname, t ? t : "(no message)");
    if (tb != NULL && c->logging_on) {
        PyObject *tbmod = PyImport_ImportModule("traceback");
        PyObject *lines = tbmod ? PyObject_CallMethod(tbmod, "format_exception", "OOO", type, value, tb) : NULL;
        PyObject *sep = lines ? PyUnicode_FromString("") : NULL;
        PyObject *joined = sep ? PyUnicode_Join(sep, lines) : NULL;
        const char *j = joined ? PyUnicode_AsUTF8(joined) : NULL;
        if (j) emit(c, fmi2OK, "logDebug", j);
        if (PyErr_Occurred()) PyErr_Clear();
        Py_XDECREF(joined);
        Py_XDECREF(sep);
        Py_XDECREF(lines);
        Py_XDECREF(tbmod);
    }
    Py_XDECREF(text);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    return status;
}

/* Forward the slave's messages while an exception is pending, keeping it pending. */
static int drain_log_keeping_error(Instance *c)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    int worst = drain_log(c);
    PyErr_Restore(type, value, tb);
    return worst;
}

/* After a failed slave call (GIL held): log, move to the error or fatal state. */
static fmi2Status fail_call(Instance *c, const char *call)
{
    int worst = drain_log_keeping_error(c);
    fmi2Status s = exception_status(c, call, worst >= fmi2Error);
    c->state = (s == fmi2Fatal) ? S_FATAL : S_ERROR;
    return s;
}

/* ---- the slave ----------------------------------------------------------------------------- */

static void release_buffers(Instance *c)
{
    if (!c->fast) return;
    PyBuffer_Release(&c->b_real);
    PyBuffer_Release(&c->b_int);
    PyBuffer_Release(&c->b_flags);
    PyBuffer_Release(&c->b_kinds);
    c->fast = 0;
    c->reals = NULL;
    c->ints = NULL;
    c->flags = NULL;
    c->kinds = NULL;
    c->n_vr = 0;
}

static int take_buffer(PyObject *obj, Py_buffer *view, const char *format, Py_ssize_t itemsize, int writable)
{
    int flags = PyBUF_FORMAT | PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) return -1;
    const char *f = view->format ? view->format : "B";
    if (f[0] == '@' || f[0] == '=') f++;
    if (view->itemsize != itemsize || strcmp(f, format) != 0) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "fmi2_buffers: a buffer has format '%s' (item size %zd), expected '%s'",
                     view->format ? view->format : "B", view->itemsize, format);
        return -1;
    }
    return 0;
}

/* What the slave's optional method `name` returns (GIL held): NULL with *absent set when the
 * slave has no such method, NULL with an exception set when the call failed. */
static PyObject *call_optional(Instance *c, const char *name, int *absent)
{
    PyObject *m = PyObject_GetAttrString(c->slave, name);
    *absent = m == NULL;
    if (m == NULL) {
        PyErr_Clear();
        return NULL;
    }
    PyObject *t = PyObject_CallNoArgs(m);
    Py_DECREF(m);
    return t;
}

/* ---- the copies between the buffers and the attributes (fmi2_io_plans) ------------------------- */

/* The (value reference, kind) pairs of a names/codes plan checked against the buffers; NULL with
 * an exception set. */
static const int *io_plan(Instance *c, PyObject *names, PyObject *codes, Py_ssize_t *n)
{
    if (!PyTuple_Check(names) || !PyBytes_Check(codes)) {
        PyErr_SetString(PyExc_TypeError, "fmi2_io_plans: names must be tuples and codes bytes");
        return NULL;
    }
    *n = PyTuple_GET_SIZE(names);
    if (PyBytes_GET_SIZE(codes) != *n * (Py_ssize_t)(2 * sizeof(int))) {
        PyErr_SetString(PyExc_ValueError, "fmi2_io_plans: codes must hold one (reference, kind) pair per name");
        return NULL;
    }
    const int *pairs = (const int *)PyBytes_AS_STRING(codes);
    for (Py_ssize_t i = 0; i < *n; i++) {
        int vr = pairs[2 * i], kind = pairs[2 * i + 1];
        if (vr < 0 || (size_t)vr >= c->n_vr || (kind != K_REAL && kind != K_INTEGER && kind != K_BOOLEAN) ||
            !PyUnicode_Check(PyTuple_GET_ITEM(names, i))) {
            PyErr_Format(PyExc_ValueError, "fmi2_io_plans: entry %zd (%d, %d) is not a value of the buffers", i, vr,
                         kind);
            return NULL;
        }
    }
    return pairs;
}

static void drop_io(Instance *c)
{
    c->io = 0;
    Py_CLEAR(c->io_attrs);
    Py_CLEAR(c->io_key_all);
    Py_CLEAR(c->io_key_dirty);
    for (int k = 0; k < 3; k++) {
        Py_CLEAR(c->io_names[k]);
        Py_CLEAR(c->io_codes[k]);
        c->io_pairs[k] = NULL;
        c->io_n[k] = 0;
    }
}

/* Take the slave's plans when it offers them (GIL held, buffers attached); -1 with an exception. */
static int take_io_plans(Instance *c)
{
    int absent;
    PyObject *t = call_optional(c, "fmi2_io_plans", &absent);
    if (t == NULL) return absent ? 0 : -1;
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 8 || !PyDict_Check(PyTuple_GET_ITEM(t, 0))) {
        Py_DECREF(t);
        PyErr_SetString(PyExc_TypeError, "fmi2_io_plans() must return (attributes, 3 x (names, codes), eager)");
        return -1;
    }
    c->io_attrs = Py_NewRef(PyTuple_GET_ITEM(t, 0));
    for (int k = 0; k < 3; k++) {
        c->io_names[k] = Py_NewRef(PyTuple_GET_ITEM(t, 1 + 2 * k));
        c->io_codes[k] = Py_NewRef(PyTuple_GET_ITEM(t, 2 + 2 * k));
        c->io_pairs[k] = io_plan(c, c->io_names[k], c->io_codes[k], &c->io_n[k]);
        if (c->io_pairs[k] == NULL) {
            Py_DECREF(t);
            drop_io(c);
            return -1;
        }
    }
    c->io_eager = PyObject_IsTrue(PyTuple_GET_ITEM(t, 7)) > 0;
    Py_DECREF(t);
    c->io_key_all = PyUnicode_InternFromString("_push_all");
    c->io_key_dirty = PyUnicode_InternFromString("_dirty");
    if (c->io_key_all == NULL || c->io_key_dirty == NULL) {
        drop_io(c);
        return -1;
    }
    c->io = 1;
    return 0;
}

/* The inputs the library wrote into the attributes (GIL held); 0 or -1 (exception set). */
static int io_pull(Instance *c)
{
    const int *pairs = c->io_pairs[0];
    for (Py_ssize_t k = 0; k < c->io_n[0]; k++) {
        int vr = pairs[2 * k], kind = pairs[2 * k + 1];
        PyObject *v = kind == K_REAL      ? PyFloat_FromDouble(c->reals[vr])
                      : kind == K_INTEGER ? PyLong_FromLong(c->ints[vr])
                                          : PyBool_FromLong(c->ints[vr] != 0);
        int rc = v ? PyDict_SetItem(c->io_attrs, PyTuple_GET_ITEM(c->io_names[0], k), v) : -1;
        Py_XDECREF(v);
        if (rc != 0) return -1;
    }
    c->flags[0] = 0;
    if (!c->io_eager && PyDict_SetItem(c->io_attrs, c->io_key_dirty, Py_True) != 0) return -1;
    return 0;
}

/* The outputs (every value while _push_all) from the attributes into the buffers (GIL held). */
static int io_push(Instance *c)
{
    PyObject *all = PyDict_GetItemWithError(c->io_attrs, c->io_key_all); /* borrowed */
    if (all == NULL && PyErr_Occurred()) return -1;
    int k = all != NULL && PyObject_IsTrue(all) > 0 ? 2 : 1;
    const int *pairs = c->io_pairs[k];
    for (Py_ssize_t i = 0; i < c->io_n[k]; i++) {
        int vr = pairs[2 * i], kind = pairs[2 * i + 1];
        PyObject *name = PyTuple_GET_ITEM(c->io_names[k], i);
        PyObject *v = PyDict_GetItemWithError(c->io_attrs, name); /* borrowed */
        if (v == NULL) {
            if (!PyErr_Occurred()) PyErr_SetObject(PyExc_KeyError, name);
            return -1;
        }
        if (kind == K_REAL) {
            double x = PyFloat_CheckExact(v) ? PyFloat_AS_DOUBLE(v) : PyFloat_AsDouble(v);
            if (x == -1.0 && PyErr_Occurred()) return -1;
            c->reals[vr] = x;
        } else {
            long x = PyLong_AsLong(v);
            if (x == -1 && PyErr_Occurred()) return -1;
            if (x < INT_MIN || x > INT_MAX) {
                PyErr_Format(PyExc_OverflowError, "%R = %ld does not fit a C int", name, x);
                return -1;
            }
            c->ints[vr] = (int)x;
        }
    }
    if (k == 2 && PyDict_SetItem(c->io_attrs, c->io_key_all, Py_False) != 0) return -1;
    c->flags[1] = 0;
    return 0;
}

/* Ask the slave for its buffers (GIL held); 0 when it has none, -1 on error (exception set). */
static int attach_buffers(Instance *c)
{
    int absent;
    PyObject *t = call_optional(c, "fmi2_buffers", &absent);
    if (t == NULL) return absent ? 0 : -1;
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 4) {
        Py_DECREF(t);
        PyErr_SetString(PyExc_TypeError, "fmi2_buffers() must return (reals, ints, flags, kinds)");
        return -1;
    }
    int ok = take_buffer(PyTuple_GET_ITEM(t, 0), &c->b_real, "d", sizeof(double), 1) == 0;
    if (ok && take_buffer(PyTuple_GET_ITEM(t, 1), &c->b_int, "i", sizeof(int), 1) != 0) {
        PyBuffer_Release(&c->b_real);
        ok = 0;
    }
    if (ok && take_buffer(PyTuple_GET_ITEM(t, 2), &c->b_flags, "i", sizeof(int), 1) != 0) {
        PyBuffer_Release(&c->b_real);
        PyBuffer_Release(&c->b_int);
        ok = 0;
    }
    if (ok && take_buffer(PyTuple_GET_ITEM(t, 3), &c->b_kinds, "B", 1, 0) != 0) {
        PyBuffer_Release(&c->b_real);
        PyBuffer_Release(&c->b_int);
        PyBuffer_Release(&c->b_flags);
        ok = 0;
    }
    Py_DECREF(t);
    if (!ok) return -1;
    size_t n = (size_t)c->b_kinds.len;
    if ((size_t)(c->b_real.len / 8) < n || (size_t)(c->b_int.len / 4) < n || c->b_flags.len < 2 * 4) {
        c->fast = 1;
        release_buffers(c);
        PyErr_SetString(PyExc_ValueError, "fmi2_buffers: reals and ints need one item per kind, flags two");
        return -1;
    }
    c->m_sync = PyObject_GetAttrString(c->slave, "fmi2_sync");
    if (c->m_sync == NULL) {
        c->fast = 1;
        release_buffers(c);
        return -1;
    }
    c->reals = c->b_real.buf;
    c->ints = c->b_int.buf;
    c->flags = c->b_flags.buf;
    c->kinds = c->b_kinds.buf;
    c->n_vr = n;
    c->fast = 1;
    return 1;
}

static void drop_slave(Instance *c)
{
    drop_io(c);
    release_buffers(c);
    Py_CLEAR(c->m_sync);
    Py_CLEAR(c->m_do_step);
    Py_CLEAR(c->log_queue);
    Py_CLEAR(c->held_strings);
    Py_CLEAR(c->slave);
}

/* Create the slave object from the class (GIL held); -1 with an exception set on failure. */
static int make_slave(Instance *c)
{
    PyObject *kwargs = Py_BuildValue("{s:s,s:s,s:O}", "instance_name", c->name, "resources", c->resources,
                                     "visible", c->visible ? Py_True : Py_False);
    if (kwargs == NULL) return -1;
    PyObject *args = PyTuple_New(0);
    c->slave = args ? PyObject_Call(c->cls, args, kwargs) : NULL;
    Py_XDECREF(args);
    Py_DECREF(kwargs);
    if (c->slave == NULL) return -1;
    c->log_queue = PyObject_GetAttrString(c->slave, "log_queue");
    if (c->log_queue == NULL) PyErr_Clear();
    c->m_do_step = PyObject_GetAttrString(c->slave, "do_step");
    if (c->m_do_step == NULL) return -1;
    int attached = attach_buffers(c);
    if (attached < 0) return -1;
    if (attached > 0 && take_io_plans(c) < 0) return -1;
    return 0;
}

/* The class named by "class X(Fmi2Slave):" in resources/<module>.py (pythonfmu's rule). */
static int find_class_name(const char *path, char *out, size_t size)
{
    FILE *f = fopen(path, "r");
    if (f == NULL) return -1;
    char line[4096];
    int found = -1;
    while (found < 0 && fgets(line, sizeof line, f)) {
        if (strncmp(line, "class ", 6) != 0) continue;
        const char *p = line + 6;
        size_t n = 0;
        while ((p[n] >= 'A' && p[n] <= 'Z') || (p[n] >= 'a' && p[n] <= 'z') || (p[n] >= '0' && p[n] <= '9') ||
               p[n] == '_')
            n++;
        if (n == 0 || n >= size) continue;
        const char *q = p + n;
        while (*q == ' ' || *q == '\t') q++;
        if (*q++ != '(') continue;
        while (*q == ' ' || *q == '\t') q++;
        if (strncmp(q, "Fmi2Slave", 9) != 0) continue;
        q += 9;
        while (*q == ' ' || *q == '\t') q++;
        if (*q++ != ')') continue;
        while (*q == ' ' || *q == '\t') q++;
        if (*q != ':') continue;
        memcpy(out, p, n);
        out[n] = '\0';
        found = 0;
    }
    fclose(f);
    return found;
}

/* file:///a%20b/resources -> /a b/resources (RFC 8089 forms file:/p, file:///p, file://host/p). */
static char *uri_to_path(const char *uri)
{
    const char *p = uri;
    if (strncmp(p, "file:", 5) == 0) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            if (*p != '/') { /* authority: localhost or a host name */
                const char *slash = strchr(p, '/');
                p = slash ? slash : p + strlen(p);
            }
        }
    }
    char *out = malloc(strlen(p) + 1);
    if (out == NULL) return NULL;
    char *q = out;
    while (*p) {
        if (p[0] == '%' && p[1] && p[2]) {
            char hex[3] = {p[1], p[2], 0};
            char *end;
            long v = strtol(hex, &end, 16);
            if (*end == '\0') {
                *q++ = (char)v;
                p += 3;
                continue;
            }
        }
        *q++ = *p++;
    }
    *q = '\0';
    size_t n = strlen(out);
    while (n > 1 && out[n - 1] == '/') out[--n] = '\0';
    return out;
}

static char *dupstr(const char *s)
{
    size_t n = strlen(s) + 1;
    char *d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

/* sys.modules["_cosim_fmi2_bridge"]: tells slaves which library runs them (no pythonfmu workarounds). */
static int mark_bridge(void)
{
    PyObject *modules = PyImport_GetModuleDict(); /* borrowed */
    if (PyDict_GetItemString(modules, "_cosim_fmi2_bridge") != NULL) return 0;
    PyObject *m = PyModule_New("_cosim_fmi2_bridge");
    if (m == NULL) return -1;
    int rc = PyModule_AddIntConstant(m, "version", COSIM_BRIDGE_VERSION);
    if (rc == 0) rc = PyDict_SetItemString(modules, "_cosim_fmi2_bridge", m);
    Py_DECREF(m);
    return rc;
}

/* Import the slave module and find its class (GIL held); messages go to the host's logger. */
static int load_class(Instance *c)
{
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/slavemodule.txt", c->resources);
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        emitf(c, fmi2Fatal, NULL, "fmi2Instantiate: cannot read %s (is this a pythonfmu FMU?)", path);
        return -1;
    }
    char module[256] = "";
    if (fgets(module, sizeof module, f) == NULL) module[0] = '\0';
    fclose(f);
    module[strcspn(module, "\r\n \t")] = '\0';
    if (module[0] == '\0') {
        emitf(c, fmi2Fatal, NULL, "fmi2Instantiate: %s names no module", path);
        return -1;
    }
    if (mark_bridge() != 0) return -1;
#ifdef COSIM_STANDALONE
    if (share_runtime() != 0) return -1;
#endif
    PyObject *sys_path = PySys_GetObject("path"); /* borrowed */
    PyObject *res = PyUnicode_DecodeFSDefault(c->resources);
    if (sys_path == NULL || res == NULL) {
        Py_XDECREF(res);
        return -1;
    }
    int present = PySequence_Contains(sys_path, res);
    if (present == 0) PyList_Insert(sys_path, 0, res);
    Py_DECREF(res);
    PyObject *mod = PyImport_ImportModule(module);
    if (mod == NULL) {
        exception_status(c, "fmi2Instantiate: import of the slave module", 0);
        emitf(c, fmi2Fatal, NULL, "fmi2Instantiate: cannot import %s from %s", module, c->resources);
        return -1;
    }
    char cls_name[256];
    snprintf(path, sizeof path, "%s/%s.py", c->resources, module);
    if (find_class_name(path, cls_name, sizeof cls_name) != 0) {
        Py_DECREF(mod);
        emitf(c, fmi2Fatal, NULL, "fmi2Instantiate: %s has no line 'class X(Fmi2Slave):'", path);
        return -1;
    }
    c->cls = PyObject_GetAttrString(mod, cls_name);
    Py_DECREF(mod);
    if (c->cls == NULL) {
        exception_status(c, "fmi2Instantiate", 0);
        return -1;
    }
    return 0;
}

static void free_instance(Instance *c)
{
    if (c == NULL) return;
    for (int i = 0; i < c->n_categories; i++) free(c->categories[i]);
    free(c->name);
    free(c->resources);
    free(c);
}

/* ---- call guards ------------------------------------------------------------------------- */

static int allowed(Instance *c, int states, const char *call)
{
    if (c == NULL) return 0;
    if (c->state & states) return 1;
    if (c->state == S_FATAL) return 0;
    emitf(c, fmi2Error, "logStatusError", "%s is not allowed in state '%s'", call, state_name(c->state));
    return 0;
}

static int find_guid(const char *head, char *out, size_t size);

/* The guid attribute of <fmiModelDescription> in <resources>/../modelDescription.xml, into out
 * (0 if found); -1 if the file cannot be read or names none (nothing to check against then). */
static int model_guid(const char *resources, char *out, size_t size)
{
    char path[PATH_MAX];
    if (snprintf(path, sizeof path, "%s/../modelDescription.xml", resources) >= (int)sizeof path) return -1;
    FILE *f = fopen(path, "rb");
    if (f == NULL) return -1;
    enum { HEAD = 65536 }; /* the root element's start tag is near the beginning */
    char *head = malloc(HEAD);
    if (head == NULL) {
        fclose(f);
        return -1;
    }
    size_t n = fread(head, 1, HEAD - 1, f);
    fclose(f);
    head[n] = '\0';
    int found = find_guid(head, out, size);
    free(head);
    return found;
}

static int find_guid(const char *head, char *out, size_t size)
{
    const char *root = strstr(head, "<fmiModelDescription");
    if (root == NULL) return -1;
    const char *end = strchr(root, '>');
    for (const char *q = root; end != NULL && (q = strstr(q, "guid")) != NULL && q < end; q += 4) {
        if (q == root || !(q[-1] == ' ' || q[-1] == '\t' || q[-1] == '\n' || q[-1] == '\r')) continue;
        const char *v = q + 4;
        while (*v == ' ' || *v == '\t' || *v == '\n' || *v == '\r') v++;
        if (*v++ != '=') continue;
        while (*v == ' ' || *v == '\t' || *v == '\n' || *v == '\r') v++;
        char quote = *v++;
        if (quote != '"' && quote != '\'') continue;
        const char *close = strchr(v, quote);
        if (close == NULL || (size_t)(close - v) >= size) return -1;
        memcpy(out, v, (size_t)(close - v));
        out[close - v] = '\0';
        return 0;
    }
    return -1;
}

#define GUARD(c, states, call)                                                                          \
    Instance *c = (Instance *)component;                                                                \
    if (c == NULL) return fmi2Error;                                                                    \
    if (c->state == S_FATAL) return fmi2Fatal;                                                          \
    if (!allowed(c, states, call)) return fmi2Error

/* ---- FMI 2.0 functions -------------------------------------------------------------------- */

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (instanceName == NULL || instanceName[0] == '\0') instanceName = "instance";
    Instance *c = calloc(1, sizeof *c);
    if (c == NULL) return NULL;
    c->name = dupstr(instanceName);
    if (functions != NULL) c->cb = *functions;
    c->logging_on = loggingOn != fmi2False;
    c->visible = visible != fmi2False;
    if (c->name == NULL) {
        free_instance(c);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        emit(c, fmi2Error, "logStatusError", "fmi2Instantiate: this FMU supports co-simulation only");
        free_instance(c);
        return NULL;
    }
    if (fmuResourceLocation == NULL || (c->resources = uri_to_path(fmuResourceLocation)) == NULL) {
        emit(c, fmi2Error, "logStatusError", "fmi2Instantiate: no fmuResourceLocation");
        free_instance(c);
        return NULL;
    }
    char guid[256];
    if (model_guid(c->resources, guid, sizeof guid) == 0 && (fmuGUID == NULL || strcmp(fmuGUID, guid) != 0)) {
        emitf(c, fmi2Error, "logStatusError", "fmi2Instantiate: fmuGUID %s is not this FMU's guid %s (modelDescription.xml)",
              fmuGUID != NULL ? fmuGUID : "(null)", guid);
        free_instance(c);
        return NULL;
    }
    if (!python_check(c, instanceName, functions)) {
        free_instance(c);
        return NULL;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    int ok = load_class(c) == 0;
    if (ok && make_slave(c) != 0) {
        drain_log_keeping_error(c);
        exception_status(c, "fmi2Instantiate: the slave's constructor", 0);
        ok = 0;
    }
    if (ok) drain_log(c);
    if (!ok) {
        drop_slave(c);
        Py_CLEAR(c->cls);
    }
    PyGILState_Release(g);
    if (!ok) {
        free_instance(c);
        return NULL;
    }
    c->state = S_INSTANTIATED;
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component component)
{
    Instance *c = (Instance *)component;
    if (c == NULL) return;
    if (python_ready) {
        PyGILState_STATE g = PyGILState_Ensure();
        drop_slave(c);
        Py_CLEAR(c->cls);
        PyGILState_Release(g);
    }
    free_instance(c);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    GUARD(c, ~0, "fmi2SetDebugLogging");
    for (int i = 0; i < c->n_categories; i++) free(c->categories[i]);
    c->n_categories = 0;
    c->logging_on = loggingOn != fmi2False;
    if (nCategories > N_CATEGORIES) {
        emitf(c, fmi2Warning, NULL, "fmi2SetDebugLogging: only the first %d of %zu categories are used",
              N_CATEGORIES, nCategories);
        nCategories = N_CATEGORIES;
    }
    for (size_t i = 0; categories != NULL && i < nCategories; i++) {
        if (categories[i] != NULL) c->categories[c->n_categories++] = dupstr(categories[i]);
    }
    return fmi2OK;
}

/* Call a slave method with no result of interest (GIL taken here). */
static fmi2Status call_simple(Instance *c, const char *call, const char *method, PyObject *args)
{
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *r = PyObject_CallMethod(c->slave, method, args ? "O" : NULL, args);
    fmi2Status s = fmi2OK;
    if (r == NULL) {
        s = fail_call(c, call);
    } else {
        Py_DECREF(r);
        if (c->fast) c->flags[1] = 1; /* a lifecycle call may change any value */
        int worst = drain_log(c);
        if (worst == fmi2Warning) s = fmi2Warning;
    }
    PyGILState_Release(g);
    return s;
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                      fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    GUARD(c, S_INSTANTIATED, "fmi2SetupExperiment");
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None);
    PyObject *tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None);
    PyObject *r = PyObject_CallMethod(c->slave, "setup_experiment", "dOO", startTime, stop, tol);
    Py_XDECREF(stop);
    Py_XDECREF(tol);
    fmi2Status s = fmi2OK;
    if (r == NULL) {
        s = fail_call(c, "fmi2SetupExperiment");
    } else {
        Py_DECREF(r);
        drain_log(c);
        c->time = startTime;
        if (c->fast) c->flags[1] = 1;
    }
    PyGILState_Release(g);
    return s;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component component)
{
    GUARD(c, S_INSTANTIATED, "fmi2EnterInitializationMode");
    fmi2Status s = call_simple(c, "fmi2EnterInitializationMode", "enter_initialization_mode", NULL);
    if (s <= fmi2Warning) c->state = S_INIT;
    return s;
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component component)
{
    GUARD(c, S_INIT, "fmi2ExitInitializationMode");
    fmi2Status s = call_simple(c, "fmi2ExitInitializationMode", "exit_initialization_mode", NULL);
    if (s <= fmi2Warning) c->state = S_STEP_COMPLETE;
    return s;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component component)
{
    GUARD(c, ALLOW_TERMINATE, "fmi2Terminate");
    int was_error = c->state == S_ERROR;
    fmi2Status s = call_simple(c, "fmi2Terminate", "terminate", NULL);
    if (s <= fmi2Warning) c->state = S_TERMINATED;
    if (was_error && c->state == S_ERROR) c->state = S_TERMINATED; /* nothing more to lose */
    return s;
}

EXPORT fmi2Status fmi2Reset(fmi2Component component)
{
    GUARD(c, ALLOW_RESET, "fmi2Reset");
    PyGILState_STATE g = PyGILState_Ensure();
    drop_slave(c);
    fmi2Status s = fmi2OK;
    if (make_slave(c) != 0) {
        drain_log_keeping_error(c);
        exception_status(c, "fmi2Reset: the slave's constructor", 0);
        drop_slave(c);
        c->state = S_FATAL;
        s = fmi2Fatal;
    } else {
        drain_log(c);
        c->state = S_INSTANTIATED;
        c->time = 0.0;
        c->terminate_requested = 0;
    }
    PyGILState_Release(g);
    return s;
}

/* ---- values -------------------------------------------------------------------------------- */

static const char *kind_name(int k)
{
    switch (k & 0x0f) {
    case K_REAL: return "Real";
    case K_INTEGER: return "Integer";
    case K_BOOLEAN: return "Boolean";
    case K_STRING: return "String";
    }
    return "no";
}

/* Check every value reference of a fast call against the slave's kinds; log the first misfit. */
static int check_vrs(Instance *c, const char *call, const fmi2ValueReference vr[], size_t nvr, int kind)
{
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= c->n_vr || (c->kinds[vr[i]] & 0x0f) != kind) {
            const char *is = vr[i] >= c->n_vr ? "no" : kind_name(c->kinds[vr[i]]);
            emitf(c, fmi2Error, "logStatusError", "%s: value reference %u is not a %s variable (it is: %s)", call,
                  vr[i], kind_name(kind), is);
            return 0;
        }
    }
    return 1;
}

/* Bring the fast buffers up to date (GIL taken here only when needed). */
static fmi2Status sync_buffers(Instance *c, const char *call)
{
    if (!(c->flags[0] | c->flags[1])) return fmi2OK;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *r = (c->io && c->flags[0] && io_pull(c) != 0) ? NULL : PyObject_CallNoArgs(c->m_sync);
    if (r != NULL && c->io && io_push(c) != 0) Py_CLEAR(r);
    fmi2Status s = fmi2OK;
    if (r == NULL) {
        s = fail_call(c, call);
    } else {
        Py_DECREF(r);
        drain_log(c);
    }
    PyGILState_Release(g);
    return s;
}

static PyObject *vr_list(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *l = PyList_New((Py_ssize_t)nvr);
    if (l == NULL) return NULL;
    for (size_t i = 0; i < nvr; i++) {
        PyObject *v = PyLong_FromUnsignedLong(vr[i]);
        if (v == NULL) {
            Py_DECREF(l);
            return NULL;
        }
        PyList_SET_ITEM(l, (Py_ssize_t)i, v);
    }
    return l;
}

/* The generic path of every getter: slave.get_<type>(vrs) -> sequence, converted per kind. */
static fmi2Status get_slow(Instance *c, const char *call, const char *method, const fmi2ValueReference vr[],
                           size_t nvr, int kind, void *out)
{
    PyGILState_STATE g = PyGILState_Ensure();
    fmi2Status s = fmi2OK;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? PyObject_CallMethod(c->slave, method, "O", vrs) : NULL;
    Py_XDECREF(vrs);
    PyObject *seq = r ? PySequence_Fast(r, "get_<type> must return a sequence") : NULL;
    if (seq != NULL && (size_t)PySequence_Fast_GET_SIZE(seq) != nvr) {
        PyErr_Format(PyExc_ValueError, "%s returned %zd values for %zu value references", method,
                     PySequence_Fast_GET_SIZE(seq), nvr);
        Py_CLEAR(seq);
    }
    if (seq != NULL && kind == K_STRING) {
        Py_XSETREF(c->held_strings, Py_NewRef(seq));
    }
    for (size_t i = 0; seq != NULL && i < nvr; i++) {
        PyObject *v = PySequence_Fast_GET_ITEM(seq, (Py_ssize_t)i);
        if (kind == K_REAL) {
            ((fmi2Real *)out)[i] = PyFloat_AsDouble(v);
        } else if (kind == K_INTEGER) {
            long x = PyLong_AsLong(v);
            if (!PyErr_Occurred() && (x < INT_MIN || x > INT_MAX))
                PyErr_Format(PyExc_OverflowError, "value reference %u: %ld is outside the int32 range", vr[i], x);
            ((fmi2Integer *)out)[i] = (fmi2Integer)x;
        } else if (kind == K_BOOLEAN) {
            int b = PyObject_IsTrue(v);
            ((fmi2Boolean *)out)[i] = b > 0 ? fmi2True : fmi2False;
        } else {
            ((fmi2String *)out)[i] = PyUnicode_Check(v) ? PyUnicode_AsUTF8(v) : NULL;
            if (!PyErr_Occurred() && ((fmi2String *)out)[i] == NULL)
                PyErr_Format(PyExc_TypeError, "value reference %u: get_string returned a non-string", vr[i]);
        }
        if (PyErr_Occurred()) Py_CLEAR(seq);
    }
    if (seq == NULL) {
        s = fail_call(c, call);
    } else {
        drain_log(c);
    }
    Py_XDECREF(seq);
    Py_XDECREF(r);
    PyGILState_Release(g);
    return s;
}

/* The generic path of every setter: slave.set_<type>(vrs, values). */
static fmi2Status set_slow(Instance *c, const char *call, const char *method, const fmi2ValueReference vr[],
                           size_t nvr, int kind, const void *in)
{
    PyGILState_STATE g = PyGILState_Ensure();
    fmi2Status s = fmi2OK;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *vals = vrs ? PyList_New((Py_ssize_t)nvr) : NULL;
    for (size_t i = 0; vals != NULL && i < nvr; i++) {
        PyObject *v;
        if (kind == K_REAL) v = PyFloat_FromDouble(((const fmi2Real *)in)[i]);
        else if (kind == K_INTEGER) v = PyLong_FromLong(((const fmi2Integer *)in)[i]);
        else if (kind == K_BOOLEAN) v = PyBool_FromLong(((const fmi2Boolean *)in)[i] != fmi2False);
        else {
            const char *t = ((const fmi2String *)in)[i];
            v = PyUnicode_DecodeUTF8(t ? t : "", t ? (Py_ssize_t)strlen(t) : 0, "replace");
        }
        if (v == NULL) {
            Py_CLEAR(vals);
            break;
        }
        PyList_SET_ITEM(vals, (Py_ssize_t)i, v);
    }
    PyObject *r = vals ? PyObject_CallMethod(c->slave, method, "OO", vrs, vals) : NULL;
    Py_XDECREF(vrs);
    Py_XDECREF(vals);
    if (r == NULL) {
        s = fail_call(c, call);
    } else {
        Py_DECREF(r);
        if (c->fast) c->flags[1] = 1;
        drain_log(c);
    }
    PyGILState_Release(g);
    return s;
}

#define CHECK_ARRAY(c, call, vr, nvr, values)                                                           \
    if (nvr == 0) return fmi2OK;                                                                        \
    if (vr == NULL || values == NULL) {                                                                 \
        emitf(c, fmi2Error, "logStatusError", "%s: NULL array for %zu values", call, nvr);              \
        return fmi2Error;                                                                               \
    }

EXPORT fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[])
{
    GUARD(c, ALLOW_GET, "fmi2GetReal");
    CHECK_ARRAY(c, "fmi2GetReal", vr, nvr, value);
    if (!c->fast) return get_slow(c, "fmi2GetReal", "get_real", vr, nvr, K_REAL, value);
    if (!check_vrs(c, "fmi2GetReal", vr, nvr, K_REAL)) return fmi2Error;
    fmi2Status s = sync_buffers(c, "fmi2GetReal");
    if (s > fmi2Warning) return s;
    const double *r = c->reals;
    for (size_t i = 0; i < nvr; i++) value[i] = r[vr[i]];
    return s;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Integer value[])
{
    GUARD(c, ALLOW_GET, "fmi2GetInteger");
    CHECK_ARRAY(c, "fmi2GetInteger", vr, nvr, value);
    if (!c->fast) return get_slow(c, "fmi2GetInteger", "get_integer", vr, nvr, K_INTEGER, value);
    if (!check_vrs(c, "fmi2GetInteger", vr, nvr, K_INTEGER)) return fmi2Error;
    fmi2Status s = sync_buffers(c, "fmi2GetInteger");
    if (s > fmi2Warning) return s;
    for (size_t i = 0; i < nvr; i++) value[i] = c->ints[vr[i]];
    return s;
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Boolean value[])
{
    GUARD(c, ALLOW_GET, "fmi2GetBoolean");
    CHECK_ARRAY(c, "fmi2GetBoolean", vr, nvr, value);
    if (!c->fast) return get_slow(c, "fmi2GetBoolean", "get_boolean", vr, nvr, K_BOOLEAN, value);
    if (!check_vrs(c, "fmi2GetBoolean", vr, nvr, K_BOOLEAN)) return fmi2Error;
    fmi2Status s = sync_buffers(c, "fmi2GetBoolean");
    if (s > fmi2Warning) return s;
    for (size_t i = 0; i < nvr; i++) value[i] = c->ints[vr[i]] ? fmi2True : fmi2False;
    return s;
}

EXPORT fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                fmi2String value[])
{
    GUARD(c, ALLOW_GET, "fmi2GetString");
    CHECK_ARRAY(c, "fmi2GetString", vr, nvr, value);
    if (c->fast) {
        if (!check_vrs(c, "fmi2GetString", vr, nvr, K_STRING)) return fmi2Error;
        fmi2Status s = sync_buffers(c, "fmi2GetString");
        if (s > fmi2Warning) return s;
    }
    return get_slow(c, "fmi2GetString", "get_string", vr, nvr, K_STRING, value);
}

/* A fast set writes the buffer when every reference is a direct (input) one of the right kind. */
static int all_direct(Instance *c, const fmi2ValueReference vr[], size_t nvr, int kind)
{
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= c->n_vr || c->kinds[vr[i]] != (kind | K_DIRECT)) return 0;
    }
    return 1;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[])
{
    GUARD(c, ALLOW_SET_PARAM, "fmi2SetReal");
    CHECK_ARRAY(c, "fmi2SetReal", vr, nvr, value);
    if (c->fast) {
        if (all_direct(c, vr, nvr, K_REAL)) {
            double *r = c->reals;
            for (size_t i = 0; i < nvr; i++) r[vr[i]] = value[i];
            c->flags[0] = 1;
            return fmi2OK;
        }
        if (!check_vrs(c, "fmi2SetReal", vr, nvr, K_REAL)) return fmi2Error; /* which one misfits */
    }
    return set_slow(c, "fmi2SetReal", "set_real", vr, nvr, K_REAL, value);
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Integer value[])
{
    GUARD(c, ALLOW_SET_PARAM, "fmi2SetInteger");
    CHECK_ARRAY(c, "fmi2SetInteger", vr, nvr, value);
    if (c->fast) {
        if (all_direct(c, vr, nvr, K_INTEGER)) {
            for (size_t i = 0; i < nvr; i++) c->ints[vr[i]] = value[i];
            c->flags[0] = 1;
            return fmi2OK;
        }
        if (!check_vrs(c, "fmi2SetInteger", vr, nvr, K_INTEGER)) return fmi2Error; /* which one misfits */
    }
    return set_slow(c, "fmi2SetInteger", "set_integer", vr, nvr, K_INTEGER, value);
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Boolean value[])
{
    GUARD(c, ALLOW_SET_PARAM, "fmi2SetBoolean");
    CHECK_ARRAY(c, "fmi2SetBoolean", vr, nvr, value);
    if (c->fast) {
        if (all_direct(c, vr, nvr, K_BOOLEAN)) {
            for (size_t i = 0; i < nvr; i++) c->ints[vr[i]] = value[i] != fmi2False;
            c->flags[0] = 1;
            return fmi2OK;
        }
        if (!check_vrs(c, "fmi2SetBoolean", vr, nvr, K_BOOLEAN)) return fmi2Error; /* which one misfits */
    }
    return set_slow(c, "fmi2SetBoolean", "set_boolean", vr, nvr, K_BOOLEAN, value);
}

EXPORT fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[])
{
    GUARD(c, ALLOW_SET_PARAM, "fmi2SetString");
    CHECK_ARRAY(c, "fmi2SetString", vr, nvr, value);
    if (c->fast && !check_vrs(c, "fmi2SetString", vr, nvr, K_STRING)) return fmi2Error;
    return set_slow(c, "fmi2SetString", "set_string", vr, nvr, K_STRING, value);
}

/* ---- stepping -------------------------------------------------------------------------------- */

EXPORT fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    GUARD(c, S_STEP_COMPLETE, "fmi2DoStep");
    if (!(communicationStepSize > 0.0)) {
        emitf(c, fmi2Error, "logStatusError", "fmi2DoStep: communicationStepSize = %g must be > 0",
              communicationStepSize);
        return fmi2Error;
    }
    if (!isfinite(communicationStepSize) || !isfinite(currentCommunicationPoint)) {
        emitf(c, fmi2Error, "logStatusError",
              "fmi2DoStep: currentCommunicationPoint = %g and communicationStepSize = %g must be finite",
              currentCommunicationPoint, communicationStepSize);
        return fmi2Error;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *r = NULL;
    if (!(c->io && c->flags[0] && io_pull(c) != 0)) {
        PyObject *args[2] = {PyFloat_FromDouble(currentCommunicationPoint), PyFloat_FromDouble(communicationStepSize)};
        r = (args[0] && args[1]) ? PyObject_Vectorcall(c->m_do_step, args, 2, NULL) : NULL;
        Py_XDECREF(args[0]);
        Py_XDECREF(args[1]);
    }
    fmi2Status s;
    if (r == NULL) {
        s = fail_call(c, "fmi2DoStep");
    } else {
        int ok = PyObject_IsTrue(r);
        Py_DECREF(r);
        if (ok > 0 && c->io && c->io_eager && io_push(c) != 0) ok = -1; /* the outputs at t + h */
        if (ok < 0) {
            s = fail_call(c, "fmi2DoStep");
        } else {
            if (c->log_queue != NULL && PyList_GET_SIZE(c->log_queue) > 0) drain_log(c);
            if (ok) {
                s = fmi2OK;
                c->time = currentCommunicationPoint + communicationStepSize;
            } else {
                s = fmi2Discard;
                c->state = S_STEP_FAILED;
                PyObject *t = PyObject_GetAttrString(c->slave, "terminate_simulation");
                if (t == NULL) PyErr_Clear();
                c->terminate_requested = t != NULL && PyObject_IsTrue(t) > 0;
                if (PyErr_Occurred()) PyErr_Clear();
                Py_XDECREF(t);
                emitf(c, fmi2Warning, "logStatusDiscard", "fmi2DoStep: the slave rejected the step from t = %.17g s",
                      currentCommunicationPoint);
            }
        }
    }
    PyGILState_Release(g);
    return s;
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component component)
{
    GUARD(c, ~0, "fmi2CancelStep");
    emit(c, fmi2Error, "logStatusError", "fmi2CancelStep: steps are synchronous (no asynchronous fmi2Pending)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    GUARD(c, ~0, "fmi2GetStatus");
    return fmi2Discard; /* only meaningful after fmi2Pending, which this library never returns */
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value)
{
    GUARD(c, ~0, "fmi2GetRealStatus");
    if (s != fmi2LastSuccessfulTime || value == NULL) return fmi2Discard;
    *value = c->time;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    GUARD(c, ~0, "fmi2GetIntegerStatus");
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean *value)
{
    GUARD(c, ~0, "fmi2GetBooleanStatus");
    if (s != fmi2Terminated || value == NULL) return fmi2Discard;
    *value = c->terminate_requested ? fmi2True : fmi2False;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    GUARD(c, ~0, "fmi2GetStringStatus");
    return fmi2Discard;
}

/* ---- what this FMU does not offer (its modelDescription says so too) --------------------------- */

static fmi2Status unsupported(fmi2Component component, const char *call, const char *why)
{
    Instance *c = (Instance *)component;
    if (c == NULL) return fmi2Error;
    emitf(c, fmi2Error, "logStatusError", "%s is not supported: %s", call, why);
    return fmi2Error;
}

#define NO_STATE "the FMU declares canGetAndSetFMUstate=\"false\""

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    (void)s;
    return unsupported(c, "fmi2GetFMUstate", NO_STATE);
}
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    (void)s;
    return unsupported(c, "fmi2SetFMUstate", NO_STATE);
}
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    (void)s;
    return unsupported(c, "fmi2FreeFMUstate", NO_STATE);
}
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{
    (void)s;
    (void)n;
    return unsupported(c, "fmi2SerializedFMUstateSize", NO_STATE);
}
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    (void)s;
    (void)b;
    (void)n;
    return unsupported(c, "fmi2SerializeFMUstate", NO_STATE);
}
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{
    (void)b;
    (void)n;
    (void)s;
    return unsupported(c, "fmi2DeSerializeFMUstate", NO_STATE);
}
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                               fmi2Real dz[])
{
    (void)u, (void)nu, (void)z, (void)nz, (void)dv, (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative is false");
}
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false");
}
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                               const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}
