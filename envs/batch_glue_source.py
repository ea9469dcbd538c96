"""The C text of the batch's per-period work around MuJoCo's step (:mod:`.batch_glue`).

What :class:`ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum` does in numpy between two
``Batch.step`` calls, rig by rig in C: the guard (:meth:`ftsmc.envs.safety.GuardArray.filter`:
clamp, rate limit, counters), the command into ``ctrl``, the theta-channel disturbance as the
hinge torque (the paper's pendulum disturbance computed here, any other given as values), the
diagnostics of the first physics step, the warning check and the observation. Every float is
the numpy path's: the same operations in the same order, compiled with the kernels' flags
(:data:`ftsmc.compiled.build.FLAGS`: no fused multiply-add, the C library's ``sin`` and
``cos``, used only where numpy's ``cos`` gives the C library's bits, ``batch_glue``).

A period the glue does not finish as numpy would is not begun: where an active rig's command
is not finite or its cart is beyond the soft rail limit, :func:`command` returns 1 with
nothing written, and the numpy path runs that period (its refusals, stops and messages).
"""

from __future__ import annotations

from ftsmc.compiled.c_source import c_struct

__all__ = ["FIELDS", "GUARD_FIELDS", "RIG_ARITHMETIC", "SOURCE"]

#: One rig's arithmetic of a period, in C, shared by the glue and the batch lanes' loop
#: (:mod:`ftsmc.experiment.lane_loop_source`): the guard, the paper's pendulum disturbance and
#: the hinge torque, each in its Python code's order.
RIG_ARITHMETIC = r"""
/* GuardArray.filter's force for one rig whose command is not refused: the clamp, the rate
   limit, and for a running rig (on) its counters and last force. A command that is not
   finite is 0 N: a stopped rig's is never sent. */
static double guarded(double u, int on, double lim, long is_rate_limited, double step,
                      double *last_force, long *clamped, long *rate_limited)
{
    double f = isfinite(u) ? u : 0.0;
    if (f > lim) { f = lim; if (on) ++*clamped; }
    else if (f < -lim) { f = -lim; if (on) ++*clamped; }
    if (is_rate_limited) {
        const double last = *last_force;
        const int up = f - last > step, down = last - f > step;
        if ((up || down) && on) ++*rate_limited;
        f = up ? last + step : down ? last - step : f;
        if (on) *last_force = f;
    }
    return f;
}

/* The paper's pendulum disturbance 0.3 cos(theta) + 0.2 cos(pi t) + 0.1 sin(1.5 t) u, given
   c1 = 0.2 cos(pi t) and c2 = 0.1 sin(1.5 t), in the scalar expression's order. */
static double paper_pendulum(double cos_theta, double c1, double c2, double force)
{
    return 0.3 * cos_theta + c1 + c2 * force;
}

/* The hinge torque that adds d to theta'' with the cart free, added to 0.0 as the scalar env
   does (which turns -0.0 into 0.0). */
static double hinge_torque(double d, double cos_theta, double ml, double mxx_jp, double m_xx)
{
    const double c = ml * cos_theta;
    return d * (mxx_jp - c * c) / m_xx + 0.0;
}
"""

#: The guards' fields of a context, what :c:func:`guarded` reads and writes for each rig: the
#: glue's and the batch lanes' loop's (:mod:`ftsmc.experiment.lane_loop_source`).
GUARD_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("const double *", "force_limit", "the guards' limits (N)"),
    ("const double *", "soft_limit", ""),
    ("const double *", "max_step", "rate limit times the control period"),
    ("double *", "last_force", "the guards' last forces (N)"),
    ("long *", "clamped", "the guards' counters (N)"),
    ("long *", "rate_limited", ""),
)

#: The glue's context, field by field: ``(C type, name, what)``; the C struct and the ctypes
#: structure of :mod:`.batch_glue` are both written from it. Strides are in doubles.
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("double *", "qpos", "the batch's state, a row of *_stride doubles per simulation"),
    ("double *", "qvel", ""),
    ("double *", "ctrl", ""),
    ("double *", "qfrc", "qfrc_applied"),
    ("const double *", "qacc", ""),
    ("const double *", "actuator_force", ""),
    ("const double *", "u", "the commands (N)"),
    ("const unsigned char *", "active", "the rigs still running (N)"),
    ("const unsigned char *", "disturbed", "the rigs with a disturbance (N)"),
    *GUARD_FIELDS,
    ("double *", "force", "out: the guarded forces (N)"),
    ("const double *", "m_xx", "the theta channel's inertia terms (N)"),
    ("const double *", "mxx_jp", ""),
    ("const double *", "ml", ""),
    ("double *", "theta_ddot", "out: the first physics step's accelerations (N)"),
    ("double *", "x_ddot", ""),
    ("double *", "applied_force", "out: its motor force (N)"),
    ("double *", "obs", "the observation, (4, N): the last one in, the new one out"),
    ("long *", "steps", "periods each rig ran (N)"),
    ("const void *", "warning", "the batch's warning record"),
    ("void *", "warning_seen", "its bytes at the last look"),
    *(("long", name, "") for name in (
        "n", "qpos_stride", "qvel_stride", "ctrl_stride", "qfrc_stride", "qacc_stride",
        "actuator_stride", "qx", "qth", "vx", "vth", "actuator", "everyone", "is_rate_limited",
        "paper", "plain", "warning_bytes", "periods")),
)


_BODY = r"""
#include <math.h>
#include <string.h>

@STRUCT@

@RIG_ARITHMETIC@

/* GuardArray.filter where no active rig is refused or stopped: 1 (nothing written) where one
   would be, else the forces, the counters, the last forces and ctrl of the active rigs. */
long command(glue *g)
{
    const long n = g->n;
    const double *u = g->u;
    for (long i = 0; i < n; ++i) {
        if (!g->active[i]) continue;
        if (!isfinite(u[i])) return 1;
        if (!(fabs(g->qpos[i * g->qpos_stride + g->qx]) <= g->soft_limit[i])) return 1;
    }
    for (long i = 0; i < n; ++i) {
        const int on = g->active[i];
        const double f = guarded(u[i], on, g->force_limit[i], g->is_rate_limited,
                                 g->max_step[i], &g->last_force[i], &g->clamped[i],
                                 &g->rate_limited[i]);
        g->force[i] = f;
        if (on) g->ctrl[i * g->ctrl_stride] = f;
    }
    ++g->periods;
    return 0;
}

/* BatchMujocoCartPendulum._step_disturbed's hinge torque at time t for the active disturbed
   rigs: dd the disturbance's values (N), or NULL for the paper's pendulum disturbance
   0.3 cos(theta) + 0.2 cos(pi t) + 0.1 sin(1.5 t) u, in the scalar expression's order. */
void disturb(glue *g, double t, const double *dd)
{
    const double pi = 0x1.921fb54442d18p+1;  /* math.pi */
    const double c1 = 0.2 * cos(pi * t), c2 = 0.1 * sin(1.5 * t);
    for (long i = 0; i < g->n; ++i) {
        if (!(g->active[i] && g->disturbed[i])) continue;
        const double cos_theta = cos(g->qpos[i * g->qpos_stride + g->qth]);
        const double d = dd ? dd[i] : paper_pendulum(cos_theta, c1, c2, g->force[i]);
        g->qfrc[i * g->qfrc_stride + g->vth] = hinge_torque(d, cos_theta, g->ml[i],
                                                            g->mxx_jp[i], g->m_xx[i]);
    }
}

/* _record_diagnostics: the active rigs' accelerations and motor force. */
void diagnose(glue *g)
{
    for (long i = 0; i < g->n; ++i) {
        if (!g->active[i]) continue;
        g->theta_ddot[i] = g->qacc[i * g->qacc_stride + g->vth];
        g->x_ddot[i] = g->qacc[i * g->qacc_stride + g->vx];
        g->applied_force[i] = g->actuator_force[i * g->actuator_stride + g->actuator];
    }
}

/* Whether a warning counter changed since the last look (the record's bytes compared). */
long warnings_changed(glue *g)
{
    if (!memcmp(g->warning, g->warning_seen, g->warning_bytes)) return 0;
    memcpy(g->warning_seen, g->warning, g->warning_bytes);
    return 1;
}

/* The true state into obs (every rig where the sensors are not plain: the chain measures
   them all; else the active ones) and the active rigs' period counts. */
void observe(glue *g)
{
    const long n = g->n;
    double *o = g->obs;
    for (long i = 0; i < n; ++i) {
        const int on = g->active[i];
        if (on || !g->plain) {
            o[i] = g->qpos[i * g->qpos_stride + g->qth];
            o[n + i] = g->qvel[i * g->qvel_stride + g->vth];
            o[2 * n + i] = g->qpos[i * g->qpos_stride + g->qx];
            o[3 * n + i] = g->qvel[i * g->qvel_stride + g->vx];
        }
        if (on) ++g->steps[i];
    }
}

/* A period of one physics step after MuJoCo's step: diagnose, then 1 where a warning changed
   (observe is then Python's, after its check), else observe. */
long after_step(glue *g)
{
    diagnose(g);
    if (warnings_changed(g)) return 1;
    observe(g);
    return 0;
}
"""

SOURCE = _BODY.replace("@STRUCT@", c_struct(FIELDS, "glue")).replace("@RIG_ARITHMETIC@",
                                                                    RIG_ARITHMETIC)
