"""The C text of the native closed loop (:mod:`ftsmc.experiment.native_loop`): the MuJoCo rig's
control periods with the swing-up supervisor, the guard, the sensor chain and the row of each
period, in one C loop.

The loop itself is fixed; what varies is reached through pointers: the supervisor's step and
the sensor chain's sample are the traced kernels of :mod:`ftsmc.compiled` (their C functions,
called with one instance), ``mj_step`` is MuJoCo's own function on the Python objects' model
and data, and the guard's and the row's arithmetic is written out below in the order of
:meth:`ftsmc.envs.safety.SafetyGuard.filter`, :meth:`ftsmc.envs.mujoco_rig.MujocoCartPendulum.step`,
:meth:`ftsmc.references.Sinusoid.sample`, :meth:`ftsmc.models.ReducedPendulumModel.f_b` and
the runner's row (:func:`ftsmc.experiment.runner._step_loop`), so that every float is theirs.
It is compiled with the kernels' flags (:data:`ftsmc.compiled.build.FLAGS`: no fused
multiply-add, the C library's ``sin`` and ``cos``, as Python's :mod:`math` calls them).

A period the loop does not know how to finish as Python would (a command that is not finite,
the cart beyond the soft rail limit, the last period of the plant's duration) is not begun:
the loop returns with ``status`` 1 and nothing of that period done, and Python runs it. Where
the sensor noise drawn so far runs out, it returns with ``status`` 4 before the period, for
Python to draw the next rows. A
MuJoCo warning or a non-finite state after the physics step returns ``status`` 2 or 3 with the
period's command applied, for Python to raise what the plant's ``step`` raises.
"""

from __future__ import annotations

from ftsmc.compiled.c_source import c_struct

__all__ = ["FIELDS", "SOURCE"]


#: The loop's context, field by field: ``(C type, name, what)``. The C struct and the ctypes
#: structure of :mod:`ftsmc.experiment.native_loop` are both written from it, so their
#: layouts cannot drift apart.
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("mj_step_fn", "mj_step", "MuJoCo's mj_step"),
    ("const void *", "model", "mjModel"),
    ("void *", "data", "mjData"),
    ("double *", "qpos", "mjData's arrays"),
    ("double *", "qvel", ""),
    ("double *", "qacc", ""),
    ("double *", "ctrl", ""),
    ("double *", "actuator_force", ""),
    ("const int *", "warnings", "mjData.warning[i].number, every warning_stride ints"),
    ("const int *", "warnings_base", "the counts at the plant's reset"),
    ("kernel_fn", "supervisor", "the supervisor's compiled step"),
    ("void *const *", "sup_ins", "its inputs"),
    ("const long *", "sup_strides", ""),
    ("double *", "sup_args", "t, theta, theta', x, x', r, r', r''"),
    ("double *", "sup_state", "the state the next period reads"),
    ("double *", "sup_out", "this period's float outputs"),
    ("unsigned char *", "sup_flags", "and boolean ones"),
    ("double *", "sup_kept", "the last begun period's float outputs"),
    ("unsigned char *", "sup_kept_flags", "and boolean ones"),
    ("kernel_fn", "chain", "the sensor chain's compiled sample; NULL: the true state"),
    ("void *const *", "chain_ins", ""),
    ("const long *", "chain_strides", ""),
    ("double *", "chain_args", "theta, theta', x, x' (true), then the noise"),
    ("double *", "chain_est", "the estimates the next period reads"),
    ("double *", "chain_out", "sample (4), estimates (4)"),
    ("double *", "obs", "the observation the next period reads (4)"),
    ("double *", "diag_first", "qacc[theta], qacc[x], actuator force after the first substep"),
    ("double *", "qfrc_applied", "mjData's applied forces"),
    ("double *", "xfrc_applied", ""),
    ("const double *", "dd_time", "a time-only disturbance at each physics step of the block"),
    ("const double *", "noise", "the chain's drawn noise rows (4 each)"),
    ("double *", "delay_ring", "the delay line's slots (4 each)"),
    *(("long", name, "") for name in (
        "qx", "qth", "vx", "vth", "actuator", "substeps", "n_warnings", "warning_stride",
        "n_state", "n_out", "n_flags", "record_at", "n_record", "has_estimates", "ref_kind",
        "predicts", "i1", "i2", "steps", "stop_before", "clamped", "rate_limited", "status",
        "noisy", "noise_index", "noise_len", "delay_steps", "delay_index", "disturbed")),
    ("long", "dist_kind", "0 none, 1 time only, 2 the paper's"),
    ("long", "pole_body", ""),
    *(("double", name, "") for name in (
        "dt", "force_limit", "max_step", "soft_limit", "last_force", "ref_value",
        "ref_amplitude", "ref_omega", "ref_phase", "ref_offset", "two_g_M", "m_l", "length",
        "four_thirds_M", "pole_mass", "h", "m_xx", "j_p", "ml_theta", "pole_torque",
        "cart_force", "pole_force")),
)


_BODY = r"""
#include <math.h>
#include <string.h>

typedef void (*kernel_fn)(long, void *const *, const long *, double *, unsigned char *);
typedef void (*mj_step_fn)(const void *, void *);

@STRUCT@

static void first_substep(loop_context *c)
{
    c->diag_first[0] = c->qacc[c->vth];
    c->diag_first[1] = c->qacc[c->vx];
    c->diag_first[2] = c->actuator_force[c->actuator];
}

static int warnings_rose(const loop_context *c)
{
    for (long i = 0; i < c->n_warnings; ++i)  /* mjData.warning[i].number */
        if (c->warnings[i * c->warning_stride] != c->warnings_base[i]) return 1;
    return 0;
}

/* MujocoCartPendulum._step_disturbed: the disturbances at every physics step; 1 where a
   MuJoCo warning rose (after that step, as there). */
static int disturbed_period(loop_context *c, long k, double t0, double force)
{
    for (long i = 0; i < c->substeps; ++i) {
        const double t = t0 + i * c->h;
        double torque = c->pole_torque;
        if (c->dist_kind) {
            const double theta = c->qpos[c->qth];
            double dd;
            if (c->dist_kind == 1) dd = c->dd_time[k * c->substeps + i];
            else  /* PaperPendulumDisturbance */
                dd = 0.3 * cos(theta) + 0.2 * cos(0x1.921fb54442d18p+1 * t)
                     + 0.1 * sin(1.5 * t) * force;
            const double co = c->ml_theta * cos(theta);
            torque += dd * (c->m_xx * c->j_p - co * co) / c->m_xx;
        }
        c->qfrc_applied[c->vth] = torque;
        c->qfrc_applied[c->vx] = c->cart_force;
        c->xfrc_applied[6 * c->pole_body] = c->pole_force;
        c->mj_step(c->model, c->data);
        if (i == 0 && c->substeps > 1) first_substep(c);
        if (warnings_rose(c)) return 1;
    }
    return 0;
}

/* Runs at most max_rows periods; writes each period's row (n_fields doubles) to rows and the
   guard's clamped and rate_limited counts after it to counts. Returns the periods done. */
long run_periods(loop_context *c, long max_rows, long n_fields, double *rows, long *counts)
{
    c->status = 0;
    for (long k = 0; k < max_rows; ++k) {
        if (c->steps + 1 >= c->stop_before) { c->status = 1; return k; }
        /* the chain's noise runs out: Python draws the next rows (status 4), as its own
           measure would before this period's sample */
        if (c->noisy && c->noise_index >= c->noise_len) { c->status = 4; return k; }
        const double t = c->steps * c->dt;
        const double *obs = c->obs;
        double r, r_dot, r_ddot;
        if (c->ref_kind == 0) {
            r = c->ref_value; r_dot = 0.0; r_ddot = 0.0;
        } else {  /* Sinusoid.sample */
            const double a = c->ref_amplitude, w = c->ref_omega;
            const double arg = w * t + c->ref_phase;
            const double sn = sin(arg);
            r = c->ref_offset + a * sn;
            r_dot = a * w * cos(arg);
            r_ddot = -a * w * w * sn;
        }
        double *a = c->sup_args;
        a[0] = t; a[1] = obs[0]; a[2] = obs[1]; a[3] = obs[2]; a[4] = obs[3];
        a[5] = r; a[6] = r_dot; a[7] = r_ddot;
        c->supervisor(1, c->sup_ins, c->sup_strides, c->sup_out, c->sup_flags);
        const double u = c->sup_out[0];
        /* SafetyGuard.filter: the cart position when the command is issued */
        const double x_now = c->qpos[c->qx];
        if (!isfinite(u) || !(fabs(x_now) <= c->soft_limit)) { c->status = 1; return k; }
        double force = u;
        const double lim = c->force_limit;
        long clamped = c->clamped, rate_limited = c->rate_limited;
        if (force > lim) { force = lim; ++clamped; }
        else if (force < -lim) { force = -lim; ++clamped; }
        const double last = c->last_force, step = c->max_step;
        if (force - last > step) { force = last + step; ++rate_limited; }
        else if (last - force > step) { force = last - step; ++rate_limited; }
        /* the period is begun: the supervisor's state, the guard's */
        memcpy(c->sup_state, c->sup_out + 1, (size_t)c->n_state * sizeof(double));
        memcpy(c->sup_kept, c->sup_out, (size_t)c->n_out * sizeof(double));
        memcpy(c->sup_kept_flags, c->sup_flags, (size_t)c->n_flags);
        c->last_force = force; c->clamped = clamped; c->rate_limited = rate_limited;
        c->ctrl[0] = force;
        if (c->disturbed) {  /* the warnings looked at after each physics step, as there */
            if (disturbed_period(c, k, t, force)) { c->status = 2; return k; }
        } else {
            c->mj_step(c->model, c->data);
            if (c->substeps > 1) {
                first_substep(c);
                for (long i = 1; i < c->substeps; ++i) c->mj_step(c->model, c->data);
            }
            if (warnings_rose(c)) { c->status = 2; return k; }
        }
        const double theta = c->qpos[c->qth], theta_dot = c->qvel[c->vth];
        const double x = c->qpos[c->qx], x_dot = c->qvel[c->vx];
        if (!isfinite(x + theta + x_dot + theta_dot)) { c->status = 3; return k; }
        c->steps += 1;
        /* the row: the observation this period read, then what it did */
        double *row = rows + k * n_fields;
        row[0] = t; row[1] = obs[0]; row[2] = obs[1]; row[3] = obs[2]; row[4] = obs[3];
        double applied, engine;
        if (c->substeps > 1) { applied = c->diag_first[2]; engine = c->diag_first[0]; }
        else { applied = c->actuator_force[c->actuator]; engine = c->qacc[c->vth]; }
        row[5] = applied; row[6] = u; row[7] = r; row[8] = r_dot; row[9] = r_ddot;
        const double *record = c->sup_out + c->record_at;
        for (long i = 0; i < c->n_record; ++i) row[10 + i] = record[i];
        if (c->predicts) {  /* ReducedPendulumModel.f_b at the observation, then f + b u */
            const double x1 = obs[c->i1], x2 = obs[c->i2];
            const double s = sin(x1), co = cos(x1);
            const double den = c->length * (c->four_thirds_M - c->pole_mass * co * co);
            const double f = (c->two_g_M * s - c->m_l * x2 * x2 * s * co) / den;
            const double b = 2.0 * co / den;
            const double predicted = f + b * applied;
            double *tail = row + 10 + c->n_record;
            tail[0] = predicted; tail[1] = engine; tail[2] = engine - predicted;
        }
        counts[2 * k] = clamped; counts[2 * k + 1] = rate_limited;
        /* the next period's observation */
        double *next = c->obs;
        if (c->chain != NULL) {
            double *ca = c->chain_args;
            ca[0] = theta; ca[1] = theta_dot; ca[2] = x; ca[3] = x_dot;
            if (c->noisy) {
                const double *nz = c->noise + 4 * c->noise_index++;
                ca[4] = nz[0]; ca[5] = nz[1]; ca[6] = nz[2]; ca[7] = nz[3];
            }
            c->chain(1, c->chain_ins, c->chain_strides, c->chain_out, NULL);
            const double *sample = c->chain_out;
            if (c->has_estimates) memcpy(c->chain_est, c->chain_out + 4, 4 * sizeof(double));
            if (c->delay_steps > 0) {  /* DelayLine.push: write, step, read the oldest */
                memcpy(c->delay_ring + 4 * c->delay_index, sample, 4 * sizeof(double));
                c->delay_index = (c->delay_index + 1) % (c->delay_steps + 1);
                sample = c->delay_ring + 4 * c->delay_index;
            }
            next[0] = sample[0]; next[1] = sample[1]; next[2] = sample[2]; next[3] = sample[3];
        } else {
            next[0] = theta; next[1] = theta_dot; next[2] = x; next[3] = x_dot;
        }
    }
    return max_rows;
}
"""

SOURCE = _BODY.replace("@STRUCT@", c_struct(FIELDS, "loop_context"))
