"""The real rig behind the plant interface: :class:`HardwareCartPendulum`.

The same :class:`dm_env.Environment` as :class:`ftsmc.envs.mujoco_rig.MujocoCartPendulum` (specs,
units, sign convention, control period, :class:`ftsmc.envs.safety.SafetyGuard` in front of the
motor; see :mod:`ftsmc.envs.interface`), implemented over the serial protocol of
``docs/protocol.md``. The two never import each other; they share :mod:`ftsmc.envs.sensors` (the
velocity-from-counts estimator and the encoder scale) and :mod:`ftsmc.envs.safety`.

The adapter composes small parts, each with one job:

* :mod:`.options` -- :class:`~ftsmc.envs.hardware.options.HardwareOptions`, every option validated;
* :mod:`.session` -- the port, handshake, configuration, requests, the report stream with the
  host's map of the device clock, the lifecycle, latched faults, the SIGTERM guard;
* :mod:`.observer` -- reports to observations, the glitch and stuck-encoder checks;
* :mod:`.homing` -- what :meth:`~HardwareCartPendulum.reset` does before a run;
* :mod:`.stats` -- :class:`~ftsmc.envs.hardware.stats.CycleStatistics`, the real-time figures.

Observation semantics: the device latches both encoders at every tick ``t_k`` of its clock and
sends a STATE_REPORT; the observation for time ``t_k`` is derived from that report alone.
:meth:`~HardwareCartPendulum.step` sends the force command that answers the report returned
last and waits for the next one: the command is held from its arrival until the next command
(zero-order hold, as in simulation, shifted by the link latency that
:meth:`~HardwareCartPendulum.run_statistics` reports). A command is *late* if it leaves more
than ``late_threshold_s`` after its report's sampling instant, and a host that fell behind
answers only the newest report (no catch-up burst): the ticks it skipped are *missed* cycles.

See ``docs/hardware.md`` for wiring, the calibration file, the safety behaviour and the
lifecycle diagram (also in :mod:`ftsmc.envs.hardware.lifecycle`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import math
import os
import warnings
from typing import Any

import dm_env

from ftsmc.errors import ConfigError, DeadlineMissedError, RunStoppedError, SafetyStopError
from ftsmc.models import CartPoleParameters

from ..interface import cart_pole_observation_spec, force_action_spec
from ..safety import (
    SafetyGuard,
    UnsafeCommandError,
    command_from_action,
    stop_cause,
    stopped_error,
)
from ..signals import Terminated
from .calibration import Calibration, load_calibration
from .deadline import DeadlineBudget
from .homing import HomingController, reach_initial_state
from .lifecycle import (
    AdapterState,
    DeviceFaultError,
    FaultLatchedError,
    ForeignFramesError,
    HardwareError,
    Lifecycle,
)
from .observer import BalanceWatch, StateObserver, StuckEncoderMonitor
from .options import INITIAL_STATES, HardwareOptions
from .protocol import DeviceState, StateReport
from .session import DeviceSession, fault_names, switch_names
from .stats import CycleStatistics

__all__ = ["INITIAL_STATES", "HardwareCartPendulum", "SignalExit"]

#: What SIGTERM raises while an adapter is connected (exit status 143): the process's one
#: SIGTERM guard (:mod:`ftsmc.envs.signals`), so ``with``/``finally`` blocks stop the motor.
SignalExit = Terminated


class HardwareCartPendulum(dm_env.Environment):
    """The cart-inverted pendulum rig over its serial link (see :mod:`ftsmc.envs.interface`).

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
        The rig's calibration (:mod:`ftsmc.envs.hardware.calibration`); required with ``arm=True``,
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
        Low-pass cut-off of the velocity estimator [Hz] (default 50, as the MuJoCo rig), or the
        observer's double pole.
    velocity_estimator : {"lowpass", "observer"}
        The velocity estimator (:class:`ftsmc.envs.sensors.CountsVelocityEstimator`, the MuJoCo
        rig's option of the same name); default ``lowpass``.
    watchdog_timeout_s : float
        Device watchdog [s] (default 100 ms, :mod:`ftsmc.envs.hardware.options`): motor off when
        commands stop for this long.
    link_timeout_s : float
        Host-side watchdog [s] (default 250 ms): no state report this long after it was due (or
        after the host started waiting, if later) means the link is lost (motor stopped,
        :class:`LinkLostError`).
    late_threshold_s : float or None
        A command is late when it leaves more than this after its report's sampling instant
        [s] (default half a period).
    handshake_timeout_s, handshake_retries : float, int
        Wait per HELLO for DEVICE_INFO [s] (default 0.25, the link time-out) and tries
        (default 5).
    reset_timeout_s : float
        Longest :meth:`reset` may wait for the initial state [s] (default 120: damping a pole
        that fell from upright after a run takes about 52 s, ``docs/hardware.md``).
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
    stuck_window_s, stuck_force_n, stuck_cart_speed_change_m_s : float
        Stuck or disconnected encoder (:mod:`ftsmc.envs.hardware.observer`): ``stuck_force_n`` of
        one sign for ``stuck_window_s`` of device time without a cart count, or a cart velocity
        change of ``stuck_cart_speed_change_m_s`` within the window without a pole count,
        latches a fault (defaults 0.25 s, 4 N, 0.3 m/s). The device runs its own check with the
        same window and force (CONFIGURE); this one is the host's second line.
    stuck_balance_s : float
        While a run is under way, the pole within 0.1 rad of upright for this long [s of device
        time] with the cart count unchanged latches a stuck cart encoder (default 1.5 s:
        :class:`~ftsmc.envs.hardware.observer.BalanceWatch`).
    baudrate : int
        UART rate [bit/s] (ignored by USB CDC and ptys).
    handle_signals : bool
        Turn SIGTERM into :class:`SignalExit` while connected (main thread only), so that a
        ``with`` block or ``finally`` stops the motor (default True).
    realtime_priority : "auto", int or None
        Real time (:mod:`ftsmc.envs.hardware.realtime`): the calling thread under ``SCHED_FIFO``
        at this priority (1-99; ``"auto"``, the default: 50) and ``mlockall`` while connected,
        no garbage collection while armed; all restored at :meth:`close`. Each needs a
        permission (root or ``CAP_SYS_NICE``; ``CAP_IPC_LOCK``): what is refused is said in one
        line on stderr and the loop runs on. ``0`` or ``None``: none of it.
    deadline_missed_max : int or None
        Deadline budget (:mod:`ftsmc.envs.hardware.deadline`): the run ends
        (:class:`ftsmc.errors.DeadlineMissedError`, ``"deadline: ..."``) when more control
        cycles than this in a row go without a command in time, in device time (default
        ``None``: the cycles of 20 ms, 20 at 1 kHz; the reason is in
        :mod:`ftsmc.envs.hardware.options`).
    deadline_late_max_fraction, deadline_window_s : float
        ... or when more than this share (default 0.1) of the ticks of the last
        ``deadline_window_s`` of device time (default 1 s) were late or missed.

    Attributes
    ----------
    state : AdapterState
        ``disconnected``, ``configured``, ``armed``, ``running`` or ``fault``.
    guard : ftsmc.envs.safety.SafetyGuard
        The guard every command passes.
    time : float
        Time of the latest observation since :meth:`reset` [s] (device clock).
    stop_reason : str or None
        Why the run ended.
    stop_error : ftsmc.errors.RunStoppedError or None
        The run's stop as an exception (a device or sensor fault: :class:`DeviceFaultError`; a
        guard stop: :class:`ftsmc.errors.SafetyStopError`), None for "duration reached".
    faults : list of str
        Latched faults (host and device), until :meth:`clear_faults`.
    device_info : ftsmc.envs.hardware.protocol.DeviceInfo
        The handshake's answer.
    calibration : Calibration
    nominal_params : ftsmc.models.CartPoleParameters
        The calibration's ``model`` table, else the paper's parameters.
    """

    def __init__(self, *, port: str, calibration: Calibration | dict | str | os.PathLike |
                 None = None, **options: Any):
        unknown = set(options) - set(HardwareOptions.names())
        if unknown:
            name = sorted(unknown)[0]
            raise ConfigError(name, "an option of the hardware adapter", options[name])
        self.options = o = HardwareOptions(
            port=port, calibration=load_calibration(calibration),
            calibration_given=calibration is not None, **options)
        self.port, self.arm, self.initial = o.port, o.arm, o.initial
        self.calibration = cal = o.calibration
        self.force_limit_n = o.force_limit_n
        self._dt = o.dt
        self.guard = SafetyGuard(force_limit_n=o.force_limit_n,
                                 rate_limit_n_per_s=o.rate_limit_n_per_s, control_timestep_s=o.dt,
                                 soft_rail_limit_m=o.soft_rail_m, nonfinite=o.nonfinite)
        self._homing_guard = SafetyGuard(force_limit_n=o.homing_force_limit_n,
                                         control_timestep_s=o.dt)
        self._homing = HomingController(o.dt)
        self.nominal_params = cal.model or CartPoleParameters()
        self._observation_spec = cart_pole_observation_spec()
        self._action_spec = force_action_spec(o.force_limit_n)
        self.observer = StateObserver(
            cal, o.dt, o.velocity_cutoff_hz, o.max_pole_rate_rad_s, o.max_cart_speed_m_s,
            StuckEncoderMonitor(round(o.stuck_window_s * 1e6), o.stuck_force_n,
                                o.stuck_cart_speed_change_m_s, o.period_us),
            o.velocity_estimator)
        self._balance = BalanceWatch(round(o.stuck_balance_s * 1e6))
        self.session = DeviceSession(o, self._on_fault)
        self.stats = CycleStatistics()
        self.deadline = self._new_budget()
        self._cycle = (1, True)  # the last report: (ticks since the one before, echoed)
        self._foreign0 = 0
        self.stop_reason: str | None = None
        self.stop_error: RunStoppedError | None = None
        self.time = 0.0
        self._reset_next_step = True
        self._stop_cause: str | None = None  # why a step() raised, if it did
        self._stepped = False
        self._t0_us = 0
        self._sent: tuple[int, int, float] | None = None  # (seq, command, force) unconfirmed
        self._force_applied = self._force_sent = 0.0
        self._last_send: tuple[float, int] | None = None  # (departure [s], tick [us])
        self._response_s = self._latency_s = 0.0
        self.observer.start(self.session.connect())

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
        """The adapter's :class:`~ftsmc.envs.hardware.lifecycle.AdapterState`."""
        return self.session.lifecycle.state

    @property
    def lifecycle(self) -> Lifecycle:
        """The state and the record of every transition."""
        return self.session.lifecycle

    @property
    def faults(self) -> list[str]:
        """Latched faults (host and device), until :meth:`clear_faults`."""
        return self.session.faults

    @property
    def fault_flags(self) -> int:
        return self.session.fault_flags

    @property
    def device_info(self):
        return self.session.device_info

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
        s = self.session
        self._require_connected()
        self._foreign0 = s.foreign_frames
        if s.lifecycle.state is AdapterState.FAULT:
            raise FaultLatchedError(f"fault latched ({'; '.join(s.faults)}): deal with the "
                                    "cause, then call clear_faults() before reset()")
        if s.lifecycle.armed:
            s.stop_motor("reset")
        self.guard.reset()
        self.stop_reason = self.stop_error = self._stop_cause = None
        self._reset_next_step = True
        report = s.fresh_report()
        if report.fault_flags:
            names = fault_names(report.fault_flags)
            s.latch_fault(f"device fault latched: {names}", report.fault_flags)
            raise FaultLatchedError(f"device reports latched faults {names}; clear_faults() "
                                    "first (ftsmc rig clear-faults --port PORT)")
        if not self.arm:
            warnings.warn("HardwareCartPendulum: arm=False, a shadow run: the motor is never "
                          "armed and no command is sent", stacklevel=2)
        else:
            self._arm_and_home()
        centre = {"hanging": math.pi, "upright": 0.0}.get(self.initial)
        if centre is not None:
            self.observer.rereference(centre)
        self._reset_statistics()
        self._t0_us = self.observer.tick_us
        self.time = 0.0
        self._stepped = False
        self._reset_next_step = False
        if self.arm:
            s.lifecycle.to(AdapterState.RUNNING, "reset: initial state reached")
        return dm_env.TimeStep(dm_env.StepType.FIRST, None, None, self.observer.observation())

    def _arm_and_home(self) -> None:
        s = self.session
        self._homing_guard.reset()
        self._sent = None
        self._force_sent = self._force_applied = 0.0
        self.observer.update(s.arm(), 1, 0.0)
        try:
            reach_initial_state(self.initial, self.options, self.observer, self._homing,
                                self._homing_guard, self._homing_cycle)
        except DeviceFaultError as exc:
            s.latch_fault(exc.cause, s.report.fault_flags if s.report is not None else 0)
            raise
        except BaseException:
            if s.lifecycle.armed:
                s.stop_motor("reset interrupted")
            raise

    def _homing_cycle(self, force: float) -> tuple[StateReport, int, str | None]:
        self._send_force(force)
        previous = self.observer.tick_us
        fault = self._next_report() or self._foreign_cause()
        report = self.session.report
        return report, (report.device_time_us - previous) // self.options.period_us, fault

    def step(self, action) -> dm_env.TimeStep:
        """Send ``action`` (force [N] along +x, shape ``(1,)``) in answer to the last report and
        return the observation of the next one.

        The raw action is checked first (:func:`~ftsmc.envs.safety.command_from_action`, the
        check of every backend): a refused one stops the motor (zero, DISARM) and raises
        :class:`~ftsmc.envs.safety.UnsafeCommandError`. Before the first :meth:`reset`, after
        ``LAST`` and after a step that raised, ``step()`` raises
        :class:`~ftsmc.envs.safety.PlantStoppedError` and sends nothing: it never re-arms and
        never homes, only an explicit :meth:`reset` does."""
        if self._reset_next_step:
            if self.session.lifecycle.armed:  # a step that raised half-way: stop the motor
                self.session.stop_motor("step() after a stop")
            raise stopped_error(self.stop_reason or self._stop_cause)
        try:
            return self._step(action)
        except BaseException as exc:
            self._reset_next_step = True  # any raise ends the run: step() waits for reset()
            self._stop_cause = stop_cause(exc)
            raise

    def _step(self, action) -> dm_env.TimeStep:
        try:  # one check for every backend, on the raw action: nothing is converted first
            u = action if action.__class__ is float else command_from_action(action)
        except UnsafeCommandError as exc:
            self._refused(str(exc))
            raise
        s = self.session
        try:
            # The guard sees the cart position at the time the command is issued.
            force, stop = self.guard.filter(u, self.observer.x)
        except UnsafeCommandError as exc:
            self._refused(str(exc))
            raise
        running = s.lifecycle.state is AdapterState.RUNNING
        if running:
            self._send_force(force)
        else:
            self._force_sent = force
        sensor = self._next_report()
        report = s.report
        first, self._stepped = not self._stepped, True
        obs = self.observer.observation()
        ticks = (report.device_time_us - self._t0_us) // self.options.period_us
        self.time = ticks * self._dt
        if running and (report.fault_flags or report.device_state != DeviceState.ARMED):
            reason = (f"device fault: {fault_names(report.fault_flags)}" if report.fault_flags
                      else f"device left ARMED (state {DeviceState(report.device_state).name})")
            s.latch_fault(reason, report.fault_flags)
            return self._last(reason, 0.0, obs, DeviceFaultError(reason))
        if sensor is None and running:
            sensor = self._balance.update(report.device_time_us, report.cart_counts,
                                          self.observer.theta)
        if sensor is not None and (running or "glitch" in sensor):
            s.latch_fault(sensor, 0)
            return self._last(sensor, 0.0, obs, DeviceFaultError(sensor))
        loop = self._loop_stop(running, obs, first)
        if loop is not None:
            return loop
        if stop is not None:
            # Zero force was held over this period; the run ends here, as on the simulated rig.
            return self._last(stop, 0.0, obs, SafetyStopError(stop))
        if ticks >= self.options.max_ticks:
            return self._last("duration reached", 1.0, obs, None)
        return dm_env.TimeStep(dm_env.StepType.MID, 0.0, 1.0, obs)

    def _refused(self, reason: str) -> None:
        """The guard (or the wire check) refused a command: stop, never send it."""
        self.stop_reason = reason
        self.stop_error = SafetyStopError(reason)
        self._reset_next_step = True
        if self.session.lifecycle.armed:
            self.session.stop_motor("command refused by the guard")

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
        r = self.session.report
        if not self._stepped or r is None:
            return {}
        return {
            "force_n": self._force_applied,
            "applied_command": float(r.applied_command),
            "commanded_force_n": self._force_sent,
            "device_time_s": r.device_time_us * 1e-6,
            "report_latency_us": self._latency_s * 1e6,
            "response_us": self._response_s * 1e6,
            "device_rx_errors": float(r.rx_errors),
            "armed": 1.0 if self.session.lifecycle.armed else 0.0,
        }

    def run_statistics(self) -> dict[str, float]:
        """Real-time and link figures of the run since :meth:`reset` (flat, numeric: the runner
        merges them into the summary and the MCAP ``/metrics``).

        ``hw_control_period_s``; ``hw_cycles`` (reports answered); ``hw_jitter_p50_us``,
        ``hw_jitter_p99_us``, ``hw_jitter_max_us``: ``|s_k - s_{k-1} - n T|`` of successive
        command departures ``s`` (``n`` ticks apart; quantiles to 1 us); ``hw_response_p50_us``,
        ``_p99_us``, ``_max_us``: departure after the report's sampling instant (mapped to the
        host clock); ``hw_late_cycles`` (response > ``late_threshold_s``), ``hw_missed_cycles``
        (ticks without a command: ``hw_reports_lost`` plus ``hw_skipped_reports``, those
        received while a newer one was waiting, which a host that fell behind does not answer);
        ``hw_commands_sent``, ``hw_commands_confirmed`` (echoed in the next report),
        ``hw_command_success_rate``; ``hw_reports_lost`` (device sequence gaps),
        ``hw_frames_rejected`` (corrupted, cut or lengthened frames dropped by the host's
        decoder), ``hw_device_rx_errors`` (host frames the device dropped during the run);
        ``hw_faults`` (latched faults), ``hw_fault_flags`` (device bits, OR-ed).

        Deadline budget (:mod:`ftsmc.envs.hardware.deadline`): ``hw_deadline_missed_max``,
        ``hw_deadline_late_max_fraction``, ``hw_deadline_window_s`` (the budget),
        ``hw_deadline_late_cycles`` (commands the next report did not echo),
        ``hw_deadline_in_row_max`` (most late or missed cycles in a row),
        ``hw_deadline_window_max`` (most in one window), ``hw_deadline_held`` (1 or 0).
        Identity and stop: ``hw_foreign_frames`` (frames of another session the device dropped
        since :meth:`reset`), ``hw_disarm_confirmed`` (1, 0, NaN before the first stop),
        ``hw_disarm_retries`` (DISARMs sent again), ``hw_disarm_s`` (first DISARM to the
        confirming report).
        """
        s = self.session
        r = s.report
        out = self.stats.summary(self._dt, s.link_counts(),
                                 r.rx_errors if r is not None else None)
        out.update(self.deadline.summary())
        out["hw_foreign_frames"] = float(s.foreign_frames - self._foreign0)
        d = s.disarm
        out["hw_disarm_confirmed"] = math.nan if d is None else float(d.confirmed)
        out["hw_disarm_retries"] = math.nan if d is None else float(d.retries)
        out["hw_disarm_s"] = math.nan if d is None else d.elapsed_s
        return out

    @property
    def late_cycles(self) -> tuple[tuple[float, float, float], ...]:
        """Late cycles of this run (the last 1,000): ``(t_s, report_latency_us,
        response_us)`` -- the report's time [s since reset], how long after its sampling
        instant it arrived and when the command left [us]. A late report (the link or the
        device) shows a large latency; a late host answers an on-time report late."""
        return tuple(((t - self._t0_us) * 1e-6, lat * 1e6, resp * 1e6)
                     for t, lat, resp in self.stats.late_records)

    def clear_faults(self) -> None:
        """Clear the latched faults (CLEAR_FAULT to the device; reconnect if the link was lost).
        Never arms: the next :meth:`reset` does.

        Raises
        ------
        FaultLatchedError
            The device keeps a fault whose cause is still present (e.g. an end stop pressed).
        """
        self._require_open_adapter()
        reconnect = self.session.transport is None
        self.session.clear_faults()
        if reconnect:
            self.observer.start(self.session.report)

    def read_switches(self) -> list[str]:
        """The end-stop and e-stop inputs active now (``Switch`` names, ``[]`` when all are
        free; fail-safe: a broken wire reads as pressed, docs/protocol.md section 8.3).

        Armed, from the newest STATE_REPORT (the control loop sends no extra frame); else from
        a HEARTBEAT's DEVICE_HEARTBEAT, which carries them in every state (protocol 3.0).
        """
        self._require_connected()
        s = self.session
        if s.lifecycle.armed:
            return switch_names(s.report.switches)
        return switch_names(s.heartbeat().switches)

    def close(self) -> None:
        """Zero force and DISARM if armed, then close the port. Idempotent."""
        self.session.close()

    def __del__(self):  # last resort only: use close() or a with block
        with contextlib.suppress(Exception):
            if not self.session.closed:
                self.close()

    # -- the cycle ----------------------------------------------------------------------------

    def _send_force(self, force: float) -> None:
        """Send the command for ``force`` [N] answering the current report; time it."""
        if not isinstance(force, float) or not math.isfinite(force):
            # Defence in depth: only a finite real number ever reaches the wire.
            reason = f"force {force!r} refused before the wire: not a finite real number"
            self._refused(reason)
            raise UnsafeCommandError(reason)
        force = float(force)
        command = self.calibration.motor_command(force)
        seq, now = self.session.send_force(command)
        self._sent = (seq, command, force)
        self._force_sent = force
        tick_us = self.observer.tick_us
        expected = self.session.offset_s + tick_us * 1e-6
        self._response_s = now - expected
        jitter = None
        if self._last_send is not None:
            n = (tick_us - self._last_send[1]) // self.options.period_us
            jitter = abs(now - self._last_send[0] - n * self._dt)
        self.stats.on_send(self._response_s, self.options.late_s, tick_us, self._latency_s,
                           jitter)
        self._last_send = (now, tick_us)

    def _next_report(self) -> str | None:
        """Wait for the next report, update the observation and the command echo from it;
        returns a plausibility fault's description, else None."""
        previous = self.observer.tick_us
        report, arrival, stale = self.session.next_report()
        ticks = (report.device_time_us - previous) // self.options.period_us
        self.stats.on_report(ticks, stale)
        self._latency_s = arrival - self.session.offset_s - report.device_time_us * 1e-6
        self._cycle = (ticks, self._confirm(report))
        return self.observer.update(report, max(1, ticks), self._force_applied)

    def _confirm(self, report: StateReport) -> bool:
        """Take the command echo of ``report``; whether it echoes the command sent last (True
        when none is awaiting its echo)."""
        sent = self._sent
        if sent is None:
            self._force_applied = self.calibration.force_from_command(report.applied_command)
            return True
        if report.last_command_seq == sent[0] and report.applied_command == sent[1]:
            self.stats.confirmed += 1
            self._force_applied = sent[2]
            self._sent = None
            return True
        self._force_applied = self.calibration.force_from_command(report.applied_command)
        return False

    def _loop_stop(self, running: bool, obs, first: bool) -> dm_env.TimeStep | None:
        """The run's end when another session writes to the link (armed runs) or the deadline
        budget is broken (every run), else None. The budget starts at the first step: the
        reports before it (``reset()``'s homing, or an idle device's clock) are not cycles."""
        foreign = self._foreign_cause() if running else None
        if foreign is not None:
            self.session.latch_fault(foreign, 0)
            return self._last(foreign, 0.0, obs, ForeignFramesError(foreign))
        ticks, confirmed = (1, True) if first else self._cycle
        cause = self.deadline.update(self.observer.tick_us, ticks, confirmed or not running)
        if cause is not None:
            return self._last(cause, 0.0, obs, DeadlineMissedError(cause))
        return None

    def _foreign_cause(self) -> str | None:
        n = self.session.foreign_frames - self._foreign0
        if n <= 0:
            return None
        return (f"link shared: the device dropped {n} frames of another session during the "
                f"run: another process writes to {self.port!r} (and may read its reports)")

    def _new_budget(self) -> DeadlineBudget:
        o = self.options
        return DeadlineBudget(o.missed_max, o.deadline_late_max_fraction,
                              round(o.deadline_window_s * 1e6), o.period_us)

    def _last(self, reason: str, discount: float, obs,
              error: RunStoppedError | None) -> dm_env.TimeStep:
        # The run's link figures end with its last report, not with the stop that follows.
        self.stats.end = self.session.link_counts()
        self.stop_reason = reason
        self.stop_error = error
        self._reset_next_step = True
        if self.session.lifecycle.armed:
            self.session.stop_motor(reason)
        return dm_env.TimeStep(dm_env.StepType.LAST, 0.0, discount, obs)

    def _on_fault(self, reason: str, flags: int) -> None:
        self.stats.on_fault(flags)
        self.stop_reason = reason
        self._reset_next_step = True

    def _reset_statistics(self) -> None:
        s = self.session
        rejected, lost = s.link_counts()
        self.stats = CycleStatistics(rejected0=rejected, lost0=lost,
                                     rx_errors0=s.report.rx_errors if s.report else None)
        self.deadline = self._new_budget()
        self._cycle = (1, True)
        self._balance.reset()
        s.forget_disarm()
        self._last_send = None

    def _require_open_adapter(self) -> None:
        if self.session.closed:
            raise HardwareError("the adapter is closed")

    def _require_connected(self) -> None:
        self._require_open_adapter()
        if self.session.transport is None:
            raise FaultLatchedError(f"link lost ({'; '.join(self.faults)}): clear_faults() "
                                    "reconnects")


def _init_signature() -> inspect.Signature:
    """``__init__``'s keywords are :class:`HardwareOptions`' fields (what ``ftsmc.envs.make`` and
    ``plant_options`` list)."""
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    for f in dataclasses.fields(HardwareOptions):
        if not f.init or f.name == "calibration_given":
            continue
        default = None if f.name == "calibration" else f.default
        params.append(inspect.Parameter(
            f.name, inspect.Parameter.KEYWORD_ONLY,
            default=inspect.Parameter.empty if default is dataclasses.MISSING else default))
    return inspect.Signature(params)


HardwareCartPendulum.__init__.__signature__ = _init_signature()
