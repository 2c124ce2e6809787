/*
 * tickloop.c: the master's tick loop in C (cosim.core.cloop builds, caches and drives it).
 *
 * It runs ticks [n, limit) of an execution laid out by the Python master (cosim.core.master):
 * the decimation, the Gauss-Seidel or Jacobi transfers with their linear transformations, the
 * FMI get/set/doStep calls through the function pointers of the FMU libraries the process has
 * already loaded, the check for non-finite outputs, and the copy of each sample into the log
 * writer's ring. It takes no Python object and calls no Python: it is called through
 * ctypes.CDLL, which releases the GIL, so an FMU that runs Python inside (the project's FMI
 * library takes the GIL per call) works as when Python calls it.
 *
 * It returns to Python (the reason in ctx->why, the next tick to run in ctx->n):
 *   at limit, before a tick a manipulator acts on or after a bounded number of ticks;
 *   before a tick when a stop was requested, or when the tick's records would not fit in the
 *   ring without a wrap or a wait (Python runs that tick);
 *   inside a tick on an FMI status above fmi2Warning or a non-finite output (Python raises the
 *   same exception as its own loop);
 *   inside a tick, before its steps, when observers sample in Python (they sample there, at the
 *   point of the Python loop, and Python calls again with ctx->resume set: the steps follow); the
 *   ring is written in C beside them only when they merely read (the run's metrics and figures),
 *   and a hand-over due at that point is asked for with the samples (W_SAMPLES | W_PUBLISH);
 *   after a tick when the ring is due to be handed over or the progress observers are due.
 * Every floating-point operation is the one the Python loop does, in the same order: it is
 * compiled with -ffp-contract=off, so that x * f + o is two roundings, as numpy's.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define EXPORT __attribute__((visibility("default")))

typedef int (*fmi_values)(void *component, const unsigned *vr, size_t n, void *values);
typedef int (*fmi_do_step)(void *component, double t, double h, int no_set_prior);

enum Kind { K_REAL = 0, K_INTEGER = 1, K_BOOLEAN = 2 };
enum Call { C_GET = 1, C_SET = 2, C_STEP = 3 };
enum Why {
    W_LIMIT = 1, W_STOP = 2, W_PYTHON_TICK = 4, W_ERROR = 8, W_NONFINITE = 16, W_PUBLISH = 32, W_PROGRESS = 64, W_SAMPLES = 128
};

typedef struct {
    long long period; /* Jacobi: the transfer happens at ticks that are multiples of it */
    long long count;
    const intptr_t *dst, *src;
    const double *factor, *offset; /* NULL: no transformation */
} Group;

typedef struct {
    int kind;
    fmi_values call; /* get for outputs, set for inputs */
    void *component;
    const unsigned *vrs;
    long long n;
    void *values; /* the batch's values: double or int */
    const void *bus; /* inputs: the bus of this kind */
    const intptr_t *gather;
    long long n_tr; /* Gauss-Seidel, Real inputs: the linear transformation */
    const intptr_t *tr_idx;
    const double *tr_f, *tr_o;
    long long n_groups;
    const Group *groups;
} Port;

typedef struct {
    int is_int; /* int32 source into int64 words, else doubles */
    long long a, b;
    const void *src;
} Copy;

typedef struct {
    void *component;
    fmi_do_step do_step;
    long long step_ns, decimation;
    long long n_outs, n_ins;
    const Port *outs, *ins;
    double time; /* what FmuInstance.time would be */
    long long steps;
    long long rec_words; /* 0: not recorded */
    long long n_copies;
    const Copy *copies;
    long long aux; /* word of the scene values in the record, -1: none */
} Slot;

typedef struct {
    double *f64;
    long long *i64;
    long long words;
    long long *state; /* W, R, published, publish_at, next_point, next_scene, stepping (shared with Python) */
    long long *head;
    long long publish_words, publish_ns, point_ns, scene_ns;
    const double *ref_src, *att_src; /* NULL: none */
    const intptr_t *ref_idx, *att_idx;
} Ring;

enum { R_W, R_R, R_PUBLISHED, R_PUBLISH_AT, R_NEXT_POINT, R_NEXT_SCENE, R_STEPPING };

typedef struct {
    long long n_slots;
    Slot *slots;
    long long n_others, n_order;
    const long long *others, *order; /* Gauss-Seidel: instances without and with direct feedthrough */
    int jacobi, check_finite;
    const double *bus;
    long long n_bus;
    long long start_ns, base_ns, progress_every; /* 0: no progress observer */
    const volatile int *stop;
    Ring *ring; /* NULL: nothing is recorded in C */
    long long *clock; /* the tick's time, for Python code called from inside a tick (FMU log messages) */
    /* out */
    long long n;
    int why;
    long long err_slot;
    int err_call, err_kind, err_status;
    int python_samples; /* observers sample in Python (then none in C): return before the steps */
    int resume; /* in: tick n goes on with its steps (its samples were Python's) */
} Ctx;

static int fail(Ctx *x, long long slot, int call, int kind, int status)
{
    x->err_slot = slot;
    x->err_call = call;
    x->err_kind = kind;
    x->err_status = status;
    x->why = W_ERROR;
    return -1;
}

static int get_all(Ctx *x, long long i)
{
    const Slot *s = &x->slots[i];
    for (long long k = 0; k < s->n_outs; k++) {
        const Port *p = &s->outs[k];
        int st = p->call(p->component, p->vrs, (size_t)p->n, p->values);
        if (st > 1) return fail(x, i, C_GET, p->kind, st);
    }
    return 0;
}

static int set_port(Ctx *x, long long i, const Port *p)
{
    int st = p->call(p->component, p->vrs, (size_t)p->n, p->values);
    return st > 1 ? fail(x, i, C_SET, p->kind, st) : 0;
}

/* Gauss-Seidel: every connected input from the buses, transformed, one set per type. */
static int pull(Ctx *x, long long i)
{
    const Slot *s = &x->slots[i];
    for (long long k = 0; k < s->n_ins; k++) {
        const Port *p = &s->ins[k];
        if (p->kind == K_REAL) {
            double *v = p->values;
            const double *bus = p->bus;
            for (long long j = 0; j < p->n; j++) v[j] = bus[p->gather[j]];
            for (long long j = 0; j < p->n_tr; j++) v[p->tr_idx[j]] = v[p->tr_idx[j]] * p->tr_f[j] + p->tr_o[j];
        } else {
            int *v = p->values;
            const int *bus = p->bus;
            for (long long j = 0; j < p->n; j++) v[j] = bus[p->gather[j]];
        }
        if (set_port(x, i, p)) return -1;
    }
    return 0;
}

/* Jacobi: the connections whose period divides n, one set per type that changed. */
static int transfer(Ctx *x, long long n)
{
    for (long long i = 0; i < x->n_slots; i++) {
        const Slot *s = &x->slots[i];
        for (long long k = 0; k < s->n_ins; k++) {
            const Port *p = &s->ins[k];
            int changed = 0;
            for (long long g = 0; g < p->n_groups; g++) {
                const Group *gr = &p->groups[g];
                if (n % gr->period) continue;
                if (p->kind == K_REAL) {
                    double *v = p->values;
                    const double *bus = p->bus;
                    if (gr->factor == NULL) {
                        for (long long j = 0; j < gr->count; j++) v[gr->dst[j]] = bus[gr->src[j]];
                    } else {
                        for (long long j = 0; j < gr->count; j++)
                            v[gr->dst[j]] = bus[gr->src[j]] * gr->factor[j] + gr->offset[j];
                    }
                } else {
                    int *v = p->values;
                    const int *bus = p->bus;
                    for (long long j = 0; j < gr->count; j++) v[gr->dst[j]] = bus[gr->src[j]];
                }
                changed = 1;
            }
            if (changed && set_port(x, i, p)) return -1;
        }
    }
    return 0;
}

static int step(Ctx *x, long long i, long long t_ns)
{
    Slot *s = &x->slots[i];
    double t = (double)t_ns / 1e9, h = (double)s->step_ns / 1e9;
    s->time = t;
    int st = s->do_step(s->component, t, h, 1);
    if (st > 1) return fail(x, i, C_STEP, K_REAL, st);
    s->time = t + h;
    s->steps++;
    return 0;
}

static int finite_bus(const Ctx *x)
{
    for (long long j = 0; j < x->n_bus; j++)
        if (!isfinite(x->bus[j])) return 0;
    return 1;
}

static int active(const Ctx *x, long long i, long long n) { return n % x->slots[i].decimation == 0; }

/* Whether the records of tick n fit in the ring after W without a wrap or a wait. */
static int records_fit(const Ctx *x, long long n)
{
    const Ring *r = x->ring;
    if (r == NULL) return 1;
    long long need = 0;
    for (long long i = 0; i < x->n_slots; i++)
        if (active(x, i, n)) need += x->slots[i].rec_words;
    long long W = r->state[R_W];
    return W % r->words + need <= r->words && W + need - r->state[R_R] <= r->words;
}

/* The recorder's hand-over of one sample (cosim.log.recorder, _sample_process), in C. */
static void sample(Ctx *x, long long i, long long t_ns)
{
    Ring *r = x->ring;
    const Slot *s = &x->slots[i];
    long long *st = r->state;
    st[R_STEPPING] = i;
    if (s->rec_words == 0) return;
    long long W = st[R_W];
    long long p = W % r->words;
    r->i64[p] = t_ns;
    r->i64[p + 1] = i;
    for (long long k = 0; k < s->n_copies; k++) {
        const Copy *c = &s->copies[k];
        if (c->is_int) {
            const int *src = c->src;
            for (long long j = 0; j < c->b - c->a; j++) r->i64[p + c->a + j] = src[j];
        } else {
            memcpy(r->f64 + p + c->a, c->src, (size_t)(c->b - c->a) * sizeof(double));
        }
    }
    if (s->aux >= 0) {
        int due = 0;
        if (t_ns >= st[R_NEXT_POINT]) {
            st[R_NEXT_POINT] += r->point_ns;
            due = 1;
        }
        if (t_ns >= st[R_NEXT_SCENE]) {
            st[R_NEXT_SCENE] += r->scene_ns;
            due = 1;
        }
        if (due) {
            for (int j = 0; r->ref_src != NULL && j < 3; j++) r->f64[p + s->aux + j] = r->ref_src[r->ref_idx[j]];
            for (int j = 0; r->att_src != NULL && j < 3; j++) r->f64[p + s->aux + 3 + j] = r->att_src[r->att_idx[j]];
        }
    }
    W += s->rec_words;
    st[R_W] = W;
    *r->head = W;
    if (W - st[R_PUBLISHED] >= r->publish_words || t_ns >= st[R_PUBLISH_AT]) {
        st[R_PUBLISH_AT] = t_ns + r->publish_ns;
        x->why |= W_PUBLISH; /* Python hands the ring over after this tick */
    }
}

static int samples(Ctx *x, long long n, long long t_ns)
{
    if (x->check_finite && !finite_bus(x)) {
        x->why = W_NONFINITE;
        return -1;
    }
    if (x->ring != NULL)
        for (long long i = 0; i < x->n_slots; i++)
            if (active(x, i, n)) sample(x, i, t_ns);
    return 0;
}

/* The first half of a tick: the values of this instant and the samples made in C. */
static int gauss_seidel_values(Ctx *x, long long n, long long t_ns)
{
    /* a state-like instance publishes what its last step reached at its own communication point */
    for (long long k = 0; k < x->n_others; k++)
        if (active(x, x->others[k], n) && get_all(x, x->others[k])) return -1;
    for (long long k = 0; k < x->n_order; k++) {
        long long i = x->order[k];
        if (active(x, i, n) && (pull(x, i) || get_all(x, i))) return -1;
    }
    for (long long k = 0; k < x->n_others; k++)
        if (active(x, x->others[k], n) && pull(x, x->others[k])) return -1;
    return samples(x, n, t_ns);
}

static int jacobi_values(Ctx *x, long long n, long long t_ns)
{
    if (n && transfer(x, n)) return -1;
    return samples(x, n, t_ns);
}

/* The second half: every active instance steps (Jacobi: and then gives its outputs). */
static int steps(Ctx *x, long long n, long long t_ns)
{
    for (long long i = 0; i < x->n_slots; i++)
        if (active(x, i, n) && step(x, i, t_ns)) return -1;
    if (x->jacobi)
        for (long long i = 0; i < x->n_slots; i++)
            if (active(x, i, n) && get_all(x, i)) return -1;
    return 0;
}

static int any_active(const Ctx *x, long long n)
{
    for (long long i = 0; i < x->n_slots; i++)
        if (active(x, i, n)) return 1;
    return 0;
}

/* Run ticks [n, limit); returns ctx->why (see the header). With ctx->resume set, tick n is the one
 * left for Python's samples: it goes on with its steps. */
EXPORT int cosim_tick_loop_run(Ctx *x, long long n, long long limit)
{
    int resume = x->resume;
    x->resume = 0;
    x->why = 0;
    for (; n < limit; n++) {
        x->n = n;
        long long t_ns = x->start_ns + n * x->base_ns;
        if (!resume) {
            if (*x->stop) return x->why = W_STOP;
            if (!records_fit(x, n)) return x->why = W_PYTHON_TICK;
            *x->clock = t_ns;
            if ((x->jacobi ? jacobi_values(x, n, t_ns) : gauss_seidel_values(x, n, t_ns)) != 0) return x->why;
            if (x->python_samples && any_active(x, n)) return x->why |= W_SAMPLES; /* Python's samples, now */
        }
        resume = 0;
        if (steps(x, n, t_ns) != 0) return x->why;
        if (x->progress_every && n % x->progress_every == 0) x->why |= W_PROGRESS;
        if (x->why) {
            x->n = n + 1;
            return x->why;
        }
    }
    x->n = limit;
    return x->why = W_LIMIT;
}

EXPORT const int cosim_tick_loop_version = 1;
