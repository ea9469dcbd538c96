"""A batch lane's periods in one C loop, without the interpreter: :class:`LaneLoop`.

A lane of :func:`ftsmc.experiment.batch_runner.run_batch` steps its rigs a control period at a
time: the batch controller's compiled step, the record, the batch env's glue around MuJoCo's
batched step, the sensor chain. With two lanes on two cores, each lane's Python (some 40 us of
a 128-rig period, the compiled law's arithmetic half of it) holds the interpreter while the
other lane's may wait for it. Here a block of periods (up to a progress report, a run's end)
runs in one C call that lets the interpreter go (:mod:`.lane_loop_source`): the controller's
kernel through its function pointer, the record's row, the guard, the theta disturbance,
``mj_step`` on each running rig's own model and data (MuJoCo's batched step is one
``mj_step`` per simulation, bit for bit), the diagnostics, the observation and the sensor
chain's sample and delays, with the Python loop's floats.

Between blocks, what a block did is written back (:meth:`LaneLoop.run`): the law's state,
flags and internals, the guards' last forces and counters, the period counts, the diagnostics,
the observation and the batch's period. The rigs' states live in their own data while blocks
run. Each block begins by copying them into the batch's simulations (``mj_getState`` of the
integration state, what MuJoCo's batch keeps per simulation; 23 us for 128 rigs here), so
that the batch holds the state the block began with; a period of Python's copies the latest
there first, and the next block takes the batch's back (``mj_setState``).

Who has it (:func:`lane_loop`, else the reason): an FTSMC law or the swing-up supervisor on
its compiled step (neither it nor the batch env with a method replaced on the instance), a
lane whose MuJoCo batch steps on one thread (on more, MuJoCo's threads beat one C loop), the
batch glue on, a theta disturbance that is the paper's or of time alone, sensors that are
plain or on the chain's compiled sample with per-rig delays (or none). Python runs every
period the C loop does not begin (a refused command, a soft rail stop, a run's end, a refill
of the sensors' noise) and any block in which a MuJoCo warning rose, again from its start,
from the state the batch holds.
"""

from __future__ import annotations

import ctypes
from functools import cache

import numpy as np

from ftsmc.compiled.c_source import ctypes_fields

from .lane_loop_source import FIELDS

__all__ = ["LaneLoop", "lane_loop", "replaced_reason"]

_L, _P = ctypes.c_long, ctypes.c_void_p


class _Context(ctypes.Structure):
    """``lane`` of :mod:`.lane_loop_source`, from the same field list."""

    _fields_ = ctypes_fields(FIELDS)


@cache
def _functions():
    from ftsmc.compiled.build import load_library

    from .lane_loop_source import SOURCE

    lib = load_library(SOURCE)  # lets the interpreter go: the other lane runs meanwhile
    run_block, sync = lib.run_block, lib.sync_states
    run_block.restype, sync.restype = _L, None
    run_block.argtypes = [ctypes.POINTER(_Context), _L, _L]
    sync.argtypes = [ctypes.POINTER(_Context), _L]
    return run_block, sync


@cache
def _state_functions() -> tuple[int, int]:
    """The addresses of ``mj_getState`` and ``mj_setState`` in the library the bindings
    loaded (as :func:`ftsmc.experiment.native_loop.mj_step_address` finds ``mj_step``)."""
    from .native_loop import mujoco_library

    library = mujoco_library()
    return (ctypes.cast(library.mj_getState, _P).value,
            ctypes.cast(library.mj_setState, _P).value)


def lane_loop(loop) -> tuple[LaneLoop | None, str | None]:
    """``(lane, None)`` where the lane ``loop`` (a ``batch_runner._BatchLoop`` just reset) can
    run its periods in C, else ``(None, reason)``."""
    from ftsmc.batch import BatchFTSMC
    from ftsmc.batch_swingup import BatchSwingUp
    from ftsmc.compiled.build import KernelUnavailable
    from ftsmc.envs.vector_disturbance import TIME_ONLY

    env, ctrl = loop.env, loop.ctrl
    if type(ctrl) not in (BatchFTSMC, BatchSwingUp):
        return None, "not an FTSMC law or the swing-up supervisor"
    if ctrl.kernel is None:
        return None, f"the controller's step is not compiled ({ctrl.kernel_status})"
    reason = replaced_reason(loop)
    if reason is not None:
        return None, reason
    if env.nthread != 1:  # its threads would step the rigs faster than one C loop
        return None, f"MuJoCo's batch on {env.nthread} threads (the C loop is one)"
    binding = env.native_binding()
    glue = binding.glue
    if glue is None:
        return None, f"no batch glue ({env.glue_reason})"
    if env.theta_disturbed and not glue.paper and not all(
            isinstance(e.disturbance, TIME_ONLY) for e in env.envs):
        return None, "a theta-channel disturbance of the state other than the paper's"
    chain = env.sensors
    if not chain.plain:
        if chain.sample_kernel() is None:
            return None, f"the sensors' sample is not compiled ({chain.kernel_status})"
        line = chain.delay_line
        if line is not None and line.steps != 0:
            return None, "one delay line for every rig"
    if len({id(e.mj_data) for e in env.envs}) != env.n:
        return None, "rigs that share their data"
    try:
        return LaneLoop(loop, binding), None
    except (KernelUnavailable, TypeError) as exc:
        return None, f"{type(exc).__name__}: {exc}"


def replaced_reason(loop) -> str | None:
    """Why not, where the lane's controller or batch env has a method replaced on the
    instance (whoever replaced it wants it called; looked at again when the lane starts)."""
    replaced = [name for obj, names in ((loop.ctrl, ("compute", "compute_cart_pole",
                                                     "internals")),
                                        (loop.env, ("step_array",)))
                for name in names if name in vars(obj)]
    return f"a method replaced on the instance ({', '.join(replaced)})" if replaced else None


class LaneLoop:
    """The C periods of one lane (:func:`lane_loop`), on its batch env's ``binding``
    (:meth:`~ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum.native_binding`)."""

    def __init__(self, loop, binding):
        import mujoco

        from .native_loop import data_address, mj_step_address

        self._fn, self._sync = _functions()
        self.loop, self.env, self.ctrl = loop, loop.env, loop.ctrl
        env = self.env
        self._binding = binding
        self.n = n = env.n
        self._keep: list = []
        c = self.context = _Context()
        self._at = ctypes.byref(c)
        rigs = [e.native_binding() for e in env.envs]
        c.mj_step = mj_step_address()
        c.get_state, c.set_state = _state_functions()
        sig = int(mujoco.mjtState.mjSTATE_INTEGRATION)
        rows = binding.batch.state
        if rows.dtype != np.float64 or not rows.flags.c_contiguous \
                or rows.shape != (n, mujoco.mj_stateSize(rigs[0].model, sig)):
            raise TypeError("the batch's states are not contiguous rows of the integration "
                            "state")
        c.rows, c.state_size, c.state_sig = rows.ctypes.data, rows.shape[1], sig
        c.behind = 1
        c.n = n
        c.models = self._table([r.model._address for r in rigs])
        c.datas = self._table([r.data._address for r in rigs])
        for name, attr in (("qpos", "qpos"), ("qvel", "qvel"), ("ctrl", "ctrl"),
                           ("qfrc", "qfrc_applied"), ("qacc", "qacc"),
                           ("actuator_force", "actuator_force")):
            setattr(c, name, self._table([data_address(attr, getattr(r, attr))
                                          for r in rigs]))
        counts = [r.warnings.counts for r in rigs]
        c.warnings = self._table([a.ctypes.data for a in counts])
        if any(a.dtype != np.int32 or a.ndim != 1 or a.strides[0] % 4 for a in counts):
            raise TypeError("mjData.warning.number is not an int32 view")
        c.n_warnings, c.warning_stride = len(counts[0]), counts[0].strides[0] // 4
        c.qx, c.qth, c.vx, c.vth, c.actuator = binding.addresses
        c.dt, c.h, c.substeps = env.dt, binding.physics_timestep_s, binding.substeps
        self._active = self._array(np.zeros(n, dtype=np.uint8), np.uint8)
        c.active = self._active.ctypes.data
        self._controller(c, self.ctrl, loop)
        self._guard_and_plant(c, env)
        self._sensors(c, env.sensors)
        self._record(c, loop)
        #: Whether the rigs' own data are ahead of the batch's simulations (a block ran
        #: since); ``context.behind``: whether they are behind (a Python period ran since).
        self._ahead = False
        #: Periods run here, and blocks run again in Python (a MuJoCo warning rose).
        self.periods = 0
        self.aborted = 0
        self._python_until = 0  # the end of a block Python runs again

    # -- setting up ------------------------------------------------------------------------

    def _array(self, values, dtype=np.float64) -> np.ndarray:
        array = np.ascontiguousarray(values, dtype=dtype)
        self._keep.append(array)
        return array

    def _table(self, addresses) -> int:
        return self._array(np.asarray(addresses, dtype=np.uintp), np.uintp).ctypes.data

    def _controller(self, c: _Context, ctrl, loop) -> None:
        from ftsmc.batch_swingup import BatchSwingUp
        from ftsmc.compiled import law_kernel, supervisor_kernel

        kernel = ctrl.kernel
        self._supervised = isinstance(ctrl, BatchSwingUp)
        arguments = (supervisor_kernel.ARGUMENTS if self._supervised
                     else law_kernel.ARGUMENTS)
        compiled = kernel.compiled
        self._kernel = kernel  # its constant arrays, read in place
        address, ins, strides, inputs = compiled.binding()
        names = [name for name, _array, _boolean in inputs[:len(arguments)]]
        if tuple(names) != arguments:
            raise TypeError(f"the controller kernel's arguments are {names}")
        n, n_args = self.n, len(arguments)
        self._n_state = n_state = len(self._state_rows())
        c.law, c.n_args, c.n_state = address, n_args, n_state
        c.count_floored = int(not self._supervised)
        self._scalars = self._array(np.zeros(1))
        self._obs = self._array(np.zeros((4, n)))
        self._state_in = self._array(np.zeros((n_state, n)))
        c.scalars, c.obs, c.state_in = (a.ctypes.data for a in
                                        (self._scalars, self._obs, self._state_in))
        ins[0], strides[0] = self._scalars.ctypes.data, 0
        for j in range(n_args - 4):  # the observation's rows (theta, theta', x, x')
            ins[1 + j], strides[1 + j] = self._obs.ctypes.data + 8 * n * j, 1
        tables = self._array(loop.tables)
        c.tables, c.horizon, c.n_tables = tables.ctypes.data, loop.horizon, len(tables)
        c.ref_index = self._array(loop.ref_index, np.int64).ctypes.data
        self._ref_rows = self._array(np.zeros((3, n)))
        c.ref_rows = self._ref_rows.ctypes.data
        for j in range(3):
            if len(tables) == 1:  # run_block points these into the table, period by period
                strides[n_args - 3 + j] = 0
            else:
                ins[n_args - 3 + j] = self._ref_rows.ctypes.data + 8 * n * j
                strides[n_args - 3 + j] = 1
        strides[n_args:n_args + n_state] = 1
        self._ins = self._array(ins, np.uintp)
        c.law_ins = self._ins.ctypes.data
        c.law_strides = self._array(strides, ctypes.c_long).ctypes.data
        n_float, n_bool = compiled.n_float, compiled.n_bool
        self._out_f = [self._array(np.zeros((n_float, n))) for _ in range(2)]
        self._out_b = [self._array(np.zeros((n_bool, n), dtype=np.uint8), np.uint8)
                       for _ in range(2)]
        c.out_f0, c.out_f1 = (a.ctypes.data for a in self._out_f)
        c.out_b0, c.out_b1 = (a.ctypes.data for a in self._out_b)
        self._floored = self._array(np.zeros(n, dtype=np.int64), np.int64)
        c.floored = self._floored.ctypes.data
        internals = ctrl.internal_fields
        c.s_row = 1 + n_state + internals.index("s")
        c.mode_row = 1 + n_state + internals.index("mode") if self._supervised else -1

    def _state_rows(self) -> list:
        """The controller's state as its compiled step's state arguments, in input order."""
        if self._supervised:
            return self._kernel.feedback(*self.ctrl.values())
        return list(self.ctrl.values()[0])

    def _guard_and_plant(self, c: _Context, env) -> None:
        n, guard = self.n, env.guard
        c.force_limit, c.soft_limit, c.max_step = (
            self._array(a).ctypes.data for a in (guard.force_limit_n, guard.soft_rail_limit_m,
                                                 guard.max_step_n))
        c.is_rate_limited = int(guard.rate_limited)
        self._last_force = self._array(np.zeros(n))
        self._clamped, self._rate_limited, self._steps = (
            self._array(np.zeros(n, dtype=np.int64), np.int64) for _ in range(3))
        c.last_force, c.clamped = self._last_force.ctypes.data, self._clamped.ctypes.data
        c.rate_limited, c.steps = self._rate_limited.ctypes.data, self._steps.ctypes.data
        self._force, self._theta_ddot, self._x_ddot, self._applied = (
            self._array(np.zeros(n)) for _ in range(4))
        c.force, c.theta_ddot = self._force.ctypes.data, self._theta_ddot.ctypes.data
        c.x_ddot, c.applied_force = self._x_ddot.ctypes.data, self._applied.ctypes.data
        c.disturbed = self._array(env.disturbed_mask, np.uint8).ctypes.data
        binding = self._binding
        c.m_xx, c.mxx_jp, c.ml = (self._array(a).ctypes.data for a in binding.inertia)
        # 0: none; 1: the paper's (computed in C); 2: time-only values, given per block
        c.dist_kind = 0 if not env.theta_disturbed else 1 if binding.glue.paper else 2
        # a block is at most a progress report's periods long (batch_runner's ends)
        periods = max(1, self.loop.horizon // _progress_reports()) + 1 if c.dist_kind == 2 \
            else 0
        self._dd = self._array(np.zeros((periods, binding.substeps, n)))
        c.dd = self._dd.ctypes.data

    def _sensors(self, c: _Context, chain) -> None:
        n = self.n
        c.plain = int(chain.plain)
        self._chain = None
        if chain.plain:
            return
        sample = chain.sample_kernel()
        self._chain, self._sample = chain, sample
        address, ins, strides, inputs = sample.compiled.binding()
        c.chain = address
        self._chain_true = self._array(np.zeros((4, n)))
        self._chain_noise = self._array(np.zeros((4, n)))
        self._est_in = self._array(np.zeros((4, n)))
        c.chain_true, c.chain_noise = self._chain_true.ctypes.data, self._chain_noise.ctypes.data
        c.est_in = self._est_in.ctypes.data
        for j in range(4):
            ins[j], strides[j] = self._chain_true.ctypes.data + 8 * n * j, 1
        c.noisy = int(sample.has_noise)
        if sample.has_noise:
            for j in range(4):
                ins[4 + j], strides[4 + j] = self._chain_noise.ctypes.data + 8 * n * j, 1
        c.est_at = (8 if sample.has_noise else 4) if sample.has_estimates else -1
        if sample.has_estimates:
            strides[c.est_at:c.est_at + 4] = 1
        self._chain_ins = self._array(ins, np.uintp)
        c.chain_ins = self._chain_ins.ctypes.data
        c.chain_strides = self._array(strides, ctypes.c_long).ctypes.data
        rows = 8 if sample.has_estimates else 4
        self._chain_out = [self._array(np.zeros((rows, n))) for _ in range(2)]
        c.chain_out0, c.chain_out1 = (a.ctypes.data for a in self._chain_out)
        block = chain.noise_block
        if block.dtype != np.float64 or not block.flags.c_contiguous:
            raise TypeError("the chain's noise is not a contiguous float64 block")
        c.noise_block, c.noise_len = block.ctypes.data, block.shape[1]
        ring = chain.delay_ring()
        self._history = None
        if ring is not None:
            history, _pushes, delays = ring
            self._history = self._array(np.zeros_like(history))
            c.history, c.depth = self._history.ctypes.data, history.shape[0]
            c.delay = self._array(delays, np.int64).ctypes.data

    def _record(self, c: _Context, loop) -> None:
        from .batch_runner import _FORCE, _MODE, _S, _THETA_DDOT, _U_RAW

        rec = loop.rec
        if rec.dtype != np.float64 or not rec.flags.c_contiguous:
            raise TypeError("the lane's record is not a contiguous float64 array")
        c.rec, c.n_cols = rec.ctypes.data, rec.shape[1]
        c.col_force, c.col_u, c.col_s, c.col_theta_ddot = _FORCE, _U_RAW, _S, _THETA_DDOT
        c.col_mode = _MODE if self._supervised else -1

    # -- running ---------------------------------------------------------------------------

    def can_run(self, k: int) -> bool:
        """Whether period ``k`` can be this loop's: not in a block Python runs again, some rig
        still running, the glue's path (the batch's disturbed rigs on one clock)."""
        return k >= self._python_until and self.env.any_active and self.env.glued

    def run(self, k0: int, k_end: int) -> int:
        """Periods ``k0`` .. ``k_end - 1`` (at most) in C; the periods done, whose work is
        written back. 0: the next period is Python's (:meth:`before_python` first)."""
        env, guard, c = self.env, self.env.guard, self.context
        if c.dist_kind == 2:
            k_end = min(k_end, k0 + len(self._dd))
            self._binding.disturbance_values(k0, self._dd[:k_end - k0])
        self._active[...] = env.active
        self._obs[...] = env.observation_array()
        self._state_in[...] = self._state_rows()
        self._last_force[...] = guard.last_force_n
        self._clamped[...] = guard.counters["clamped"]
        self._rate_limited[...] = guard.counters["rate_limited"]
        self._steps[...] = env.steps
        self._theta_ddot[...] = env.theta_ddot
        self._x_ddot[...] = env.x_ddot
        self._applied[...] = env.applied_force_n
        self._floored[...] = 0
        chain = self._chain
        if chain is not None:
            c.noise_index = chain.noise_index
            if self._sample.has_estimates:
                self._est_in[...] = chain.estimates
            if self._history is not None:
                history, pushes, _delays = chain.delay_ring()
                self._history[...] = history
                c.pushes = pushes
        c.physics_s = 0.0
        done = int(self._fn(self._at, k0, k_end))
        env.physics_time_s += c.physics_s
        if c.status == 2:  # a warning rose: the block is Python's, from its start
            self._ahead = False
            self._python_until = k_end
            self.aborted += 1
            return 0
        if done == 0:
            return 0
        self._ahead = True
        self.periods += done
        self._commit_controller(c.cur)
        guard.last_force_n[...] = self._last_force
        guard.counters["clamped"][...] = self._clamped
        guard.counters["rate_limited"][...] = self._rate_limited
        if chain is not None:
            chain.noise_index = c.noise_index
            if self._sample.has_estimates:
                chain.estimates = list(self._chain_out[c.chain_cur][4:8].copy())
            if self._history is not None:
                chain.delay_ring()[0][...] = self._history
                chain.set_pushes(c.pushes)
        env.took_periods(done, self._obs, self._theta_ddot, self._x_ddot, self._applied,
                         self._steps)
        return done

    def _commit_controller(self, cur: int) -> None:
        """The controller's state, flags and internals after the block's last period."""
        out_f, out_b = self._out_f[cur].copy(), self._out_b[cur].astype(bool)
        ctrl = self.ctrl
        if self._supervised:
            _u, saturated, state, law_values, internals = self._kernel.unpack(out_f, out_b)
            ctrl.set_step(saturated, state, law_values, internals)
            return
        _u, saturated, _floored, state, internals = self._kernel.unpack(out_f, out_b)
        ctrl.set_values(state, saturated, ctrl.b_guard_count + self._floored, internals)

    def before_python(self) -> None:
        """Before a period the Python loop runs: the rigs' states into the batch."""
        if self._ahead:
            self._sync(self._at, 1)
            self._ahead = False
        self.context.behind = 1


def _progress_reports() -> int:
    from .batch_runner import PROGRESS_REPORTS

    return PROGRESS_REPORTS
