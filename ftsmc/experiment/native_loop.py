"""The closed loop's periods in one C loop, for the usual single run on the MuJoCo rig: the
swing-up supervisor with its FTSMC law, the guard, the sensor chain (encoders, velocity
estimators, noise, delay), the disturbances, the physics and the row of every period, with the
floats of the Python loop (:func:`ftsmc.experiment.runner._step_loop`) bit for bit.

:func:`native_loop` says whether a run can have it (and if not, why) and builds it: the
supervisor's step and the sensor chain's sample are the traced kernels of
:mod:`ftsmc.compiled` for one instance, called from the loop of :mod:`.native_loop_source`
through their function pointers, and ``mj_step`` is MuJoCo's own on the rig's model and data.
:meth:`NativeLoop.run` runs a block of periods and then writes what the block did back into
the Python objects (the plant's clock, the guard's memory and counters,
the chain's estimates, the supervisor's and its law's state), so that between two blocks
everything reads as after the Python loop's periods: an interrupt, the summary, the events and
a Python period that goes on from there (the loop's last period, a stop, a refused command)
see the same objects.

Why: a Python period costs some 10-15 us of interpreter work around a 2-3 us ``mj_step`` (the
supervisor's float step, the guard, the chain, the observation, the row); here the period is
the physics and under a microsecond more (``ftsmc bench``'s ``step_split``).
"""

from __future__ import annotations

import ctypes
import os
from functools import cache

import numpy as np

from ftsmc.compiled.c_source import ctypes_fields

from .native_loop_source import FIELDS

__all__ = ["MIN_STEPS", "NativeLoop", "data_address", "mj_step_address", "mujoco_library",
           "native_loop"]

#: Runs shorter than this many periods keep the Python loop: tracing the supervisor for one
#: instance costs some 10-20 ms a process, what the native loop spares over 1000-2000 periods.
MIN_STEPS = 2000

_OBS = ("theta", "theta_dot", "x", "x_dot")
_L, _P = ctypes.c_long, ctypes.c_void_p


class _Context(ctypes.Structure):
    """``loop_context`` of :mod:`.native_loop_source`, from the same field list."""

    _fields_ = ctypes_fields(FIELDS)


@cache
def mujoco_library() -> ctypes.CDLL:
    """MuJoCo's library as the Python bindings loaded it (the one mapped into this process:
    opening it again gives the same handle, so the same code and the same global state as the
    bindings' calls)."""
    import mujoco  # noqa: F401 - its bindings load the library

    from ftsmc.compiled.build import KernelUnavailable

    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split(maxsplit=5)[-1].strip() for line in maps if "libmujoco.so" in line}
    except OSError as exc:
        raise KernelUnavailable(f"cannot see which MuJoCo library is loaded: {exc}") from exc
    paths = {p for p in paths if os.path.isabs(p)}
    if len(paths) != 1:
        raise KernelUnavailable(f"not one MuJoCo library loaded: {sorted(paths)}")
    try:
        return ctypes.CDLL(paths.pop())
    except OSError as exc:
        raise KernelUnavailable(f"MuJoCo's library does not open: {exc}") from exc


def mj_step_address() -> int:
    """The address of MuJoCo's ``mj_step`` in the library the Python bindings loaded."""
    return ctypes.cast(mujoco_library().mj_step, _P).value


def data_address(name: str, view: np.ndarray) -> int:
    """Where an mjData array lies, for the loop to read and write it in place."""
    if view.dtype != np.float64 or not view.flags.c_contiguous:
        raise TypeError(f"mjData.{name} is not a contiguous float64 view")
    return view.ctypes.data


@cache
def _run_periods():
    from ftsmc.compiled.build import load_library

    from .native_loop_source import SOURCE

    fn = load_library(SOURCE).run_periods
    fn.restype = _L
    fn.argtypes = [ctypes.POINTER(_Context), _L, _L, _P, _P]
    return fn


def _reason(env, controller, reference, layout, buffer) -> str | None:
    """Why this run keeps the Python loop, or None."""
    from ftsmc.compiled.build import kernels_enabled

    if not kernels_enabled():
        return "compiled kernels are off (FTSMC_KERNEL=0)"
    if layout.n_steps < MIN_STEPS:
        return f"a run of fewer than {MIN_STEPS} periods"
    if type(env).__name__ != "MujocoCartPendulum":
        return "not the MuJoCo rig"  # (without importing MuJoCo for an analytic plant)
    from ftsmc.envs.mujoco_rig import MujocoCartPendulum
    from ftsmc.envs.safety import SafetyGuard
    from ftsmc.laws import FTSMCLaw
    from ftsmc.models import ReducedPendulumModel
    from ftsmc.references import Constant, Sinusoid
    from ftsmc.swingup import SwingUpSupervisor

    if type(env) is not MujocoCartPendulum:
        return "not the MuJoCo rig"
    if env.disturbed:
        reason = _disturbance_reason(env)
        if reason is not None:
            return reason
    if type(env.guard) is not SafetyGuard:
        return "not the rig's own guard"
    replaced = [name for obj, names in ((env, ("step",)), (env.guard, ("filter",)),
                                        (controller, ("compute_cart_pole", "internals")))
                for name in names if name in vars(obj)]
    if vars(env).get("_guard_filter") != env.guard.filter:  # the plant's bound filter
        replaced.append("_guard_filter")
    if replaced:
        return f"a method replaced on the instance ({', '.join(replaced)})"
    if type(controller) is not SwingUpSupervisor or not isinstance(controller.law, FTSMCLaw):
        return "not the swing-up supervisor with an FTSMC law"
    if type(reference) not in (Constant, Sinusoid):
        return "a reference other than a constant or a sinusoid"
    if layout.obs_names != _OBS or layout.command != "force_n":
        return "another observation or command"
    if layout.model is not None and (type(layout.model) is not ReducedPendulumModel
                                     or layout.accel_key != "theta_ddot"):
        return "a nominal model other than the reduced pendulum"
    if buffer.row_sinks:
        return "a sink that takes rows one by one"
    return None


def _time_only(disturbance) -> bool:
    """Whether ``disturbance`` is a function of time alone (one of the built-in waves, the
    seeded noise, or a sum of them): its values can be taken ahead, at the physics steps'
    times."""
    from ftsmc.disturbances import Impulse, Square, Step, Sum, Triangle, WhiteNoise

    if type(disturbance) is Sum:
        return all(_time_only(term) for term in disturbance.terms)
    return type(disturbance) in (Triangle, Square, Step, Impulse, WhiteNoise)


def _disturbance_reason(env) -> str | None:
    """Why the rig's disturbances keep the Python loop, or None."""
    from ftsmc.disturbances import NoDisturbance, PaperPendulumDisturbance

    options = env.options.disturbances
    if any(callable(getattr(options, name)) for name in options.FORCE_NAMES):
        return "a disturbance force given as a function of time"
    theta = env.disturbance
    if type(theta) is not NoDisturbance and not (_time_only(theta)
                                                 or type(theta) is PaperPendulumDisturbance):
        return f"a disturbance of the state other than the paper's ({type(theta).__name__})"
    return None


def native_loop(env, controller, reference, layout, buffer):
    """``(loop, None)`` where this run can have the native loop, else ``(None, reason)``."""
    from ftsmc.compiled import kernel_or_reason

    reason = _reason(env, controller, reference, layout, buffer)
    if reason is not None:
        return None, reason
    loop, status = kernel_or_reason(NativeLoop, env, controller, reference, layout)
    return (loop, None) if loop is not None else (None, status)


class NativeLoop:
    """The native periods of one run (:func:`native_loop`); built after the controller's and
    the plant's reset, it starts from their state."""

    def __init__(self, env, controller, reference, layout):
        from ftsmc.batch_swingup import BatchSwingUp

        batch = BatchSwingUp([controller])
        if batch.kernel is None:
            from ftsmc.compiled.build import KernelUnavailable

            raise KernelUnavailable(batch.kernel_status)
        self._fn = _run_periods()
        self.env, self.controller = env, controller
        self._keep = [batch]  # the kernels' constant arrays, read in place
        c = self.context = _Context()
        self._n_fields = len(layout.fields)
        self._plant(c, env)
        self._supervisor(c, batch.kernel, controller)
        self._chain(c, env)
        self._reference(c, reference)
        self._model(c, layout)
        c.stop_before = env.max_steps  # the plant's last period is Python's (its LAST step)

    # -- setting up ------------------------------------------------------------------------

    def _array(self, values, dtype=np.float64) -> np.ndarray:
        array = np.ascontiguousarray(values, dtype=dtype)
        self._keep.append(array)
        return array

    def _plant(self, c: _Context, env) -> None:
        rig = self._rig = env.native_binding()
        c.mj_step, c.model, c.data = mj_step_address(), rig.model._address, rig.data._address
        for name in ("qpos", "qvel", "qacc", "ctrl", "actuator_force"):
            setattr(c, name, data_address(name, getattr(rig, name)))
        counts = rig.warnings.counts
        if counts.dtype != np.int32 or counts.ndim != 1 or counts.strides[0] % 4:
            raise TypeError("mjData.warning.number is not an int32 view")
        base = self._array(rig.warnings.baseline, np.int32)
        c.warnings, c.warnings_base = counts.ctypes.data, base.ctypes.data
        c.n_warnings, c.warning_stride = len(counts), counts.strides[0] // 4
        c.qx, c.qth, c.vx, c.vth = rig.q_x, rig.q_theta, rig.v_x, rig.v_theta
        c.actuator, c.substeps, c.dt = rig.actuator, rig.substeps, rig.control_timestep_s
        self._diag_first = self._array(np.zeros(3))
        c.diag_first = self._diag_first.ctypes.data
        guard = env.guard
        c.force_limit, c.max_step = guard.force_limit_n, guard.max_step_n
        c.soft_limit, c.last_force = guard.soft_rail_limit_m, guard.last_force_n
        c.clamped, c.rate_limited = guard.counters["clamped"], guard.counters["rate_limited"]
        c.steps = rig.steps
        self.obs = self._array(np.zeros(4))
        c.obs = self.obs.ctypes.data
        self._disturbances(c, env, rig)

    def _disturbances(self, c: _Context, env, rig) -> None:
        from ftsmc.disturbances import PaperPendulumDisturbance

        c.disturbed = int(env.disturbed)
        self._time_disturbance = None
        if not env.disturbed:
            return
        for name in ("qfrc_applied", "xfrc_applied"):
            setattr(c, name, data_address(name, getattr(rig, name)))
        options = env.options.disturbances
        c.cart_force = float(options.disturbance_cart_force_n)
        c.pole_force = float(options.disturbance_pole_force_n)
        c.pole_torque = float(options.disturbance_pole_torque_nm)
        c.pole_body, c.h = rig.pole_body, rig.physics_timestep_s
        c.m_xx, c.j_p, c.ml_theta = rig.theta_channel
        theta = rig.theta_disturbance
        c.dist_kind = 0 if theta is None else 2 if type(theta) is PaperPendulumDisturbance \
            else 1
        if c.dist_kind == 1:
            self._time_disturbance = theta

    def _bound(self, compiled, args: np.ndarray, state: np.ndarray | None, n_args: int,
               what: str) -> tuple[int, np.ndarray, np.ndarray]:
        """A compiled step's address, and its input pointers and strides with the arguments
        pointed at ``args`` and the state at ``state``."""
        address, ins, strides, inputs = compiled.binding()
        n_state = 0 if state is None else len(state)
        for j, (_name, array, _boolean) in enumerate(inputs):
            if array is not None:
                continue
            if j < n_args:
                ins[j], strides[j] = args.ctypes.data + 8 * j, 0
            elif j < n_args + n_state:
                ins[j], strides[j] = state.ctypes.data + 8 * (j - n_args), 1
            else:
                raise TypeError(f"{what}'s input {j} is neither an argument nor its state")
        self._keep.append(compiled)
        return address, self._array(ins, np.uintp), self._array(strides, ctypes.c_long)

    def _supervisor(self, c: _Context, kernel, controller) -> None:
        from ftsmc.compiled.supervisor_kernel import ARGUMENTS

        compiled = kernel.compiled
        n_args = len(ARGUMENTS)
        self._sup_state = self._array(controller.flat_state())
        self._sup_args = self._array(np.zeros(n_args))
        c.supervisor, ins, strides = self._bound(compiled, self._sup_args, self._sup_state,
                                                 n_args, "the supervisor")
        c.sup_ins, c.sup_strides = ins.ctypes.data, strides.ctypes.data
        c.sup_args, c.sup_state = self._sup_args.ctypes.data, self._sup_state.ctypes.data
        n_float, n_bool = compiled.n_float, compiled.n_bool
        self._sup_out, self._sup_kept = self._array(np.zeros(n_float)), \
            self._array(np.zeros(n_float))
        self._sup_flags = self._array(np.zeros(n_bool), np.uint8)
        self._sup_kept_flags = self._array(np.zeros(n_bool), np.uint8)
        c.sup_out, c.sup_flags = self._sup_out.ctypes.data, self._sup_flags.ctypes.data
        c.sup_kept, c.sup_kept_flags = (self._sup_kept.ctypes.data,
                                        self._sup_kept_flags.ctypes.data)
        c.n_state, c.n_out, c.n_flags = len(self._sup_state), n_float, n_bool
        c.record_at = 1 + c.n_state
        c.n_record = n_float - c.record_at
        if c.n_record != len(controller.internal_fields):
            raise TypeError("the supervisor's record is not its internal fields")
        self._committed = False

    def _chain(self, c: _Context, env) -> None:
        rig = self._rig
        c.chain, c.has_estimates = None, 0
        self._chain_kernel = None
        if rig.chain is None:
            return
        from ftsmc.envs.sensors import MeasurementChain

        # a twin of two rigs: the chain's arithmetic on arrays, which traces (one rig's is on
        # floats); the loop calls its kernel for one
        twin = MeasurementChain(rig.control_timestep_s, [rig.sensors, rig.sensors])
        kernel = self._chain_kernel = twin.compiled_sample()
        chain = rig.chain
        n_args = 8 if kernel.has_noise else 4  # the true state, then this period's noise
        self._chain_args = self._array(np.zeros(n_args))
        est = chain.estimates if kernel.has_estimates else None
        self._chain_est = self._array([float(v) for v in est] if est is not None else [])
        c.chain, ins, strides = self._bound(
            kernel.compiled, self._chain_args,
            self._chain_est if kernel.has_estimates else None, n_args, "the chain")
        c.noisy = int(kernel.has_noise)
        if kernel.has_noise:
            rows = chain.noise_rows
            if rows.dtype != np.float64 or not rows.flags.c_contiguous or rows.shape[1:] != (4,):
                raise TypeError("the chain's noise rows are not a contiguous (n, 4) array")
            c.noise, c.noise_index, c.noise_len = rows.ctypes.data, chain.noise_index, len(rows)
        line = chain.delay_line
        c.delay_steps = line.steps
        if line.steps:
            self._delay_ring = self._array([[float(v) for v in slot] for slot in line.slots()])
            c.delay_ring, c.delay_index = self._delay_ring.ctypes.data, line.index
        self._chain_out = self._array(np.zeros(kernel.compiled.n_float))
        c.chain_ins, c.chain_strides = ins.ctypes.data, strides.ctypes.data
        c.chain_args, c.chain_out = self._chain_args.ctypes.data, self._chain_out.ctypes.data
        c.chain_est = self._chain_est.ctypes.data if kernel.has_estimates else None
        c.has_estimates = int(kernel.has_estimates)

    @staticmethod
    def _reference(c: _Context, reference) -> None:
        from ftsmc.references import Constant

        if type(reference) is Constant:
            c.ref_kind, c.ref_value = 0, reference.value
        else:
            c.ref_kind = 1
            c.ref_amplitude, c.ref_omega = reference.amplitude, reference.omega_rad_s
            c.ref_phase, c.ref_offset = reference.phase_rad, reference.offset

    @staticmethod
    def _model(c: _Context, layout) -> None:
        c.predicts = int(layout.model is not None)
        if layout.model is None:
            return
        k = layout.model.f_b_constants
        c.two_g_M, c.m_l, c.length = k.two_g_M, k.m_l, k.l
        c.four_thirds_M, c.pole_mass = k.four_thirds_M, k.m
        c.i1, c.i2 = (_OBS.index(key) for key in layout.state_keys)

    # -- running ---------------------------------------------------------------------------

    def start(self, observation) -> None:
        """The observation the first period reads (the plant's reset's)."""
        self.obs[:] = [float(observation[name]) for name in _OBS]

    def run(self, max_rows: int) -> tuple[np.ndarray, np.ndarray, int]:
        """At most ``max_rows`` periods: ``(rows, counts, status)``, the rows ``(n,
        fields)``, the guard's ``(clamped, rate_limited)`` after each ``(n, 2)``, and the
        loop's status (0: all done; 1: the next period is Python's; 2, 3: the plant raises,
        :meth:`raise_plant_error`). The Python objects read as after the last row."""
        rows = np.empty((max_rows, self._n_fields))
        counts = np.empty((max_rows, 2), dtype=np.int64)
        c = self.context
        if self._time_disturbance is not None:
            c.dd_time = self._disturbance_ahead(c, max_rows).ctypes.data
        done = self._fn(ctypes.byref(c), max_rows, self._n_fields, rows.ctypes.data,
                        counts.ctypes.data)
        self._committed = self._committed or done > 0 or c.status in (2, 3)
        self._write_back(c)
        return rows[:done], counts[:done], c.status

    def _disturbance_ahead(self, c: _Context, periods: int) -> np.ndarray:
        """The time-only disturbance at every physics step of the next ``periods`` periods,
        at the times the plant's step computes (``steps dt + i h``)."""
        d, dt, h, sub = self._time_disturbance, c.dt, c.h, c.substeps
        times = [(c.steps + k) * dt + i * h for k in range(periods) for i in range(sub)]
        self._dd = np.array([d(t, 0.0, 0.0, 0.0) for t in times], dtype=np.float64)
        return self._dd

    def _write_back(self, c: _Context) -> None:
        """The block's end state into the plant, the guard, the chain and the controller."""
        env = self.env
        env.advance_clock(c.steps, tuple(self._diag_first.tolist()),
                          physics_ran=c.status in (2, 3))
        guard = env.guard
        guard.last_force_n = c.last_force
        guard.counters["clamped"], guard.counters["rate_limited"] = c.clamped, c.rate_limited
        chain = self._rig.chain
        if chain is not None:
            if self._chain_kernel.has_estimates:
                chain.estimates = self._chain_est.tolist()
            if c.noisy:
                chain.noise_index = c.noise_index
            if c.delay_steps:
                chain.delay_line.load([tuple(slot) for slot in self._delay_ring.tolist()],
                                      c.delay_index)
        if self._committed:
            kept = self._sup_kept.tolist()
            self.controller.set_flat_state(kept[1:c.record_at], self._sup_kept_flags[0],
                                           kept[c.record_at:])

    def refill_noise(self) -> None:
        """The chain's next rows of noise (the loop returned with status 4 for them)."""
        self._rig.chain.refill_noise()
        self.context.noise_index = self._rig.chain.noise_index

    def time_step(self):
        """The plant's ``TimeStep`` before the next period (``MID``, its observation)."""
        import dm_env

        from ftsmc.envs.mujoco_rig import _observation

        return dm_env.TimeStep(dm_env.StepType.MID, 0.0, 1.0, _observation(*self.obs.tolist()))

    def raise_plant_error(self, status: int) -> None:
        """What the plant's ``step`` raises after a MuJoCo warning (2) or a non-finite state
        (3), from its own methods (the plant counts as stopped)."""
        self.env.fail_after_physics(warning=status == 2)
