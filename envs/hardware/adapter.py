"""The real rig behind the plant interface: :class:`HardwareCartPendulum`.

The same :class:`dm_env.Environment` as :class:`envs.mujoco_rig.MujocoCartPendulum` (specs,
units, sign convention, control period, :class:`envs.safety.SafetyGuard` in front of the motor;
see :mod:`envs.interface`), implemented over the serial protocol of ``docs/protocol.md``. The
two never import each other; they share :mod:`envs.sensors` (the velocity-from-counts estimator
and the encoder scale) and :mod:`envs.safety`.

Observation semantics: the device latches both encoders at every tick ``t_k`` of its clock and
sends a STATE_REPORT; the observation for time ``t_k`` is derived from that report alone
(positions from its counts through the calibration, velocities from the counts through
:class:`envs.sensors.CountsVelocityEstimator`). :meth:`step` sends the force command that
answers the report returned last and waits for the next one: the command is held from its
arrival until the next command (zero-order hold, as in simulation, shifted by the link latency
that :meth:`run_statistics` reports).

Real time: deadlines are absolute. The device clock is mapped to the host's
(:func:`time.perf_counter`) by the lowest-latency report seen (a minimum tracker that allows a
200 ppm clock drift), so report ``k`` is expected at ``offset + t_k``; its command is *late* if
it leaves more than ``late_threshold_s`` after that, the link is lost if no report arrives
``link_timeout_s`` after its expected time, and a host that fell behind answers only the newest
report (no catch-up burst): the ticks it skipped are *missed* cycles.

See ``docs/hardware.md`` for wiring, the calibration file, the safety behaviour and the
lifecycle diagram (also in :mod:`envs.hardware.lifecycle`).
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import signal
import threading
import time
import warnings
import weakref
from array import array
from collections import deque
from typing import Any

import dm_env
import numpy as np

from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters

from ..interface import (
    cart_pole_observation_spec,
    command_from_action,
    force_action_spec,
    validate_timing,
)
from ..safety import SafetyGuard, UnsafeCommandError
from ..sensors import CountsVelocityEstimator
from .calibration import Calibration, load_calibration
from .homing import HomingController, RestDetector, wrap_to
from .lifecycle import (
    AdapterState,
    DeviceRefusedError,
    FaultLatchedError,
    HandshakeError,
    HardwareError,
    Lifecycle,
    LinkLostError,
)
from .protocol import (
    CONTROL_PERIOD_US_MAX,
    CONTROL_PERIOD_US_MIN,
    PROTOCOL_MAJOR,
    WATCHDOG_TIMEOUT_US_MAX,
    Ack,
    Arm,
    ClearFault,
    Configure,
    DeviceInfo,
    DeviceState,
    Disarm,
    FaultFlag,
    ForceCommand,
    Hello,
    Nack,
    NackCode,
    SequenceCounter,
    SequenceTracker,
    StateReport,
    encode_frame,
)
from .transport import DEFAULT_BAUDRATE, SerialTransport, TransportError

__all__ = ["INITIAL_STATES", "HardwareCartPendulum", "SignalExit"]

#: Values of the ``initial`` option.
INITIAL_STATES = ("hanging", "upright", "current")
#: Clock drift the offset tracker follows without bias [1] (crystals: < 100 ppm).
_DRIFT = 2e-4
#: How long stop and answer-waiting may take [s] (answers are due within 2 ms, section 9).
_ANSWER_TIMEOUT_S = 0.05
#: Longer gaps between two reports re-start the velocity estimators instead of interpolating.
_MAX_INTERPOLATED_TICKS = 64
_OPEN: weakref.WeakSet = weakref.WeakSet()


class SignalExit(SystemExit):
    """Raised in the main thread by the adapter's SIGTERM handler (exit status 128 + 15), so
    that ``with``/``finally`` blocks run and the motor is stopped before the process ends."""


def _close_all_at_exit() -> None:
    for env in list(_OPEN):
        with contextlib.suppress(Exception):
            env.close()


atexit.register(_close_all_at_exit)


def _number(name: str, value: Any, *, low: float = 0.0, high: float = math.inf,
            low_open: bool = True, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(name, "a real number", value)
    v = float(value)
    ok = (v > low if low_open else v >= low) and v <= high and (allow_inf or math.isfinite(v))
    if not ok:
        lo = f"{low:g} {'<' if low_open else '<='} "
        raise ConfigError(name, f"{lo}{name} <= {high:g}", value)
    return v


def _fault_names(flags: int) -> str:
    names = [f.name for f in FaultFlag if flags & f]
    unknown = flags & ~sum(int(f) for f in FaultFlag)
    if unknown:
        names.append(f"reserved {unknown:#06x}")
    return "|".join(names) or "none"


class HardwareCartPendulum(dm_env.Environment):
    """The cart-inverted pendulum rig over its serial link (see :mod:`envs.interface`).

    The constructor validates every option (:class:`ftsmc.errors.ConfigError` names the option,
    the constraint and the value), opens the port, handshakes (HELLO, DEVICE_INFO checked
    against the calibration) and configures the device: the adapter is then ``configured``, the
    device streams state reports and the motor is off. Nothing moves before :meth:`reset`, and
    only with ``arm=True``.

    Parameters
    ----------
    port : str
        Serial device (``/dev/ttyACM0``), a symlink to one, or the emulator's ``--link``.
    arm : bool
        Allow the motor to be driven (default ``False``). Without it the adapter connects,
        configures, checks and reports, but never sends ARM or a force command: :meth:`reset`
        returns the current state without homing, and :meth:`step` passes the action through
        the guard, does **not** send it, and returns the next state report (a *shadow* run:
        ``diagnostics()["armed"] == 0``, ``run_statistics()["hw_commands_sent"] == 0``).
    calibration : dict, str, path or Calibration
        The rig's calibration (:mod:`envs.hardware.calibration`); required with ``arm=True``,
        else defaults to the reference rig (the emulator's).
    force_limit_n : float
        Guard clamp and action bounds [N] (default 20), at most the calibration's
        ``motor.max_force_n``; sent to the device as ``command_limit``.
    soft_rail_limit_m : float or None
        The guard stops the run (zero force) once ``|x|`` exceeds it [m]; ``None``: the
        calibration's ``limits.soft_rail_limit_m``. Must lie inside the end-stop switches.
    rate_limit_n_per_s : float
        Guard rate limit [N/s] (default ``inf``).
    nonfinite : {"raise", "stop"}
        What the guard does with NaN/inf (never sent either way).
    control_timestep_s : float
        Control period [s] (default 1 ms): a whole number of microseconds in [500, 10000] us,
        the device's tick.
    duration_s : float or None
        The run ends (``StepType.LAST``, "duration reached", motor off) at this time [s].
    initial : {"hanging", "upright", "current"}
        What :meth:`reset` waits for. ``hanging``: the cart is driven to the rail centre and the
        swing damped until the pendulum hangs at rest (swing-up runs). ``upright``: the cart
        must already be centred; reset waits until ``|theta| < upright_tolerance_rad`` holds for
        ``rest_hold_s`` (an operator holds the pole up; balance runs). ``current``: no waiting.
    velocity_cutoff_hz : float or None
        Low-pass cut-off of the velocity estimator [Hz] (default 50, as the MuJoCo rig).
    watchdog_timeout_s : float
        Device watchdog [s] (default 10 ms): motor off when commands stop for this long.
    link_timeout_s : float
        Host-side watchdog [s] (default 50 ms): no state report this long after it was due means
        the link is lost (motor stopped, :class:`LinkLostError`).
    late_threshold_s : float or None
        A command is late when it leaves more than this after its report's sampling instant
        [s] (default half a period).
    handshake_timeout_s, handshake_retries : float, int
        Wait per HELLO for DEVICE_INFO [s] (default 0.1) and tries (default 5).
    reset_timeout_s : float
        Longest :meth:`reset` may wait for the initial state [s] (default 30).
    homing_force_limit_n : float
        Force limit of the homing loop [N] (default 5).
    home_tolerance_m : float
        ``|x|`` that counts as centred [m] (default 5 mm).
    rest_angle_rad : float
        Pole band that counts as at rest [rad] (default 0.01), also for the cart (scaled by
        ``home_tolerance_m``).
    rest_hold_s : float
        How long the rest (or upright) condition must hold [s] (default 1.5: longer than one
        swing period, 1.16 s for the reference pendulum, so that a swing's turning point is not
        taken for rest).
    upright_tolerance_rad : float
        ``|theta|`` accepted as upright by ``initial="upright"`` [rad] (default 0.15).
    hanging_tolerance_rad : float
        At rest the pole must be this close to ``pi`` [rad] (default 0.1), else the calibration's
        pole reference is wrong.
    max_pole_rate_rad_s, max_cart_speed_m_s : float
        Encoder plausibility: a sample implying a faster motion is an encoder fault (glitch)
        and stops the run (defaults 60 rad/s, 5 m/s).
    baudrate : int
        UART rate [bit/s] (ignored by USB CDC and ptys).
    handle_signals : bool
        Turn SIGTERM into :class:`SignalExit` while connected (main thread only), so that a
        ``with`` block or ``finally`` stops the motor (default True).
    realtime_priority : int or None
        Run the calling thread under ``SCHED_FIFO`` at this priority (1-99) while connected,
        restoring its policy at :meth:`close` (default ``None``: normal scheduling). Needs
        ``CAP_SYS_NICE``; refused, it warns and runs on. On a loaded machine it removes the
        millisecond wake-up delays of normal scheduling (``docs/hardware.md``).

    Attributes
    ----------
    state : AdapterState
        ``disconnected``, ``configured``, ``armed``, ``running`` or ``fault``.
    guard : envs.safety.SafetyGuard
        The guard every command passes.
    time : float
        Time of the latest observation since :meth:`reset` [s] (device clock).
    stop_reason : str or None
        Why the run ended.
    faults : list of str
        Latched faults (host and device), until :meth:`clear_faults`.
    device_info : envs.hardware.protocol.DeviceInfo
        The handshake's answer.
    calibration : Calibration
    nominal_params : ftsmc.models.CartPoleParameters
        The calibration's ``model`` table, else the paper's parameters.
    """

    def __init__(
        self,
        *,
        port: str,
        arm: bool = False,
        calibration: Calibration | dict | str | os.PathLike | None = None,
        force_limit_n: float = 20.0,
        soft_rail_limit_m: float | None = None,
        rate_limit_n_per_s: float = math.inf,
        nonfinite: str = "raise",
        control_timestep_s: float = 1e-3,
        duration_s: float | None = None,
        initial: str = "hanging",
        velocity_cutoff_hz: float | None = 50.0,
        watchdog_timeout_s: float = 0.010,
        link_timeout_s: float = 0.050,
        late_threshold_s: float | None = None,
        handshake_timeout_s: float = 0.1,
        handshake_retries: int = 5,
        reset_timeout_s: float = 30.0,
        homing_force_limit_n: float = 5.0,
        home_tolerance_m: float = 0.005,
        rest_angle_rad: float = 0.01,
        rest_hold_s: float = 1.5,
        upright_tolerance_rad: float = 0.15,
        hanging_tolerance_rad: float = 0.1,
        max_pole_rate_rad_s: float = 60.0,
        max_cart_speed_m_s: float = 5.0,
        baudrate: int = DEFAULT_BAUDRATE,
        handle_signals: bool = True,
        realtime_priority: int | None = None,
    ):
        # -- options
        if not isinstance(port, (str, os.PathLike)) or not os.fspath(port):
            raise ConfigError("port", "a serial device path (str)", port)
        if not isinstance(arm, bool):
            raise ConfigError("arm", "True or False", arm)
        if arm and calibration is None:
            raise ConfigError("calibration", "given when arm=True (a motor's force scale cannot "
                              "be guessed: pass the rig's calibration file)", calibration)
        self.port = os.fspath(port)
        self.arm = arm
        self.calibration = cal = load_calibration(calibration)
        self._dt, _, _ = validate_timing(control_timestep_s, 1)
        self._period_us = round(self._dt * 1e6)
        if not (CONTROL_PERIOD_US_MIN <= self._period_us <= CONTROL_PERIOD_US_MAX
                and abs(self._period_us - self._dt * 1e6) < 1e-6):
            raise ConfigError("control_timestep_s", "a whole number of microseconds in "
                              f"[{CONTROL_PERIOD_US_MIN}, {CONTROL_PERIOD_US_MAX}] us (the "
                              "device's tick)", control_timestep_s)
        self.force_limit_n = _number("force_limit_n", force_limit_n, high=cal.max_force_n)
        soft = cal.soft_rail_limit_m if soft_rail_limit_m is None else soft_rail_limit_m
        soft = _number("soft_rail_limit_m", soft)
        if not soft < cal.end_stop_m:
            raise ConfigError("soft_rail_limit_m", f"soft_rail_limit_m < calibration limits."
                              f"end_stop_m = {cal.end_stop_m:g} m", soft)
        self.guard = SafetyGuard(
            force_limit_n=self.force_limit_n,
            rate_limit_n_per_s=_number("rate_limit_n_per_s", rate_limit_n_per_s,
                                       allow_inf=True),
            control_timestep_s=self._dt, soft_rail_limit_m=soft, nonfinite=nonfinite)
        self._command_limit = cal.command_limit(self.force_limit_n)
        self._duration = None if duration_s is None else _number("duration_s", duration_s)
        self._max_ticks = 2**62 if self._duration is None else max(
            1, math.ceil(self._duration / self._dt - 1e-9))
        if initial not in INITIAL_STATES:
            raise ConfigError("initial", f"one of {INITIAL_STATES}", initial)
        self.initial = initial
        if velocity_cutoff_hz is not None:
            _number("velocity_cutoff_hz", velocity_cutoff_hz)
        self._cutoff = velocity_cutoff_hz
        watchdog = _number("watchdog_timeout_s", watchdog_timeout_s, low=2 * self._dt,
                           low_open=False, high=WATCHDOG_TIMEOUT_US_MAX * 1e-6)
        self._watchdog_us = round(watchdog * 1e6)
        self._link_timeout = _number("link_timeout_s", link_timeout_s, high=10.0)
        late = 0.5 * self._dt if late_threshold_s is None else late_threshold_s
        self._late = _number("late_threshold_s", late, high=self._dt)
        self._handshake_timeout = _number("handshake_timeout_s", handshake_timeout_s, high=10.0)
        if isinstance(handshake_retries, bool) or not isinstance(handshake_retries, int) \
                or handshake_retries < 1:
            raise ConfigError("handshake_retries", "an integer >= 1", handshake_retries)
        self._handshake_retries = handshake_retries
        self._reset_timeout = _number("reset_timeout_s", reset_timeout_s)
        self._homing_guard = SafetyGuard(
            force_limit_n=_number("homing_force_limit_n", homing_force_limit_n,
                                  high=self.force_limit_n),
            control_timestep_s=self._dt)
        self._home_tol = _number("home_tolerance_m", home_tolerance_m)
        self._rest_angle = _number("rest_angle_rad", rest_angle_rad)
        self._rest_hold = _number("rest_hold_s", rest_hold_s, low_open=False)
        self._upright_tol = _number("upright_tolerance_rad", upright_tolerance_rad,
                                    high=math.pi / 2)
        self._hanging_tol = _number("hanging_tolerance_rad", hanging_tolerance_rad,
                                    high=math.pi / 2)
        self._max_pole_rate = _number("max_pole_rate_rad_s", max_pole_rate_rad_s)
        self._max_cart_speed = _number("max_cart_speed_m_s", max_cart_speed_m_s)
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise ConfigError("baudrate", "an integer > 0 [bit/s]", baudrate)
        self._baudrate = baudrate
        if not isinstance(handle_signals, bool):
            raise ConfigError("handle_signals", "True or False", handle_signals)
        self._handle_signals = handle_signals
        if realtime_priority is not None and (isinstance(realtime_priority, bool) or not isinstance(
                realtime_priority, int) or not 1 <= realtime_priority <= 99):
            raise ConfigError("realtime_priority", "None or an integer in [1, 99]",
                              realtime_priority)
        self._realtime_priority = realtime_priority
        self._previous_scheduler: tuple[int, Any] | None = None
        self.nominal_params = cal.model or CartPoleParameters()
        self._homing = HomingController(self._dt)

        # -- state
        self._observation_spec = cart_pole_observation_spec()
        self._action_spec = force_action_spec(self.force_limit_n)
        self._lifecycle = Lifecycle()
        self._transport: SerialTransport | None = None
        self._seq = SequenceCounter()
        self._device_seq = SequenceTracker()
        self._inbox: deque = deque()  # (arrival_s, StateReport) not yet consumed
        self._answers: deque = deque(maxlen=64)  # other device messages
        self._previous_sigterm = None
        self.device_info: DeviceInfo | None = None
        self.faults: list[str] = []
        self.fault_flags = 0
        self.stop_reason: str | None = None
        self.time = 0.0
        self._reset_next_step = True
        self._stepped = False
        self._pole_estimator = CountsVelocityEstimator(self._dt, self._cutoff)
        self._cart_estimator = CountsVelocityEstimator(self._dt, self._cutoff)
        self._pole_ref_counts = cal.pole_reference_counts
        self._offset: float | None = None
        self._report: StateReport | None = None
        self._tick_us = 0
        self._t0_us = 0
        self._theta = self._x = self._theta_dot = self._x_dot = 0.0
        self._sent: tuple[int, int, float] | None = None  # (seq, command, force) unconfirmed
        self._force_applied = 0.0
        self._force_sent = 0.0
        self._last_send_s: float | None = None
        self._last_send_tick = 0
        self._response_s = 0.0
        self._latency_s = 0.0
        self._reset_statistics()
        self._guard_filter = self.guard.filter
        self._connect()

    # -- dm_env.Environment ---------------------------------------------------------------------

    def observation_spec(self):
        return self._observation_spec

    def action_spec(self):
        return self._action_spec

    def control_timestep(self) -> float:
        """Control period [s] (the device's tick)."""
        return self._dt

    @property
    def state(self) -> AdapterState:
        """The adapter's :class:`~envs.hardware.lifecycle.AdapterState`."""
        return self._lifecycle.state

    @property
    def lifecycle(self) -> Lifecycle:
        """The state and the record of every transition."""
        return self._lifecycle

    def reset(self) -> dm_env.TimeStep:
        """Stop any run (zero, DISARM), re-arm from zero (``arm=True``), bring the rig to the
        ``initial`` state and return its first observation (time 0).

        Raises
        ------
        FaultLatchedError
            A fault is latched (call :meth:`clear_faults` once its cause is dealt with), or the
            device reports one now.
        DeviceRefusedError
            The device refused ARM (e.g. an end-stop switch is pressed).
        HardwareError
            The initial state was not reached within ``reset_timeout_s`` (motor stopped).
        """
        self._require_connected()
        if self._lifecycle.state is AdapterState.FAULT:
            raise FaultLatchedError(f"fault latched ({'; '.join(self.faults)}): deal with the "
                                    "cause, then call clear_faults() before reset()")
        if self._lifecycle.armed:
            self._stop_motor("reset")
        self.guard.reset()
        self.stop_reason = None
        self._reset_next_step = True
        report = self._fresh_report()
        if report.fault_flags:
            self._latch_fault(f"device fault latched: {_fault_names(report.fault_flags)}",
                              report.fault_flags)
            raise FaultLatchedError(f"device reports latched faults "
                                    f"{_fault_names(report.fault_flags)}; clear_faults() first")
        if not self.arm:
            warnings.warn("HardwareCartPendulum: arm=False, a shadow run: the motor is never "
                          "armed and no command is sent", stacklevel=2)
        else:
            self._arm()
            try:
                self._reach_initial_state()
            except BaseException:
                if self._lifecycle.armed:
                    self._stop_motor("reset interrupted")
                raise
        self._rereference()
        self._reset_statistics()
        self._t0_us = self._tick_us
        self.time = 0.0
        self._stepped = False
        self._reset_next_step = False
        if self.arm:
            self._lifecycle.to(AdapterState.RUNNING, "reset: initial state reached")
        return dm_env.TimeStep(dm_env.StepType.FIRST, None, None, self._observation())

    def step(self, action) -> dm_env.TimeStep:
        """Send ``action`` (force [N] along +x, shape ``(1,)``) in answer to the last report and
        return the observation of the next one."""
        if self._reset_next_step:
            return self.reset()
        cls = type(action)
        if cls is np.ndarray and action.shape == (1,):
            u = action[0]
        elif cls is float:
            u = action
        else:
            u = command_from_action(action)
        try:
            # The guard sees the cart position at the time the command is issued.
            force, stop = self._guard_filter(u, self._x)
        except UnsafeCommandError as exc:
            self.stop_reason = str(exc)
            self._reset_next_step = True
            if self._lifecycle.armed:
                self._stop_motor("non-finite command refused by the guard")
            raise
        armed = self._lifecycle.state is AdapterState.RUNNING
        if armed:
            self._send_force(force)
        else:
            self._force_sent = force
        report = self._next_report()
        self._stepped = True
        obs = self._observation()
        ticks = (report.device_time_us - self._t0_us) // self._period_us
        self.time = ticks * self._dt
        if armed and (report.fault_flags or report.device_state != DeviceState.ARMED):
            reason = (f"device fault: {_fault_names(report.fault_flags)}" if report.fault_flags
                      else f"device left ARMED (state {DeviceState(report.device_state).name})")
            self._latch_fault(reason, report.fault_flags)
            return self._last(reason, 0.0, obs)
        sensor = self._implausible
        if sensor is not None:
            self._latch_fault(sensor, 0)
            return self._last(sensor, 0.0, obs)
        if stop is not None:
            # Zero force was held over this period; the run ends here, as on the simulated rig.
            return self._last(stop, 0.0, obs)
        if ticks >= self._max_ticks:
            return self._last("duration reached", 1.0, obs)
        return dm_env.TimeStep(dm_env.StepType.MID, 0.0, 1.0, obs)

    def diagnostics(self) -> dict[str, float]:
        """What the rig knows after the last step (empty before the first step).

        ``force_n`` [N]: the force in effect at the latest sampling instant -- the guard's output
        whose motor command the device echoed (``applied_command``, ``last_command_seq``),
        else the calibration's inverse of the echoed command; ``applied_command`` [1/32767 of
        full scale]; ``commanded_force_n`` [N]: the force sent last; ``device_time_s`` [s];
        ``report_latency_us`` and ``response_us`` [us]: arrival of the report and departure of
        the command after its sampling instant; ``device_rx_errors``; ``armed`` (1 or 0). No
        accelerations: a rig cannot measure them.
        """
        if not self._stepped or self._report is None:
            return {}
        r = self._report
        return {
            "force_n": self._force_applied,
            "applied_command": float(r.applied_command),
            "commanded_force_n": self._force_sent,
            "device_time_s": r.device_time_us * 1e-6,
            "report_latency_us": self._latency_s * 1e6,
            "response_us": self._response_s * 1e6,
            "device_rx_errors": float(r.rx_errors),
            "armed": 1.0 if self._lifecycle.armed else 0.0,
        }

    def run_statistics(self) -> dict[str, float]:
        """Real-time and link figures of the run since :meth:`reset` (flat, numeric: the runner
        merges them into the summary and the MCAP ``/metrics``).

        ``hw_control_period_s``; ``hw_cycles`` (reports answered); ``hw_jitter_p50_us``,
        ``hw_jitter_p99_us``, ``hw_jitter_max_us``: ``|s_k - s_{k-1} - n T|`` of successive
        command departures ``s`` (``n`` ticks apart); ``hw_response_p50_us``, ``_p99_us``,
        ``_max_us``: departure after the report's sampling instant (mapped to the host clock);
        ``hw_late_cycles`` (response > ``late_threshold_s``), ``hw_missed_cycles`` (ticks
        without a command: ``hw_reports_lost`` plus ``hw_skipped_reports``, those received while
        a newer one was waiting, which a host that fell behind does not answer);
        ``hw_commands_sent``,
        ``hw_commands_confirmed`` (echoed in the next report), ``hw_command_success_rate``;
        ``hw_reports_lost`` (device sequence gaps), ``hw_frames_rejected`` (corrupted, cut or
        lengthened frames dropped by the host's decoder), ``hw_device_rx_errors`` (host frames
        the device dropped during the run); ``hw_faults`` (latched faults), ``hw_fault_flags``
        (device bits, OR-ed).
        """
        s = self._stats
        jitter = np.frombuffer(s["jitter"], dtype=np.float64) if len(s["jitter"]) else None
        response = np.frombuffer(s["response"], dtype=np.float64) \
            if len(s["response"]) else None

        def pct(a, q):
            return float(np.percentile(a, q) * 1e6) if a is not None else math.nan

        sent = s["sent"]
        end = s["end"] or self._link_counts()
        rejected = end[0] - s["rejected0"]
        lost = end[1] - s["lost0"]
        rx_errors = 0
        if self._report is not None and s["rx_errors0"] is not None:
            rx_errors = (self._report.rx_errors - s["rx_errors0"]) & 0xFFFF
        return {
            "hw_control_period_s": self._dt,
            "hw_cycles": float(s["cycles"]),
            "hw_jitter_p50_us": pct(jitter, 50),
            "hw_jitter_p99_us": pct(jitter, 99),
            "hw_jitter_max_us": float(jitter.max() * 1e6) if jitter is not None else math.nan,
            "hw_response_p50_us": pct(response, 50),
            "hw_response_p99_us": pct(response, 99),
            "hw_response_max_us": float(response.max() * 1e6) if response is not None
            else math.nan,
            "hw_late_cycles": float(s["late"]),
            "hw_missed_cycles": float(s["missed"]),
            "hw_skipped_reports": float(s["skipped"]),
            "hw_commands_sent": float(sent),
            "hw_commands_confirmed": float(s["confirmed"]),
            "hw_command_success_rate": s["confirmed"] / sent if sent else math.nan,
            "hw_reports_lost": float(lost),
            "hw_frames_rejected": float(rejected),
            "hw_device_rx_errors": float(rx_errors),
            "hw_faults": float(s["faults"]),
            "hw_fault_flags": float(s["fault_flags"]),
        }

    @property
    def late_cycles(self) -> tuple[tuple[float, float, float], ...]:
        """Every late cycle of this run: ``(t_s, report_latency_us, response_us)`` -- the
        report's time [s since reset], how long after its sampling instant it arrived and when
        the command left [us]. A late report (the link or the device) shows a large latency; a
        late host answers an on-time report late."""
        return tuple(((t - self._t0_us) * 1e-6, lat * 1e6, resp * 1e6)
                     for t, lat, resp in self._stats["late_ticks"])

    def clear_faults(self) -> None:
        """Clear the latched faults (CLEAR_FAULT to the device; reconnect if the link was lost).
        Never arms: the next :meth:`reset` does.

        Raises
        ------
        FaultLatchedError
            The device keeps a fault whose cause is still present (e.g. an end stop pressed).
        """
        self._require_open_adapter()
        if self._lifecycle.armed:
            raise HardwareError("clear_faults() while armed: stop the run first")
        if self._transport is None:  # the link was lost: start the session over
            self._lifecycle.to(AdapterState.DISCONNECTED, "reconnecting to clear faults")
            self._connect()
        seq = self._seq.next()
        self._send(ClearFault(seq, 0xFFFF))
        answer = self._await_answer(ClearFault.TYPE, seq)
        if isinstance(answer, Nack):
            raise FaultLatchedError(f"device keeps faults {_fault_names(answer.detail)} "
                                    f"(NACK {NackCode(answer.error).name}): their cause persists")
        self.faults.clear()
        self.fault_flags = 0
        self._lifecycle.to(AdapterState.CONFIGURED, "faults cleared")

    def close(self) -> None:
        """Zero force and DISARM if armed, then close the port. Idempotent."""
        if self._lifecycle.state is AdapterState.DISCONNECTED and self._transport is None:
            return
        try:
            if self._lifecycle.armed:
                self._stop_motor("close")
        finally:
            if self._transport is not None:
                self._transport.close()
                self._transport = None
            self._restore_signals()
            self._restore_priority()
            _OPEN.discard(self)
            self._lifecycle.to(AdapterState.DISCONNECTED, "close")

    def __del__(self):  # last resort only: use close() or a with block
        with contextlib.suppress(Exception):
            if getattr(self, "_transport", None) is not None:
                self.close()

    # -- connection ---------------------------------------------------------------------------

    def _connect(self) -> None:
        try:
            self._transport = SerialTransport(self.port, baudrate=self._baudrate)
        except TransportError as exc:
            raise HandshakeError(f"cannot open {self.port!r}: {exc}") from exc
        try:
            self._handshake()
            self._configure()
        except BaseException:
            if self._transport is not None:
                self._transport.close()
                self._transport = None
            raise
        self._install_signals()
        self._raise_priority()
        _OPEN.add(self)
        self._lifecycle.to(AdapterState.CONFIGURED, "handshake and configuration done")

    def _handshake(self) -> None:
        cal = self.calibration
        info = None
        for _ in range(self._handshake_retries):
            seq = self._seq.next()
            self._send(Hello(seq))
            deadline = time.monotonic() + self._handshake_timeout
            while info is None and time.monotonic() < deadline:
                for m in self._receive(max(0.0, deadline - time.monotonic())):
                    if isinstance(m, DeviceInfo) and m.hello_seq == seq:
                        info = m
                    elif isinstance(m, Nack) and m.rejected_seq == seq and \
                            m.error == NackCode.INCOMPATIBLE_VERSION:
                        raise HandshakeError(
                            f"device speaks protocol {m.detail & 0xFF}.{m.detail >> 8}, host "
                            f"{PROTOCOL_MAJOR}.x: incompatible")
            if info is not None:
                break
        if info is None:
            raise HandshakeError(f"no DEVICE_INFO from {self.port!r} after "
                                 f"{self._handshake_retries} HELLOs of "
                                 f"{self._handshake_timeout * 1e3:.0f} ms")
        if info.protocol_major != PROTOCOL_MAJOR:
            raise HandshakeError(f"device protocol {info.protocol_major}.{info.protocol_minor}, "
                                 f"host {PROTOCOL_MAJOR}.x: incompatible")
        if cal.device_id is not None and info.device_id != cal.device_id:
            raise HandshakeError(f"device_id {info.device_id:#010x} is not the calibrated rig "
                                 f"{cal.device_id:#010x}")
        for name, own, device in (("pole", cal.pole_counts_per_rev, info.pole_counts_per_rev),
                                  ("cart", cal.cart_counts_per_rev, info.cart_counts_per_rev)):
            if own and device and own != device:
                raise HandshakeError(f"{name} encoder: device has {device} counts/rev, the "
                                     f"calibration {own}")
        self.device_info = info

    def _configure(self) -> None:
        cal = self.calibration
        seq = self._seq.next()
        self._send(Configure(seq, self._period_us, self._watchdog_us, self._command_limit,
                             cal.pole_counts_per_rev, cal.cart_counts_per_rev))
        answer = self._await_answer(Configure.TYPE, seq)
        if isinstance(answer, Nack):
            raise DeviceRefusedError(f"CONFIGURE refused: {NackCode(answer.error).name} "
                                     f"(detail {answer.detail})", answer.error, answer.detail)
        report = self._fresh_report()
        self._start_estimators(report)

    def _require_open_adapter(self) -> None:
        if self._lifecycle.state is AdapterState.DISCONNECTED and self._transport is None:
            raise HardwareError("the adapter is closed")

    def _require_connected(self) -> None:
        self._require_open_adapter()
        if self._transport is None:
            raise FaultLatchedError(f"link lost ({'; '.join(self.faults)}): clear_faults() "
                                    "reconnects")

    # -- signals -------------------------------------------------------------------------------

    def _install_signals(self) -> None:
        if not self._handle_signals or self._previous_sigterm is not None or \
                threading.current_thread() is not threading.main_thread():
            return

        def on_sigterm(signum, frame):
            raise SignalExit(128 + signum)

        self._previous_sigterm = signal.signal(signal.SIGTERM, on_sigterm)

    def _restore_signals(self) -> None:
        if self._previous_sigterm is not None and \
                threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._previous_sigterm)
        self._previous_sigterm = None

    def _raise_priority(self) -> None:
        if self._realtime_priority is None or self._previous_scheduler is not None:
            return
        try:
            previous = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self._realtime_priority))
        except (PermissionError, OSError, AttributeError) as exc:
            warnings.warn(f"HardwareCartPendulum: SCHED_FIFO {self._realtime_priority} refused "
                          f"({exc}); the control loop runs under normal scheduling",
                          stacklevel=3)
            return
        self._previous_scheduler = previous

    def _restore_priority(self) -> None:
        if self._previous_scheduler is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, *self._previous_scheduler)
            self._previous_scheduler = None

    # -- arming and stopping ------------------------------------------------------------------

    def _arm(self) -> None:
        seq = self._seq.next()
        self._send(Arm(seq))
        answer = self._await_answer(Arm.TYPE, seq)
        if isinstance(answer, Nack):
            try:
                code = NackCode(answer.error).name
            except ValueError:  # a code of a newer minor version: still a refusal
                code = str(answer.error)
            raise DeviceRefusedError(f"ARM refused: {code} (detail {answer.detail:#x})",
                                     answer.error, answer.detail)
        self._homing_guard.reset()
        self._sent = None
        self._force_sent = self._force_applied = 0.0
        self._lifecycle.to(AdapterState.ARMED, "ARM acknowledged")
        # Reports queued before the ACK were sampled before the ARM: start from one after it.
        report = self._fresh_report()
        if report.device_state != DeviceState.ARMED:
            reason = (f"device not armed after ARM (state {DeviceState(report.device_state).name}"
                      f", faults {_fault_names(report.fault_flags)})")
            self._latch_fault(reason, report.fault_flags)
            raise FaultLatchedError(reason)

    def _stop_motor(self, reason: str) -> None:
        """Zero force, then DISARM and wait for its ACK; to ``configured`` (or ``fault`` if the
        link fails meanwhile). Never raises for the link: the device watchdog is the backstop.

        The zero command is preceded by a 0x00 so that the device drops any fragment an
        interrupted write (Ctrl-C, SIGTERM) may have left, instead of merging it with this one.
        """
        t = self._transport
        if t is not None:
            try:
                t.send_frame(b"\x00" + encode_frame(ForceCommand(self._seq.next(), 0)))
                self._force_sent = 0.0
                seq = self._seq.next()
                t.send(Disarm(seq))
            except TransportError as exc:
                self._lose_link(f"{reason}: {exc}", raise_error=False)
                return
            try:
                self._await_answer(Disarm.TYPE, seq, raise_on_timeout=False)
            except LinkLostError:
                return
        if self._lifecycle.state is not AdapterState.FAULT:
            self._lifecycle.to(AdapterState.CONFIGURED, f"motor stopped ({reason})")

    def _latch_fault(self, reason: str, flags: int) -> None:
        self.faults.append(reason)
        self.fault_flags |= flags
        self._stats["faults"] += 1
        self._stats["fault_flags"] |= flags
        self.stop_reason = reason
        if self._lifecycle.armed:
            self._stop_motor(reason)
        if self._lifecycle.state is not AdapterState.DISCONNECTED:
            self._lifecycle.to(AdapterState.FAULT, reason)

    def _lose_link(self, detail: str, raise_error: bool = True) -> None:
        """The link failed: best-effort zero + DISARM, port closed, fault latched."""
        reason = f"link lost: {detail}"
        self.faults.append(reason)
        self._stats["faults"] += 1
        self.stop_reason = reason
        self._reset_next_step = True
        t, self._transport = self._transport, None
        if t is not None:
            with contextlib.suppress(TransportError, OSError):
                t.send_frame(b"\x00" + encode_frame(ForceCommand(self._seq.next(), 0)))
                t.send(Disarm(self._seq.next()))
            t.close()
        if self._lifecycle.state not in (AdapterState.FAULT, AdapterState.DISCONNECTED):
            self._lifecycle.to(AdapterState.FAULT, reason)
        if raise_error:
            raise LinkLostError(reason)

    def _link_counts(self) -> tuple[int, int]:
        """(frames rejected by the host decoder, device frames lost) so far."""
        t = self._transport
        return (t.decoder.rejected_total if t is not None else 0, self._device_seq.lost)

    def _last(self, reason: str, discount: float, obs) -> dm_env.TimeStep:
        # The run's link figures end with its last report, not with the stop that follows.
        self._stats["end"] = self._link_counts()
        self.stop_reason = reason
        self._reset_next_step = True
        if self._lifecycle.armed:
            self._stop_motor(reason)
        return dm_env.TimeStep(dm_env.StepType.LAST, 0.0, discount, obs)

    # -- reaching the initial state -----------------------------------------------------------

    def _reach_initial_state(self) -> None:
        """Answer every report with a homing (or zero) force until the initial state holds."""
        if self.initial == "current":
            return
        cal = self.calibration
        hold = max(1, round(self._rest_hold / self._dt))
        pole_band = max(1, math.floor(self._rest_angle / cal.pole_encoder.step))
        cart_band = max(1, math.floor(self._home_tol / cal.cart_encoder.step))
        rest = RestDetector(pole_band, cart_band, hold)
        hanging = self.initial == "hanging"
        if not hanging and abs(self._x) > self._home_tol:
            raise HardwareError(f"initial='upright' needs the cart centred (|x| <= "
                                f"{self._home_tol:g} m), it is at x = {self._x:.4f} m: it "
                                "cannot be homed with the pole up")
        deadline = time.monotonic() + self._reset_timeout
        upright_ticks = 0
        self._homing.reset()
        while True:
            if hanging:
                f = self._homing.force(self._x, self._x_dot, self._theta_dot, damp_swing=True)
                force, _ = self._homing_guard.filter(f, 0.0)
            else:
                force = 0.0
            self._send_force(force)
            previous_tick = self._tick_us
            r = self._next_report()
            ticks = (r.device_time_us - previous_tick) // self._period_us
            if r.fault_flags or r.device_state != DeviceState.ARMED:
                reason = f"device fault during reset: {_fault_names(r.fault_flags)}"
                self._latch_fault(reason, r.fault_flags)
                raise FaultLatchedError(reason)
            if self._implausible is not None:
                self._latch_fault(self._implausible, 0)
                raise FaultLatchedError(self._implausible)
            if hanging:
                centred = abs(self._x) <= self._home_tol
                if rest.update(r.pole_counts, r.cart_counts, ticks) and centred:
                    error = abs(wrap_to(self._theta, math.pi) - math.pi)
                    if error > self._hanging_tol:
                        raise HardwareError(
                            f"the pendulum rests at theta = {self._theta:.3f} rad, "
                            f"{error:.3f} rad from hanging: check the calibration's "
                            "pole_encoder.reference_counts/reference_rad")
                    return
            else:
                upright = abs(wrap_to(self._theta, 0.0)) <= self._upright_tol
                upright_ticks = upright_ticks + ticks if upright else 0
                if upright_ticks >= hold:
                    return
            if time.monotonic() > deadline:
                raise HardwareError(
                    f"reset: initial state {self.initial!r} not reached within "
                    f"{self._reset_timeout:g} s (x = {self._x:.4f} m, theta = "
                    f"{self._theta:.3f} rad); motor stopped")

    def _rereference(self) -> None:
        """Shift the pole reference by whole turns so that theta starts within pi of the
        initial state (the encoder counts turns; the interface does not wrap theta)."""
        centre = {"hanging": math.pi, "upright": 0.0}.get(self.initial)
        if centre is None:
            return
        turns = round((self._theta - wrap_to(self._theta, centre)) / (2.0 * math.pi))
        if turns:
            self._pole_ref_counts += turns * self.calibration.pole_counts_per_rev
            self._theta -= 2.0 * math.pi * turns
            self._pole_estimator.reset(self._theta, self._theta_dot)

    # -- the cycle ----------------------------------------------------------------------------

    def _send_force(self, force: float) -> None:
        """Send the command for ``force`` [N] answering the current report; time it."""
        command = self.calibration.motor_command(force)
        seq = self._seq.next()
        t = self._transport
        if t is None:
            raise LinkLostError(self.stop_reason or "link lost")
        try:
            t.send(ForceCommand(seq, command))
        except TransportError as exc:
            self._lose_link(str(exc))
        now = time.perf_counter()
        self._sent = (seq, command, force)
        self._force_sent = force
        s = self._stats
        s["sent"] += 1
        expected = self._offset + self._tick_us * 1e-6
        self._response_s = response = now - expected
        s["response"].append(response)
        if response > self._late:
            s["late"] += 1
            s["late_ticks"].append((self._tick_us, self._latency_s, response))
        if self._last_send_s is not None:
            n = (self._tick_us - self._last_send_tick) // self._period_us
            s["jitter"].append(abs(now - self._last_send_s - n * self._dt))
        self._last_send_s = now
        self._last_send_tick = self._tick_us

    def _next_report(self) -> StateReport:
        """Wait (until an absolute deadline) for the next report; take the newest if several
        are queued (the skipped ticks are missed cycles); update the observation from it."""
        inbox = self._inbox
        if not inbox:
            deadline = self._offset + (self._tick_us + self._period_us) * 1e-6 + \
                self._link_timeout
            while not inbox:
                # Read before judging: a host that was itself descheduled past the deadline
                # finds the reports waiting, and the link is fine.
                self._receive(max(0.0, deadline - time.perf_counter()))
                if not inbox and time.perf_counter() >= deadline:
                    self._lose_link(f"no state report within {self._link_timeout * 1e3:.0f} ms "
                                    "of its expected arrival (host-side watchdog)")
        self._receive(0.0)  # whatever else has already arrived: answer only the newest
        arrival, report = inbox.pop()
        stale = len(inbox)
        inbox.clear()
        ticks = (report.device_time_us - self._tick_us) // self._period_us
        s = self._stats
        s["cycles"] += 1
        s["missed"] += max(0, ticks - 1)
        s["skipped"] += stale
        self._latency_s = arrival - self._offset - report.device_time_us * 1e-6
        self._take(report, max(1, ticks))
        return report

    def _take(self, report: StateReport, ticks: int) -> None:
        """The observation and the command echo from ``report``, ``ticks`` periods after the
        previous one (missing samples are interpolated for the velocity estimator)."""
        cal = self.calibration
        theta = cal.pole_reference_rad + (report.pole_counts - self._pole_ref_counts) * \
            cal.pole_encoder.step
        x = cal.x_from_counts(report.cart_counts)
        span = ticks * self._dt
        self._implausible = None
        if abs(theta - self._theta) > self._max_pole_rate * span:
            self._implausible = (f"pole encoder jumped {theta - self._theta:+.4f} rad in "
                                 f"{span * 1e3:g} ms (> {self._max_pole_rate:g} rad/s): glitch")
        elif abs(x - self._x) > self._max_cart_speed * span:
            self._implausible = (f"cart encoder jumped {x - self._x:+.5f} m in "
                                 f"{span * 1e3:g} ms (> {self._max_cart_speed:g} m/s): glitch")
        if ticks == 1:
            self._theta_dot = self._pole_estimator.update(theta)
            self._x_dot = self._cart_estimator.update(x)
        elif ticks > _MAX_INTERPOLATED_TICKS:  # a pause between runs, not a lost report
            self._pole_estimator.reset(theta, (theta - self._theta) / span)
            self._cart_estimator.reset(x, (x - self._x) / span)
            self._theta_dot, self._x_dot = self._pole_estimator.velocity, \
                self._cart_estimator.velocity
        else:
            th0, x0 = self._theta, self._x
            for i in range(1, ticks + 1):
                a = i / ticks
                self._theta_dot = self._pole_estimator.update(th0 + a * (theta - th0))
                self._x_dot = self._cart_estimator.update(x0 + a * (x - x0))
        self._theta, self._x = theta, x
        self._tick_us = report.device_time_us
        self._report = report
        sent = self._sent
        if sent is not None:
            if report.last_command_seq == sent[0] and report.applied_command == sent[1]:
                self._stats["confirmed"] += 1
                self._force_applied = sent[2]
                self._sent = None
            else:
                self._force_applied = cal.force_from_command(report.applied_command)
        else:
            self._force_applied = cal.force_from_command(report.applied_command)

    def _observation(self) -> dict[str, np.float64]:
        return {"theta": np.float64(self._theta), "theta_dot": np.float64(self._theta_dot),
                "x": np.float64(self._x), "x_dot": np.float64(self._x_dot)}

    def _start_estimators(self, report: StateReport) -> None:
        cal = self.calibration
        self._tick_us = report.device_time_us
        self._report = report
        self._theta = cal.pole_reference_rad + (report.pole_counts - self._pole_ref_counts) * \
            cal.pole_encoder.step
        self._x = cal.x_from_counts(report.cart_counts)
        self._pole_estimator.reset(self._theta, 0.0)
        self._cart_estimator.reset(self._x, 0.0)
        self._theta_dot = self._x_dot = 0.0
        self._implausible = None

    def _fresh_report(self) -> StateReport:
        """A report newer than any seen so far (waits up to the link timeout + 2 periods)."""
        self._inbox.clear()
        deadline = time.perf_counter() + self._link_timeout + 2 * self._dt
        while not self._inbox:
            self._receive(max(0.0, deadline - time.perf_counter()))
            if not self._inbox and time.perf_counter() >= deadline:
                if self._report is None:
                    raise HandshakeError("the device sends no state reports after CONFIGURE")
                self._lose_link("no state report (host-side watchdog)")
        if self._report is None:
            arrival, report = self._inbox.pop()
            self._inbox.clear()
            return report
        return self._next_report()

    # -- messages -----------------------------------------------------------------------------

    def _send(self, message) -> None:
        t = self._transport
        if t is None:
            raise LinkLostError(self.stop_reason or "link lost")
        try:
            t.send(message)
        except TransportError as exc:
            self._lose_link(str(exc))

    def _receive(self, timeout_s: float) -> list:
        """Read what arrives within ``timeout_s``; reports go to the inbox, the rest is
        returned (and kept for :meth:`_await_answer`)."""
        t = self._transport
        if t is None:
            raise LinkLostError(self.stop_reason or "link lost")
        try:
            messages = t.receive(timeout_s)
        except TransportError as exc:
            self._lose_link(str(exc))
        if not messages:
            return messages
        arrival = time.perf_counter()
        others = []
        for m in messages:
            self._device_seq.observe(m.seq)
            if type(m) is StateReport:
                sample = arrival - m.device_time_us * 1e-6
                offset = self._offset
                if offset is None or sample < offset:
                    self._offset = sample
                else:
                    # Follow a device clock slower than the host's by up to _DRIFT.
                    self._offset = min(sample, offset + _DRIFT * self._dt)
                if m.device_time_us > self._tick_us or self._report is None:
                    self._inbox.append((arrival, m))
            else:
                others.append(m)
                self._answers.append(m)
        return others

    def _await_answer(self, request_type: int, seq: int, raise_on_timeout: bool = True):
        """The ACK or NACK of the request (``request_type``, ``seq``)."""
        deadline = time.monotonic() + _ANSWER_TIMEOUT_S
        expired = False
        while True:
            for m in list(self._answers):
                if (type(m) is Ack and m.acked_type == request_type and m.acked_seq == seq) or \
                        (type(m) is Nack and m.rejected_type == request_type
                         and m.rejected_seq == seq):
                    self._answers.clear()
                    return m
            if expired:
                if raise_on_timeout:
                    self._lose_link(f"no answer to request type {request_type:#04x} within "
                                    f"{_ANSWER_TIMEOUT_S * 1e3:.0f} ms")
                return None
            remaining = deadline - time.monotonic()
            expired = remaining <= 0  # one more read after the deadline, then judge
            self._receive(max(0.0, remaining))

    def _reset_statistics(self) -> None:
        t = getattr(self, "_transport", None)
        rejected0 = t.decoder.rejected_total if t is not None else 0
        report = getattr(self, "_report", None)
        self._stats: dict[str, Any] = {
            "cycles": 0, "sent": 0, "confirmed": 0, "late": 0, "missed": 0, "skipped": 0,
            "faults": 0, "fault_flags": 0, "late_ticks": [], "jitter": array("d"),
            "response": array("d"), "rejected0": rejected0,
            "lost0": self._device_seq.lost if hasattr(self, "_device_seq") else 0,
            "rx_errors0": report.rx_errors if report is not None else None,
            "end": None,
        }
        self._last_send_s = None
        self._implausible = None
