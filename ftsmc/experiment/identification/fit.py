"""The fit: rollout tracking error of the MuJoCo rig against logged runs, with ``mujoco.sysid``.

Each log is cut into chunks of ``chunk_s``; each chunk is replayed open loop on the candidate
model from the measured state at its start (positions as logged, velocities from a
Savitzky-Golay derivative of the positions, which is non-causal and so free of the lag of an
on-line velocity estimate) with the logged force passed through the motor map and delayed by
``delay_s`` (:mod:`.parameters`). The residual is the measured minus the replayed cart
position and pole angle, each divided by its spread over the logs. ``mujoco.sysid.optimize``
minimises it (MuJoCo's box-bounded Gauss-Newton / Levenberg-Marquardt with finite-difference
Jacobians, ``x_scale="jac"``); the 95 % intervals are a jackknife over chunks from the
Jacobian at the optimum (:mod:`.intervals`). Each chunk's start state (cart and pole positions
and velocities) is a nuisance of the fit: the residual loses its least-squares part along the
replay's sensitivities to that state (variable projection, linearised), so the errors of a start
state read from quantised, noisy positions do not bias the damping or the delay. Short chunks
keep the problem smooth (a long open-loop replay of a swinging pendulum drifts away on any model
error) and start every chunk near measured data.

The fit starts from an equation-error least-squares estimate (:mod:`.start`), which also
picks the delay among whole control steps; the delay is then fitted with the rest as a
continuous parameter: a fractional delay linearly interpolates the zero-order-hold force, which
is the force averaged over each step.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from mujoco import sysid
from scipy.signal import savgol_filter

from ftsmc.errors import ConfigError
from ftsmc.params import Options, param

from .intervals import chunk_jackknife_intervals
from .logdata import RunLog
from .parameters import BY_NAME, PARAMETERS, actuator_force, apply_physical
from .start import equation_error_start

__all__ = ["DEFAULT_FIT", "FitOptions", "FitResult", "Problem", "fit"]

#: Parameters fitted by default (the gain needs a known mass: see :mod:`.parameters`).
DEFAULT_FIT = ("cart_mass_kg", "pole_mass_kg", "pole_length_m", "cart_damping_ns_m",
               "cart_friction_n", "pivot_damping_nms_rad", "force_offset_n",
               "force_deadband_n", "delay_s")
_PHYSICAL = ("cart_mass_kg", "pole_mass_kg", "pole_length_m", "cart_damping_ns_m",
             "cart_friction_n", "pivot_damping_nms_rad")


@dataclass(frozen=True)
class FitOptions(Options):
    """How to fit.

    fit : names of the parameters to fit (the others stay at ``start``);
    start : start values overriding :data:`~.parameters.PARAMETERS` (also the fixed values);
    known_cart_mass_kg : a weighed cart: fixes the cart mass and frees the motor gain;
    chunk_s : replay length [s]; skip_s : time skipped at the start of each log [s];
    max_iters : iteration cap; time_limit_s : wall-clock cap of the optimisation [s];
    max_delay_s : largest delay tried [s]; ftol : the fit has converged when the objective fell
    by less than this fraction over the last two iterations; progress : show a progress bar.
    """

    fit: tuple[str, ...] = DEFAULT_FIT
    start: dict = field(default_factory=dict)
    known_cart_mass_kg: float | None = param(
        None, "weighed cart mass (fixes it, frees the motor gain)", "kg", low=0.2, high=10.0,
        optional=True, key="--cart-mass-kg")
    chunk_s: float = param(1.0, "replay length", "s", low=0.0, low_open=True, high=3600.0)
    skip_s: float = param(0.05, "time skipped at the start of each log", "s", low=0.0,
                          high=3600.0)
    max_iters: int = param(40, "iteration cap", kind="integer", low=1, high=100_000)
    time_limit_s: float = param(90.0, "wall-clock cap of the optimisation", "s", low=0.0,
                                low_open=True, high=86_400.0)
    max_delay_s: float = param(0.02, "largest delay tried", "s", low=0.0, low_open=True,
                               high=1.0)
    ftol: float = param(0.02, "converged when the objective fell by less than this fraction "
                        "over the last two iterations", low=0.0, high=1.0, high_open=True)
    progress: bool = param(True, "show a progress bar", kind="boolean")

    def check(self) -> None:
        """The names and start values come from the parameter table (:data:`.parameters.
        BY_NAME`), not from declarations of this class: checked here, after the fields'."""
        unknown = sorted(set(self.fit) - set(BY_NAME))
        if unknown:
            raise ConfigError("--fit", f"names among {', '.join(BY_NAME)}", unknown[0])
        unknown = sorted(set(self.start) - set(BY_NAME))
        if unknown:
            raise ConfigError("--start", f"names among {', '.join(BY_NAME)}", unknown[0])
        for name, value in self.start.items():
            p = BY_NAME[name]
            if not (isinstance(value, (int, float)) and p.low <= value <= p.high):
                raise ConfigError(f"start.{name}", f"{p.low} <= {name} <= {p.high} [{p.unit}]",
                                  value)

    def free(self) -> tuple[str, ...]:
        """The parameters actually fitted, in vector order."""
        names = set(self.fit)
        if self.known_cart_mass_kg is not None:
            names.discard("cart_mass_kg")
            names.add("force_gain")
        return tuple(p.name for p in PARAMETERS if p.name in names)

    def start_values(self) -> dict[str, float]:
        """Start value of every parameter (fixed ones keep it)."""
        values = {p.name: p.start for p in PARAMETERS}
        values.update({k: float(v) for k, v in self.start.items()})
        if self.known_cart_mass_kg is not None:
            values["cart_mass_kg"] = float(self.known_cart_mass_kg)
        return values


@dataclass
class _Chunk:
    log: RunLog
    start: int  # index of the chunk's first sample in the log
    stop: int  # one past its last sample


class Problem:
    """The chunks of some logs as ``mujoco.sysid`` sequences, with the residual over them.

    ``spec`` is the rig model the parameters are written into; ``scales`` are the spreads
    [m, rad] that normalise the cart and pole residuals.
    """

    def __init__(self, name: str, spec: mujoco.MjSpec, logs: Sequence[RunLog], chunk_s: float,
                 skip_s: float, scales: tuple[float, float], fixed: dict[str, float]):
        self.spec = spec
        self.fixed = dict(fixed)
        self.scales = scales
        self._models: dict[tuple, mujoco.MjModel] = {}
        model = self._compile(fixed)
        self._qx = int(model.joint("slider").qposadr[0])
        self._qth = int(model.joint("hinge").qposadr[0])
        self._sensor_cols = {model.sensor(i).name: int(model.sensor_adr[i])
                             for i in range(model.nsensor)}
        self.chunks: dict[int, _Chunk] = {}
        #: Per chunk (by its control's id): the parameter vector and the orthonormal basis of
        #: its replay's start-state sensitivities (:meth:`_start_state_basis`).
        self._basis: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._control_of_sensors: dict[int, int] = {}
        #: Per log, how its chunks' start velocities were differentiated (_smooth_velocities).
        self.start_velocities: list[dict] = []
        names, states, controls, sensors = [], [], [], []
        for log_index, log in enumerate(logs):
            n = max(2, int(round(chunk_s / log.dt_s)))
            first = int(math.ceil(skip_s / log.dt_s))
            *velocities, how = _smooth_velocities(log)
            self.start_velocities.append(how)
            for start in range(first, len(log.t_s) - n, n):
                stop = start + n + 1
                t = log.t_s[start:stop]
                qpos = np.zeros(model.nq)
                qvel = np.zeros(model.nv)
                qpos[self._qx], qpos[self._qth] = log.x_m[start], log.theta_rad[start]
                qvel[model.joint("slider").dofadr[0]] = velocities[0][start]
                qvel[model.joint("hinge").dofadr[0]] = velocities[1][start]
                state = sysid.create_initial_state(model, qpos, qvel)
                state[0] = t[0]  # mjSTATE_FULLPHYSICS starts with the time
                control = sysid.TimeSeries(t, log.force_n[start:stop, None])
                data = np.zeros((len(t), model.nsensordata))
                for key, values in (("theta", log.theta_rad), ("theta_dot", log.theta_dot_rad_s),
                                    ("x", log.x_m), ("x_dot", log.x_dot_m_s),
                                    ("force", log.force_n)):
                    if key in self._sensor_cols:
                        data[:, self._sensor_cols[key]] = values[start:stop]
                names.append(f"log{log_index} t={t[0]:.2f}s")
                states.append(state)
                controls.append(control)
                sensors.append(sysid.TimeSeries.from_names(t, data, model))
                self.chunks[id(control)] = _Chunk(log, start, stop)
                self._control_of_sensors[id(sensors[-1])] = id(control)
        if not names:
            raise ConfigError("LOG", f"at least one chunk of {chunk_s} s after {skip_s} s",
                              [log.path for log in logs])
        self.sequences = sysid.ModelSequences(name, spec, names, states, controls, sensors)
        self.residual_fn = sysid.build_residual_fn(
            models_sequences=[self.sequences], build_model=self.build_model,
            custom_rollout=self._rollout, modify_residual=self._residual, n_threads=1,
            resample_true=False)
        # The replay errors as they are (the reports' RMS), start-velocity drift included.
        self.raw_residual_fn = sysid.build_residual_fn(
            models_sequences=[self.sequences], build_model=self.build_model,
            custom_rollout=self._rollout, modify_residual=self._raw_residual, n_threads=1,
            resample_true=False)

    def subset(self, count: int):
        """``(sequences, residual_fn)`` of the first ``count`` chunks (for reports)."""
        sequences = self.sequences[:count]
        return sequences, sysid.build_residual_fn(
            models_sequences=[sequences], build_model=self.build_model,
            custom_rollout=self._rollout, modify_residual=self._residual, n_threads=1,
            resample_true=False)

    # -- model ------------------------------------------------------------------------------
    def values(self, params: sysid.ParameterDict) -> dict[str, float]:
        """Every parameter's current value (free ones from ``params``, the rest fixed)."""
        out = dict(self.fixed)
        out.update({name: float(params[name].value[0]) for name in params.keys()})
        return out

    def build_model(self, params: sysid.ParameterDict, spec: mujoco.MjSpec) -> mujoco.MjModel:
        """The compiled rig for ``params`` (cached: a Jacobian revisits the same points)."""
        return self._compile(self.values(params))

    def _compile(self, values: dict[str, float]) -> mujoco.MjModel:
        key = tuple(values.get(n, 0.0) for n in _PHYSICAL)
        model = self._models.get(key)
        if model is None:
            if len(self._models) > 64:
                self._models.clear()
            model = apply_physical(self.spec, values).compile()
            self._models[key] = model
        return model

    # -- rollout and residual ------------------------------------------------------------------
    def _rollout(self, *, models, datas, control_signal, initial_states, param_dicts,
                 rollout_signal_mapping, rollout_state_mapping, ctrl_mapping):
        shifted = []
        for control, params in zip(control_signal, param_dicts, strict=True):
            chunk = self.chunks[id(control)]
            v = self.values(params)
            log = chunk.log
            # The observed trajectory is the state delay_s earlier: the force acts on it later.
            command = np.interp(control.times - v["delay_s"], log.t_s, log.force_n)
            force = actuator_force(command, v["force_gain"], v["force_offset_n"],
                                   v["force_deadband_n"])
            shifted.append(sysid.TimeSeries(control.times, force[:, None]))
        replays = sysid.sysid_rollout(models, datas, shifted, initial_states,
                                      rollout_signal_mapping, rollout_state_mapping,
                                      ctrl_mapping)
        # A chunk comes once per parameter vector of the call (the columns of a finite-
        # difference Jacobian); its first column's basis serves them all.
        first = {}
        for i, control in enumerate(control_signal):
            first.setdefault(id(control), i)
        for i in first.values():
            self._start_state_basis(control_signal[i], param_dicts[i], models[i],
                                    datas, shifted[i], initial_states[i],
                                    replays[i].state.data,
                                    (rollout_signal_mapping, rollout_state_mapping,
                                     ctrl_mapping))
        return replays

    #: Start-state steps [m, rad, m/s, rad/s] of the sensitivities: about the errors of a start
    #: state read from the wide box's encoders and noise (up to 1 mm and 2 mrad on the
    #: positions, some mm/s and tens of mrad/s on the velocities), so that the linearisation is a
    #: secant over the range that matters (the Coulomb friction's sign is not smooth).
    START_STATE_STEPS = (5e-4, 1e-3, 5e-3, 2e-2)
    #: A chunk's basis is computed again when a parameter moved by more than this fraction of
    #: its value plus :data:`BASIS_SPAN_TOLERANCE` of its bounds' span: a finite-difference
    #: Jacobian's columns (steps of ~1.5e-8) keep their base point's basis (Kaufman's
    #: approximation of the projection's Jacobian); every trial point of the optimiser gets its
    #: own. Measured on truth 0 of docs/identification.md 4b: the fit took 6.4 s (6.3 s without
    #: the projection); with a basis at every call 57 s, with 1e-5 of the value and no span
    #: term 21 s (the optimiser tries about 13 points an iteration besides its Jacobian).
    BASIS_TOLERANCE = 1e-3
    BASIS_SPAN_TOLERANCE = 1e-5

    def _start_state_basis(self, control, params, model, datas, force, initial_state, replay,
                           mappings) -> None:
        """Orthonormal basis of the chunk's replayed (cart, pole) positions' sensitivities to
        its start state (forward differences of :data:`START_STATE_STEPS`), scaled as the
        residual, cached in ``_basis`` by the chunk (see :data:`BASIS_TOLERANCE`)."""
        x = params.as_vector()
        cached = self._basis.get(id(control))
        if cached is not None:
            low, high = params.get_bounds()
            tolerance = self.BASIS_TOLERANCE * np.abs(cached[0]) + self.BASIS_SPAN_TOLERANCE * (
                high - low)
            if cached[0].shape == x.shape and np.all(np.abs(x - cached[0]) <= tolerance):
                return
        nq = model.nq
        # Rollout states: the time, then qpos, then qvel.
        columns = (1 + self._qx, 1 + self._qth, 1 + nq + self._qx, 1 + nq + self._qth)
        starts = []
        for column, step in zip(columns, self.START_STATE_STEPS, strict=True):
            state = np.array(initial_state, dtype=float)
            state[column] += step
            starts.append(state)
        moved = sysid.sysid_rollout([model] * len(starts), datas, [force] * len(starts), starts,
                                    *mappings)
        sx, sth = self.scales
        sensitivities = []
        for trajectory, step in zip(moved, self.START_STATE_STEPS, strict=True):
            change = (trajectory.state.data - replay) / step
            sensitivities.append(np.concatenate([change[:, 1 + self._qx] / sx,
                                                 change[:, 1 + self._qth] / sth]))
        basis, _ = np.linalg.qr(np.stack(sensitivities, axis=1))
        self._basis[id(control)] = (x.copy(), basis)

    def _raw_residual(self, *args, **kwargs):
        return self._residual(*args, project=False, **kwargs)

    def _residual(self, params, pred_sensordata, measured_sensordata, model, return_pred_all,
                  state=None, project=True, **_):
        measured = measured_sensordata.data[1:]
        predicted = measured.copy()
        # Rollout states carry the time in column 0, then qpos, qvel.
        nq = model.nq
        predicted[:, self._sensor_cols["x"]] = state[:, 1 + self._qx]
        predicted[:, self._sensor_cols["theta"]] = state[:, 1 + self._qth]
        predicted[:, self._sensor_cols["x_dot"]] = state[:, 1 + nq + self._qx]
        predicted[:, self._sensor_cols["theta_dot"]] = state[:, 1 + nq + self._qth]
        sx, sth = self.scales
        times = measured_sensordata.times[1:]
        x_error = measured[:, self._sensor_cols["x"]] - predicted[:, self._sensor_cols["x"]]
        res = np.concatenate([
            x_error / sx,
            (measured[:, self._sensor_cols["theta"]]
             - predicted[:, self._sensor_cols["theta"]]) / sth,
        ])
        if project:
            res = without_start_state_error(
                res, self._basis[self._control_of_sensors[id(measured_sensordata)]][1])
        mapping = measured_sensordata.signal_mapping
        return (res, sysid.TimeSeries(times, predicted, mapping),
                sysid.TimeSeries(times, measured, mapping))

    def cost(self, params: sysid.ParameterDict) -> float:
        """Half the sum of squared residuals at ``params``."""
        residuals, _, _ = self.residual_fn(params.as_vector(), params)
        r = np.concatenate(residuals)
        return 0.5 * float(r @ r)

    def rms(self, params: sysid.ParameterDict,
            start_state_removed: bool = False) -> dict[str, float]:
        """RMS replay errors of the cart [m] and the pole [rad] over every chunk: as replayed
        from the start state read from the log (its errors are in them), or with each chunk's
        part along its start-state sensitivities taken out (the objective's residual)."""
        residual_fn = self.residual_fn if start_state_removed else self.raw_residual_fn
        residuals, _, _ = residual_fn(params.as_vector(), params)
        x_err, th_err = [], []
        for r in residuals:
            half = len(r) // 2
            x_err.append(r[:half] * self.scales[0])
            th_err.append(r[half:] * self.scales[1])
        return {"x_rms_m": float(np.sqrt(np.mean(np.concatenate(x_err) ** 2))),
                "theta_rms_rad": float(np.sqrt(np.mean(np.concatenate(th_err) ** 2)))}


@dataclass
class FitResult:
    """What :func:`fit` found.

    values : every parameter [its unit]; intervals : 95 % half-widths of the fitted ones;
    start : the start values; free : fitted names; cost_start, cost : objective before/after;
    rms_start, rms : replay errors before/after; iterations, elapsed_s, stopped : why it ended
    (``converged``, ``max_iters``, ``time limit``); problem, initial_params, opt_params,
    opt_result : the ``mujoco.sysid`` objects (for the report); deadband_test : whether the
    dead band was kept (see :func:`fit`).
    """

    values: dict[str, float]
    intervals: dict[str, float]
    start: dict[str, float]
    free: tuple[str, ...]
    cost_start: float
    cost: float
    rms_start: dict[str, float]
    rms: dict[str, float]
    iterations: int
    elapsed_s: float
    stopped: str
    delay_grid: list[tuple[float, float]]
    problem: Problem
    initial_params: sysid.ParameterDict
    opt_params: sysid.ParameterDict
    opt_result: object
    deadband_test: str = "not fitted"


class _Stop(Exception):
    def __init__(self, why: str):
        super().__init__(why)
        self.why = why


def signal_scales(logs: Sequence[RunLog]) -> tuple[float, float]:
    """Spreads of the cart position [m] and the pole angle [rad] over ``logs`` (floored)."""
    x = np.concatenate([log.x_m for log in logs])
    th = np.concatenate([log.theta_rad for log in logs])
    return max(float(np.std(x)), 1e-3), max(float(np.std(th)), 1e-3)


def parameter_dict(names: Sequence[str], values: dict[str, float]) -> sysid.ParameterDict:
    """A ``mujoco.sysid.ParameterDict`` of ``names`` at ``values``, nudged off the bounds."""
    params = sysid.ParameterDict()
    for name in names:
        p = BY_NAME[name]
        params.add(sysid.Parameter(name, nominal=values[name], min_value=p.low,
                                   max_value=p.high))
    return params.move_off_bounds(fraction=0.01)


def fit(logs: Sequence[RunLog], spec: mujoco.MjSpec, options: FitOptions | None = None,
        on_iteration: Callable[[int, float], None] | None = None) -> FitResult:
    """Fit ``options.free()`` to ``logs`` on the rig ``spec`` (see the module docstring).

    The dead band is kept only when the data support it (a Wald test at 95 %): when its 95 %
    interval reaches zero it is fixed at 0 and the rest refitted from the first fit's values
    (``deadband_test`` says which). A free dead band otherwise trades against the Coulomb
    friction: both take a fixed amount off the force while the cart moves with it.
    """
    options = options or FitOptions()
    result = _fit_once(logs, spec, options, on_iteration)
    name = "force_deadband_n"
    if name not in result.free:
        return result
    value, half_width = result.values[name], result.intervals[name]
    if value > half_width:
        result.deadband_test = (f"kept: {value:.4g} N, 95 % interval +-{half_width:.3g} N "
                                "excludes 0")
        return result
    start = {k: result.values[k] for k in result.free if k != name}
    start[name] = 0.0
    refit = _fit_once(logs, spec, replace(options, fit=tuple(k for k in options.fit if k != name),
                                          start={**options.start, **start}), on_iteration)
    refit.deadband_test = (f"dropped: {value:.4g} N, 95 % interval +-{half_width:.3g} N "
                           "reaches 0; fixed at 0 and refitted")
    refit.start = result.start
    refit.cost_start, refit.rms_start = result.cost_start, result.rms_start
    # The reports' "start model" is the first fit's start, less the dead band.
    refit.initial_params = parameter_dict(refit.free, result.start)
    refit.iterations += result.iterations
    refit.elapsed_s += result.elapsed_s
    return refit


def _fit_once(logs: Sequence[RunLog], spec: mujoco.MjSpec, options: FitOptions,
              on_iteration: Callable[[int, float], None] | None) -> FitResult:
    """One fit of ``options.free()`` (:func:`fit` without the dead-band test)."""
    t0 = time.perf_counter()
    free = options.free()
    start = options.start_values()
    fixed = {k: v for k, v in start.items() if k not in free}
    problem = Problem("rig", spec, logs, options.chunk_s, options.skip_s, signal_scales(logs),
                      fixed)
    estimate, grid = equation_error_start(logs, options.max_delay_s, start)
    # Free parameters without an explicit start begin at the equation-error estimate.
    for name in free:
        if name not in options.start and name in estimate:
            start[name] = estimate[name]
    initial = parameter_dict(free, start)
    cost_start = problem.cost(initial)
    rms_start = problem.rms(initial)

    bar = _progress(options.max_iters, options.progress)
    best = {"x": initial.as_vector().copy(), "iters": 0}

    def callback(trace):
        best["x"] = np.asarray(trace[-1].candidate).ravel().copy()
        best["iters"] = len(trace)
        objective = [float(entry.objective) for entry in trace]
        best["extras"] = {"objective": objective,
                          "candidate": [np.asarray(e.candidate).ravel() for e in trace]}
        if bar is not None:
            bar.update(1)
            bar.set_postfix(cost=f"{objective[-1]:.4g}")
        if on_iteration is not None:
            on_iteration(len(trace), objective[-1])
        if len(objective) >= 3 and objective[-3] - objective[-1] < options.ftol * objective[-1]:
            raise _Stop("converged")
        if time.perf_counter() - t0 > options.time_limit_s:
            raise _Stop("time limit")

    stopped = "converged"
    opt_params = initial.copy()
    opt_result = None
    try:
        opt_params, opt_result = sysid.optimize(
            initial_params=initial, residual_fn=problem.residual_fn, optimizer="mujoco",
            verbose=False, max_iters=options.max_iters, x_scale="jac", iter_callback=callback,
            output=io.StringIO())
        if best["iters"] >= options.max_iters:
            stopped = "max_iters"
    except _Stop as stop:
        stopped = stop.why
        opt_params = initial.copy()
        opt_params.update_from_vector(best["x"])
    finally:
        if bar is not None:
            bar.close()
    jac, residuals = _jacobian(problem, opt_params)
    half_widths = chunk_jackknife_intervals(jac, residuals)
    if opt_result is None:
        from scipy.optimize import OptimizeResult
        opt_result = OptimizeResult(x=opt_params.as_vector(), jac=jac,
                                    extras=best.get("extras", {}))
    else:
        opt_result.jac = jac
        opt_result.extras = best.get("extras", {})
    values = problem.values(opt_params)
    return FitResult(
        values=values, intervals=dict(zip(free, map(float, half_widths), strict=True)),
        start=start, free=free, cost_start=cost_start, cost=problem.cost(opt_params),
        rms_start=rms_start, rms=problem.rms(opt_params), iterations=best["iters"],
        elapsed_s=time.perf_counter() - t0, stopped=stopped, delay_grid=grid, problem=problem,
        initial_params=initial, opt_params=opt_params, opt_result=opt_result)


def _jacobian(problem: Problem, params: sysid.ParameterDict):
    """Finite-difference Jacobian of the residual at ``params`` (as the optimiser takes it)."""
    from mujoco import minimize

    x = params.as_vector()
    work = params.copy()
    lo, hi = params.get_bounds()
    residuals, _, _ = problem.residual_fn(x, work)
    r0 = np.concatenate(residuals)
    jac, _ = minimize.jacobian_fd(residual=lambda xx: _stack(problem, xx, work), x=x[:, None],
                                  r=r0[:, None], eps=np.finfo(np.float64).eps ** 0.5, n_res=0,
                                  bounds=[lo[:, None], hi[:, None]])
    return np.asarray(jac), residuals


def _stack(problem: Problem, xx: np.ndarray, work: sysid.ParameterDict) -> np.ndarray:
    """Residual columns for a matrix of parameter vectors (one column each)."""
    residuals, _, _ = problem.residual_fn(xx, work)
    return np.concatenate(residuals, axis=0)


#: Savitzky-Golay windows [s] and orders of the chunks' start velocities, where the start-state
#: projection's linearisation starts. The pole swings smoothly (<= 3 Hz): 101 ms of a cubic
#: averages a 1024-count encoder's steps. The cart's velocity kinks at every PRBS step, hence
#: order 5, over 61 ms where its positions are exact or nearly so.
CART_VELOCITY_WINDOW = (0.061, 5)
POLE_VELOCITY_WINDOW = (0.101, 5)
#: The cart's window where its position noise (:func:`cart_position_noise_m`) is at least
#: :data:`NOISY_CART_M`. Chosen when only the cart's drift along t was projected out and the
#: window decided the damping: over the 20 hidden truths of docs/identification.md, section 4b,
#: a 61, 151, 201 or 251 ms window for every log put the cart damping within 25 % on 9, 15, 12
#: and 14 of them; 61 ms was the better below 0.1 mm of noise and 151 ms from 0.25 mm up. On
#: exact positions 151 ms is worse (the perturbed rig's noise-free log: cart replay RMS 0.20 ->
#: 1.46 mm), hence the choice by the noise.
NOISY_CART_VELOCITY_WINDOW = (0.151, 5)
NOISY_CART_M = 0.15e-3


def cart_position_noise_m(x_m: np.ndarray) -> float:
    """The white noise on the logged cart positions [m, standard deviation], from their second
    differences (``6 sigma^2`` of variance for white noise; the motion adds ``x'' dt^2``, some
    micrometres at 1 kHz): a median absolute deviation, so that the few large ones of a PRBS
    step do not count. Exact positions read about 0; an encoder's quantisation alone about 0.6
    of a count (0.04 mm at 16,000 counts/m, under :data:`NOISY_CART_M`)."""
    d2 = np.diff(np.asarray(x_m, dtype=float), 2)
    if d2.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def start_velocity_windows(log: RunLog) -> tuple[tuple[float, int], tuple[float, int]]:
    """``(cart, pole)`` Savitzky-Golay windows ``(s, order)`` of ``log``'s start velocities:
    the cart's by its position noise (:data:`NOISY_CART_M`)."""
    return _windows(cart_position_noise_m(log.x_m))


def _windows(cart_noise_m: float) -> tuple[tuple[float, int], tuple[float, int]]:
    noisy = cart_noise_m >= NOISY_CART_M
    return (NOISY_CART_VELOCITY_WINDOW if noisy else CART_VELOCITY_WINDOW), POLE_VELOCITY_WINDOW


def _smooth_velocities(log: RunLog) -> tuple[np.ndarray, np.ndarray, dict]:
    """Cart and pole velocities from the positions (Savitzky-Golay derivatives, non-causal),
    and how: the cart's position noise read and the windows it chose (``identified.json``)."""
    def derivative(values, window_s, order):
        window = min(max(order + 2, int(round(window_s / log.dt_s)) | 1),
                     (len(log.t_s) - 1) | 1)
        return savgol_filter(values, window, min(order, window - 1), deriv=1, delta=log.dt_s)

    noise = cart_position_noise_m(log.x_m)
    (cart_s, cart_order), (pole_s, pole_order) = _windows(noise)
    how = {"log": str(log.path), "cart_position_noise_m": noise, "cart_window_s": cart_s,
           "cart_order": cart_order, "pole_window_s": pole_s, "pole_order": pole_order}
    return derivative(log.x_m, cart_s, cart_order), derivative(log.theta_rad, pole_s,
                                                               pole_order), how


def without_start_state_error(residual: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """A chunk's residual less its least-squares part along ``basis`` (orthonormal columns:
    the replay's sensitivities to the chunk's start state).

    Any start state read from quantised, noisy positions is off: a start velocity off by
    ``dv`` makes the replayed cart drift by about ``dv t``, a start angle off swings the pole
    with the wrong phase, and both act on the other body and through the Coulomb friction's
    sign. Fitting those errors with the parameters took the light rigs' damping 100-200 % off
    and the delay up to 1.65 ms off (docs/identification.md 4b). Projecting them out is variable
    projection over each chunk's start state, linearised.
    """
    return residual - basis @ (basis.T @ residual)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="identify", unit="iter", leave=False)
