"""The C text of a batch lane's native loop (:mod:`ftsmc.experiment.lane_loop`): a block of
control periods of ``N`` tracked MuJoCo rigs in one C loop, without the interpreter.

Each period is what :meth:`ftsmc.experiment.batch_runner._BatchLoop.run` does in Python, in
its order: the controller's compiled step (the FTSMC law's, :mod:`ftsmc.compiled.law_kernel`,
or the swing-up supervisor's, :mod:`ftsmc.compiled.supervisor_kernel`, called through its
function pointer on all ``N`` instances), the record's row, the guard (the batch glue's
``command``, :mod:`ftsmc.envs.batch_glue_source`), the theta-channel disturbance as the hinge
torque (its ``disturb``: the paper's computed here, a time-only one's values given), MuJoCo's
own ``mj_step`` on each running rig's own model and data, the diagnostics, the observation
(its ``observe``) and the sensor chain (the chain's compiled sample,
:mod:`ftsmc.envs.sensor_kernel`, on its drawn noise, then the rigs' delays). It is compiled
with the kernels' flags (:data:`ftsmc.compiled.build.FLAGS`), so every float is the Python
loop's.

A period that Python must run is not begun: a running rig's cart beyond the soft rail limit
or its command not finite (the controller's outputs of that period are dropped: its state is
read again from the previous period's), or the chain's drawn noise used up (Python draws the
next block). ``run_block`` then returns the periods it did with ``status`` 1. Where a MuJoCo
warning rose in a period's physics, nothing of the block counts
(``status`` 2): the caller runs the whole block again in Python, from the state the block
began with, where the batch's own warning check reports it.
"""

from __future__ import annotations

from ftsmc.compiled.c_source import c_struct
from ftsmc.envs.batch_glue_source import GUARD_FIELDS, RIG_ARITHMETIC

__all__ = ["FIELDS", "SOURCE"]

#: The loop's context, field by field: ``(C type, name, what)``; the C struct and the ctypes
#: structure of :mod:`ftsmc.experiment.lane_loop` are both written from it.
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("mj_step_fn", "mj_step", "MuJoCo's mj_step"),
    ("get_state_fn", "get_state", "MuJoCo's mj_getState"),
    ("set_state_fn", "set_state", "and mj_setState"),
    ("double *", "rows", "the batch's simulations' states, a row of state_size doubles each"),
    ("void *const *", "models", "each rig's mjModel (N)"),
    ("void *const *", "datas", "each rig's mjData (N)"),
    ("double *const *", "qpos", "each rig's mjData arrays (N pointers each)"),
    ("double *const *", "qvel", ""),
    ("double *const *", "ctrl", ""),
    ("double *const *", "qfrc", "qfrc_applied"),
    ("const double *const *", "qacc", ""),
    ("const double *const *", "actuator_force", ""),
    ("int *const *", "warnings", "mjData.warning[w].number, every warning_stride ints"),
    ("const unsigned char *", "active", "the rigs still running (N)"),
    ("kernel_fn", "law", "the controller's compiled step"),
    ("void **", "law_ins", "its input pointers"),
    ("const long *", "law_strides", ""),
    ("double *", "scalars", "t"),
    ("const double *", "state_in", "the controller state the block begins with (n_state, N)"),
    ("double *", "out_f0", "the controller's float outputs, two blocks taken in turn"),
    ("double *", "out_f1", ""),
    ("unsigned char *", "out_b0", "and its boolean ones"),
    ("unsigned char *", "out_b1", ""),
    ("long *", "floored", "out: periods the law's b guard floored, per rig"),
    ("const double *", "tables", "the references (n_tables, 3, horizon)"),
    ("const long *", "ref_index", "each rig's table (N)"),
    ("double *", "ref_rows", "r, r', r'' of this period where the tables differ (3, N)"),
    *GUARD_FIELDS,
    ("double *", "force", "the guarded forces (N)"),
    ("const unsigned char *", "disturbed", "the rigs with a theta disturbance (N)"),
    ("const double *", "dd", "a time-only disturbance's values (block periods, substeps, N)"),
    ("const double *", "m_xx", "the theta channel's inertia terms (N)"),
    ("const double *", "mxx_jp", ""),
    ("const double *", "ml", ""),
    ("double *", "theta_ddot", "the first physics step's accelerations (N), in and out"),
    ("double *", "x_ddot", ""),
    ("double *", "applied_force", "its motor force (N)"),
    ("double *", "obs", "the observation, (4, N): the last one in, the new one out"),
    ("long *", "steps", "periods each rig ran (N)"),
    ("double *", "rec", "the record, (horizon, n_cols, N)"),
    ("kernel_fn", "chain", "the sensor chain's compiled sample; NULL: plain sensors"),
    ("void **", "chain_ins", ""),
    ("const long *", "chain_strides", ""),
    ("double *", "chain_true", "its arguments: the true state (4, N)"),
    ("double *", "chain_noise", "and the noise (4, N)"),
    ("const double *", "est_in", "the estimates the block begins with (4, N)"),
    ("double *", "chain_out0", "the sample's outputs, two blocks taken in turn"),
    ("double *", "chain_out1", ""),
    ("const double *", "noise_block", "the chain's drawn noise (N, noise_len, 4)"),
    ("double *", "history", "the delay ring (depth, 4, N); NULL: no delay"),
    ("const long *", "delay", "each rig's delay [periods] (N)"),
    ("double", "dt", "the control period [s]"),
    ("double", "h", "the physics step [s]"),
    ("double", "physics_s", "out: wall time in mj_step [s]"),
    *(("long", name, "") for name in (
        "n", "qx", "qth", "vx", "vth", "actuator", "substeps", "n_warnings", "warning_stride",
        "n_args", "n_state", "n_tables", "horizon", "n_cols", "col_force", "col_u",
        "col_s", "col_theta_ddot", "col_mode", "s_row", "mode_row", "count_floored",
        "is_rate_limited", "dist_kind", "plain", "noisy", "noise_index", "noise_len",
        "est_at", "n_chain_out", "depth", "pushes", "cur", "chain_cur", "status",
        "state_size", "state_sig", "behind")),
)


_BODY = r"""
#include <math.h>
#include <string.h>
#include <time.h>

typedef void (*kernel_fn)(long, void *const *, const long *, double *, unsigned char *);
typedef void (*mj_step_fn)(const void *, void *);
typedef void (*get_state_fn)(const void *, const void *, double *, int);
typedef void (*set_state_fn)(const void *, void *, const double *, int);

@STRUCT@

@RIG_ARITHMETIC@

static double seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* The rigs' own states into the batch's rows (to_rows), or the rows into the rigs. (Not
   called sync: the C library's sync() would take its calls.) */
void sync_states(lane *c, long to_rows)
{
    for (long i = 0; i < c->n; ++i) {
        double *row = c->rows + i * c->state_size;
        if (to_rows) c->get_state(c->models[i], c->datas[i], row, (int)c->state_sig);
        else c->set_state(c->models[i], c->datas[i], row, (int)c->state_sig);
    }
}

/* The glue's disturb for substep s of period k (time t): the hinge torque of the running
   disturbed rigs, of the paper's pendulum disturbance or of the given values. */
static void disturb(lane *c, long k_in_block, long s, double t)
{
    const long n = c->n;
    const double pi = 0x1.921fb54442d18p+1;  /* math.pi */
    const double c1 = c->dist_kind == 1 ? 0.2 * cos(pi * t) : 0.0;
    const double c2 = c->dist_kind == 1 ? 0.1 * sin(1.5 * t) : 0.0;
    const double *dd = c->dd + (k_in_block * c->substeps + s) * n;
    for (long i = 0; i < n; ++i) {
        if (!(c->active[i] && c->disturbed[i])) continue;
        const double cos_theta = cos(c->qpos[i][c->qth]);
        const double d = c->dist_kind == 1 ? paper_pendulum(cos_theta, c1, c2, c->force[i])
                                           : dd[i];
        c->qfrc[i][c->vth] = hinge_torque(d, cos_theta, c->ml[i], c->mxx_jp[i], c->m_xx[i]);
    }
}

/* The chain's measurement of the true state (every rig, as MeasurementChain.measure_rows):
   the noise row, the compiled sample, the delays; the running rigs' into obs. */
static long observe_measured(lane *c, long chain_cur)
{
    const long n = c->n;
    double *outs[2] = {c->chain_out0, c->chain_out1};
    if (c->noisy) {  /* MeasurementChain._draw: row noise_index of each rig's block */
        const double *block = c->noise_block;
        for (long i = 0; i < n; ++i) {
            const double *nz = block + (i * c->noise_len + c->noise_index) * 4;
            for (long j = 0; j < 4; ++j) c->chain_noise[j * n + i] = nz[j];
        }
        ++c->noise_index;
    }
    const long next = chain_cur < 0 ? 0 : 1 - chain_cur;
    double *out = outs[next];
    c->chain(n, c->chain_ins, c->chain_strides, out, NULL);
    if (c->est_at >= 0)  /* the next period's estimates are this one's */
        for (long m = 0; m < 4; ++m) c->chain_ins[c->est_at + m] = (void *)(out + (4 + m) * n);
    const double *sample = out;
    if (c->history != NULL) {  /* MeasurementChain._pushed */
        const long depth = c->depth, slab = 4 * n;
        ++c->pushes;
        double *slot = c->history + (c->pushes % depth) * slab;
        memcpy(slot, out, (size_t)slab * sizeof(double));
        for (long i = 0; i < n; ++i) {
            if (!c->active[i]) continue;
            long at = (c->pushes - c->delay[i]) % depth;
            if (at < 0) at += depth;  /* Python's modulo */
            const double *old = c->history + at * slab;
            for (long j = 0; j < 4; ++j) c->obs[j * n + i] = old[j * n + i];
        }
    } else {
        for (long i = 0; i < n; ++i) {
            if (!c->active[i]) continue;
            for (long j = 0; j < 4; ++j) c->obs[j * n + i] = sample[j * n + i];
        }
    }
    return next;
}

/* Periods k0 .. k_end - 1; returns the periods done. status 0: all of them; 1: the next
   period is Python's (not begun); 2: a MuJoCo warning rose, nothing of the block counts.
   cur, chain_cur: the output blocks (0, 1) of the last period done, -1 for none. */
long run_block(lane *c, long k0, long k_end)
{
    const long n = c->n, nw = c->n_warnings, ws = c->warning_stride;
    double *outs_f[2] = {c->out_f0, c->out_f1};
    unsigned char *outs_b[2] = {c->out_b0, c->out_b1};
    long cur = -1, chain_cur = -1, k;
    /* the rigs' own warning counts from zero: a warning that resets the data (a bad qacc)
       leaves its count at 1 however often it rose, so only a count from zero tells */
    for (long i = 0; i < n; ++i)
        for (long w = 0; w < nw; ++w) c->warnings[i][w * ws] = 0;
    for (long m = 0; m < c->n_state; ++m)
        c->law_ins[c->n_args + m] = (void *)(c->state_in + m * n);
    if (c->chain != NULL && c->est_at >= 0)
        for (long m = 0; m < 4; ++m) c->chain_ins[c->est_at + m] = (void *)(c->est_in + m * n);
    /* the batch's rows hold the state the block begins with: where a warning rises, Python
       runs the block again from them */
    sync_states(c, !c->behind);
    c->behind = 0;
    c->status = 0;
    for (k = k0; k < k_end; ++k) {
        if (c->noisy && c->noise_index >= c->noise_len) { c->status = 1; goto done; }
        /* GuardArray.filter's soft rail stop, on the true cart position */
        for (long i = 0; i < n; ++i)
            if (c->active[i] && !(fabs(c->qpos[i][c->qx]) <= c->soft_limit[i])) {
                c->status = 1; goto done;
            }
        const double t = k * c->dt;
        c->scalars[0] = t;
        const long r_at = c->n_args - 3;
        if (c->n_tables == 1) {  /* one reference: numbers (stride 0) read in the table */
            for (long j = 0; j < 3; ++j)
                c->law_ins[r_at + j] = (void *)(c->tables + j * c->horizon + k);
        } else {
            for (long i = 0; i < n; ++i) {
                const double *table = c->tables + c->ref_index[i] * 3 * c->horizon;
                for (long j = 0; j < 3; ++j) c->ref_rows[j * n + i] = table[j * c->horizon + k];
            }
        }
        const long next = cur < 0 ? 0 : 1 - cur;
        double *out = outs_f[next];
        const unsigned char *flags = outs_b[next];
        c->law(n, c->law_ins, c->law_strides, out, outs_b[next]);
        for (long i = 0; i < n; ++i)
            if (c->active[i] && !isfinite(out[i])) { c->status = 1; goto done; }
        /* the period is begun: the record's row (the observation it read, then what it did) */
        double *row = c->rec + k * c->n_cols * n;
        memcpy(row, c->obs, (size_t)(4 * n) * sizeof(double));
        memcpy(row + c->col_u * n, out, (size_t)n * sizeof(double));
        memcpy(row + c->col_s * n, out + c->s_row * n, (size_t)n * sizeof(double));
        if (c->col_mode >= 0)
            memcpy(row + c->col_mode * n, out + c->mode_row * n, (size_t)n * sizeof(double));
        if (c->count_floored)
            for (long i = 0; i < n; ++i) c->floored[i] += flags[n + i];
        /* the glue's command: clamp, rate limit, counters of the running rigs */
        for (long i = 0; i < n; ++i) {
            const int on = c->active[i];
            const double f = guarded(out[i], on, c->force_limit[i], c->is_rate_limited,
                                     c->max_step[i], &c->last_force[i], &c->clamped[i],
                                     &c->rate_limited[i]);
            c->force[i] = f;
            if (on) c->ctrl[i][0] = f;
        }
        for (long s = 0; s < c->substeps; ++s) {
            if (c->dist_kind) disturb(c, k - k0, s, t + s * c->h);
            const double t0 = seconds();
            for (long i = 0; i < n; ++i)
                if (c->active[i]) c->mj_step(c->models[i], c->datas[i]);
            c->physics_s += seconds() - t0;
            if (s == 0)  /* the glue's diagnose: the first physics step's */
                for (long i = 0; i < n; ++i) {
                    if (!c->active[i]) continue;
                    c->theta_ddot[i] = c->qacc[i][c->vth];
                    c->x_ddot[i] = c->qacc[i][c->vx];
                    c->applied_force[i] = c->actuator_force[i][c->actuator];
                }
            long warned = 0;
            for (long i = 0; i < n; ++i)
                for (long w = 0; w < nw; ++w) warned |= c->warnings[i][w * ws] != 0;
            if (warned) {  /* the block is Python's, from the state it began with */
                c->status = 2; c->cur = c->chain_cur = -1; c->behind = 1; return 0;
            }
        }
        /* the glue's observe: the true state (every rig's for the chain), period counts */
        double *o = c->plain ? c->obs : c->chain_true;
        for (long i = 0; i < n; ++i) {
            const int on = c->active[i];
            if (on || !c->plain) {
                const double *qpos = c->qpos[i], *qvel = c->qvel[i];
                o[i] = qpos[c->qth]; o[n + i] = qvel[c->vth];
                o[2 * n + i] = qpos[c->qx]; o[3 * n + i] = qvel[c->vx];
            }
            if (on) ++c->steps[i];
        }
        if (!c->plain) chain_cur = observe_measured(c, chain_cur);
        memcpy(row + c->col_force * n, c->applied_force, (size_t)n * sizeof(double));
        memcpy(row + c->col_theta_ddot * n, c->theta_ddot, (size_t)n * sizeof(double));
        /* the next period's controller state is this one's */
        for (long m = 0; m < c->n_state; ++m)
            c->law_ins[c->n_args + m] = (void *)(out + (1 + m) * n);
        cur = next;
    }
done:
    c->cur = cur;
    c->chain_cur = chain_cur;
    return k - k0;
}
"""

SOURCE = _BODY.replace("@STRUCT@", c_struct(FIELDS, "lane")).replace("@RIG_ARITHMETIC@",
                                                                    RIG_ARITHMETIC)
