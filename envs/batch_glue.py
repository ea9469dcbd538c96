"""The batch's per-period numpy work around MuJoCo's step, in C: :class:`BatchGlue`.

:class:`ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum` steps ``N`` rigs a control period at a
time. Around each ``Batch.step`` its numpy path runs some 25 array operations (the guard, the
command, the disturbance torque, the diagnostics, the warning check, the observation), each a
microsecond or so of call overhead whatever ``N``: 15-35 us of a 128-rig period (11-15 us on
the glue; docs/performance.md, round thirteen), which a lane of the batch runner pays while its
rigs' physics waits. The glue does the same rig by rig in
C (:mod:`.batch_glue_source`) with the numpy path's floats, in two calls a period, reading and
writing the batch's own arrays in place.

:func:`batch_glue` says whether a batch can have it, and why not: a force disturbance on a
rig's cart or pole (constant or a function of time), numpy's ``cos`` not the C library's here
(with a theta-channel disturbance), kernels off or no compiler. The batch keeps numpy's path
for the periods of disturbed rigs on their own clocks (after a vector env's autoreset), and a
period the glue does not finish as numpy would (a command that is not finite, a cart beyond the
soft limit) is numpy's too (:meth:`BatchGlue.command` returns False).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from ftsmc.compiled.c_source import ctypes_fields

from .batch_glue_source import FIELDS

__all__ = ["BatchGlue", "GlueArrays", "batch_glue", "numpy_cos_is_libm"]

_P, _L = ctypes.c_void_p, ctypes.c_long


class _Context(ctypes.Structure):
    """``glue`` of :mod:`.batch_glue_source`, from the same field list."""

    _fields_ = ctypes_fields(FIELDS)


@cache
def _functions() -> dict:
    from ftsmc.compiled.build import load_library

    from .batch_glue_source import SOURCE

    # Called holding the interpreter: each call is a microsecond or two, and a call that let
    # the interpreter go would have the other lane's thread take it (a handover that cost
    # more than the call, in the lanes of ftsmc.experiment.batch_runner).
    lib = load_library(SOURCE, hold_gil=True)
    out = {}
    for name, args, result in (("command", [_P], _L), ("after_step", [_P], _L),
                               ("disturb", [_P, ctypes.c_double, _P], None),
                               ("diagnose", [_P], None), ("warnings_changed", [_P], _L),
                               ("observe", [_P], None)):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, result
        out[name] = fn
    return out


@cache
def numpy_cos_is_libm() -> bool:
    """Whether numpy's float64 ``cos`` gives the C library's bits here (``math.cos``'s), on a
    sample of angles: the glue's disturbance torque uses the C library's."""
    probe = np.linspace(-40.0, 40.0, 4001)
    return bool(np.array_equal(np.cos(probe), np.array([math.cos(v) for v in probe.tolist()])))


@dataclass(frozen=True)
class GlueArrays:
    """The batch's own arrays the glue reads and writes in place: MuJoCo's (``(N, ...)``
    views of the batch's simulations; ``qfrc`` ``None`` without disturbances), the warning
    record, the joint and actuator addresses ``(q_x, q_theta, v_x, v_theta, actuator)``, the
    theta channel's inertia terms ``(M_xx, M_xx J_p, m L)`` (N each) and the disturbed rigs."""

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    qfrc: np.ndarray | None
    qacc: np.ndarray
    actuator_force: np.ndarray
    warning: np.ndarray
    addresses: tuple[int, int, int, int, int]
    inertia: tuple[np.ndarray, np.ndarray, np.ndarray]
    disturbed: np.ndarray


def batch_glue(env, arrays: GlueArrays) -> tuple[BatchGlue | None, str | None]:
    """``(glue, None)`` for a batch that can have it, else ``(None, reason)``; ``env`` is a
    :class:`~ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum` just reset, ``arrays`` its
    own."""
    from ftsmc import disturbances as dist
    from ftsmc.compiled.build import KernelUnavailable, kernels_enabled

    if not kernels_enabled():
        return None, "compiled kernels are off (FTSMC_KERNEL=0)"
    if env.force_disturbed:
        return None, "a cart force, pole force or pole torque disturbance"
    paper = False
    if env.theta_disturbed:
        if not numpy_cos_is_libm():
            return None, "numpy's cos is not the C library's here"
        # the paper's has no parameters: the glue computes it for every rig that has it
        paper = {type(e.disturbance) for e in env.envs} <= {dist.PaperPendulumDisturbance,
                                                             dist.NoDisturbance}
    try:
        return BatchGlue(env, arrays, paper), None
    except (KernelUnavailable, TypeError) as exc:  # no compiler; an array of another layout
        return None, f"{type(exc).__name__}: {exc}"


def _address(array: np.ndarray, dtype, what: str) -> int:
    if array.dtype != dtype or not array.flags.c_contiguous:
        raise TypeError(f"{what} is not a contiguous {np.dtype(dtype).name} array")
    return array.ctypes.data


def _rows(array: np.ndarray, what: str) -> tuple[int, int]:
    """The address and the row stride in doubles of a per-simulation float64 array."""
    if array.dtype != np.float64 or array.strides[0] % 8 or array.strides[-1] != 8:
        raise TypeError(f"the batch's {what} is not float64 rows")
    return array.ctypes.data, array.strides[0] // 8


class BatchGlue:
    """The C periods of one batch (:func:`batch_glue`); :meth:`bind` after every reset.

    Attributes ``force``, ``theta_ddot``, ``x_ddot``, ``applied_force_n`` and ``true_state``
    are the arrays the C code writes (``true_state`` (4, N): the observation before the
    sensors, or the observation itself where every rig's sensors are plain)."""

    def __init__(self, env, arrays: GlueArrays, paper: bool):
        fns = _functions()
        self._command, self._after = fns["command"], fns["after_step"]
        self._disturb, self._diagnose = fns["disturb"], fns["diagnose"]
        self._warnings_changed, self._observe = fns["warnings_changed"], fns["observe"]
        self.paper = paper
        self.n = n = env.n
        c = self.context = _Context()
        self.at = ctypes.addressof(c)
        self.arrays = a = arrays
        c.n = n
        c.qpos, c.qpos_stride = _rows(a.qpos, "qpos")
        c.qvel, c.qvel_stride = _rows(a.qvel, "qvel")
        c.ctrl, c.ctrl_stride = _rows(a.ctrl, "ctrl")
        c.qacc, c.qacc_stride = _rows(a.qacc, "qacc")
        c.actuator_force, c.actuator_stride = _rows(a.actuator_force, "actuator_force")
        if a.qfrc is not None:
            c.qfrc, c.qfrc_stride = _rows(a.qfrc, "qfrc_applied")
        c.qx, c.qth, c.vx, c.vth, c.actuator = a.addresses
        self._keep: list = []
        self.u = self._array(np.zeros(n))
        self.force = self._array(np.zeros(n))
        self.theta_ddot, self.x_ddot, self.applied_force_n = (self._array(np.zeros(n))
                                                              for _ in range(3))
        self.true_state = self._array(np.zeros((4, n)))
        self._dd = self._array(np.zeros(n))  # a disturbance's values, given to disturb()
        self._dd_at = self._dd.ctypes.data
        c.u, c.force, c.obs = (x.ctypes.data for x in (self.u, self.force, self.true_state))
        c.theta_ddot, c.x_ddot = self.theta_ddot.ctypes.data, self.x_ddot.ctypes.data
        c.applied_force = self.applied_force_n.ctypes.data
        if not a.warning.flags.c_contiguous:
            raise TypeError("the batch's warning record is not contiguous")
        c.warning, c.warning_bytes = a.warning.ctypes.data, a.warning.nbytes
        self._warning_seen = self._array(a.warning.copy(), a.warning.dtype)
        c.warning_seen = self._warning_seen.ctypes.data
        c.disturbed = self._array(a.disturbed, np.uint8).ctypes.data
        c.m_xx, c.mxx_jp, c.ml = (self._array(v).ctypes.data for v in a.inertia)
        self.bind(env)

    def _array(self, values, dtype=np.float64) -> np.ndarray:
        array = np.ascontiguousarray(values, dtype=dtype)
        self._keep.append(array)
        return array

    def bind(self, env) -> None:
        """Point at the arrays the batch made anew (a reset, restarted rigs): the guards'
        limits, last forces and counters, the period counts, the active rigs, the
        observation, the diagnostics and the warnings' bytes."""
        c, guard = self.context, env.guard
        self._limits = [np.ascontiguousarray(a, dtype=np.float64) for a in (
            guard.force_limit_n, guard.soft_rail_limit_m, guard.max_step_n)]
        c.force_limit, c.soft_limit, c.max_step = (a.ctypes.data for a in self._limits)
        c.is_rate_limited = int(guard.rate_limited)
        self.bind_last_force(guard.last_force_n)
        c.clamped = _address(guard.counters["clamped"], np.int64, "the clamped counter")
        c.rate_limited = _address(guard.counters["rate_limited"], np.int64,
                                  "the rate-limited counter")
        self._counters = guard.counters
        c.steps = _address(env.steps, np.int64, "the period counts")
        self._steps = env.steps
        c.plain = int(env.sensors.plain)
        self.set_active(env.active)
        self.load(env)
        self._warning_seen[...] = self.arrays.warning
        #: The observation this glue gave last (the batch's while it has run no numpy period).
        self.given_obs = env.observation_array()

    def bind_last_force(self, last_force: np.ndarray) -> None:
        """The guards' last forces, written in place (the numpy path replaces the array)."""
        self.last_force = last_force
        self.context.last_force = _address(last_force, np.float64, "the last forces")

    def set_active(self, active: np.ndarray) -> None:
        """The rigs still running (a new array each time the set changes)."""
        active = np.ascontiguousarray(active, dtype=np.bool_)  # the same array where it is
        self._active = active
        self.context.active = _address(active, np.bool_, "the active mask")
        self.context.everyone = int(active.all())

    def load(self, env) -> None:
        """The diagnostics and the observation of a period numpy ran: the C code goes on from
        them (it writes the active rigs only)."""
        self.theta_ddot[:] = env.theta_ddot
        self.x_ddot[:] = env.x_ddot
        self.applied_force_n[:] = env.applied_force_n
        self.true_state[:] = env.observation_array()
        self.given_obs = env.observation_array()

    @property
    def periods(self) -> int:
        """Periods whose guard and command the glue did (since it was built)."""
        return int(self.context.periods)

    def command(self, u: np.ndarray) -> bool:
        """The guard's forces for commands ``u`` (N,) into :attr:`force` and ``ctrl``; False
        (nothing written) where numpy's guard must run this period."""
        self.u[:] = u
        return not self._command(self.at)

    def disturb(self, t: float, dd: np.ndarray | None) -> None:
        """The active disturbed rigs' hinge torques at ``t`` [s] (``dd``: their disturbance
        values; ``None``: the paper's, computed here)."""
        if dd is None:
            self._disturb(self.at, t, None)
        else:
            self._dd[:] = dd  # copied into the buffer the C code knows: no address per call
            self._disturb(self.at, t, self._dd_at)

    def after_step(self) -> bool:
        """After a period's only physics step: its diagnostics, then True where a warning
        changed (:meth:`observe` is then the caller's, after its check), else the
        observation into :attr:`true_state` and the period counts."""
        return bool(self._after(self.at))

    def diagnose(self) -> None:
        """The first physics step's diagnostics of the active rigs."""
        self._diagnose(self.at)

    def warnings_changed(self) -> bool:
        """Whether the warning record changed since the last look."""
        return bool(self._warnings_changed(self.at))

    def observe(self) -> None:
        """The true state into :attr:`true_state`, and the active rigs' period counts."""
        self._observe(self.at)
