"""The hardware adapter's options: one frozen, validated dataclass, :class:`HardwareOptions`.

Every field is a keyword of :class:`~ftsmc.envs.hardware.HardwareCartPendulum` (and so a
``plant_options`` key of a ``plant = "hardware"`` scenario). Fields with fixed bounds are
declared with :func:`ftsmc.params.param` (those it shares with the MuJoCo rig, the period, the
horizon, the guard and the velocity filter, are :mod:`ftsmc.envs.plant_params`' declarations)
and checked by :func:`ftsmc.params.validate`; :meth:`HardwareOptions.__post_init__` then checks
what depends on the period or the calibration. A :class:`ftsmc.errors.ConfigError` names the
option, the constraint and the value, before any port is opened.

Default time-outs (``docs/hardware.md``, "Time-outs"): the device watchdog stops the motor when
commands stop for ``watchdog_timeout_s`` (100 ms). A Franka arm stops after 20 missed 1 ms
packets, but it is driven from a PREEMPT_RT kernel; a desktop kernel deschedules a host on a
loaded 2-core machine for 20-90 ms now and then (measured, ``docs/hardware.md``), which a 10 ms
watchdog turned into a fault in most runs. 100 ms of a held command is bounded by the force
limit (at 20 N at most 0.1 m of extra travel for the reference cart) and the device's own
end-stop switches. The host declares the link lost when no state report arrives
``link_timeout_s`` after it was due (250 ms, more than twice the watchdog, so that the
device's own WATCHDOG report is seen before the host gives up).

Deadline budget (``docs/hardware.md``, "Deadline budget"): the host ends the run itself long
before the watchdog when its loop stops keeping the period. ``deadline_missed_max`` defaults to
the cycles of :data:`DEADLINE_HOLD_S` (20 ms: 20 cycles at 1 kHz). Why 20 ms: a missed cycle
holds the previous command. The upright reference pole (a 0.5 m rod of 0.1 kg on a 1 kg cart)
diverges as ``exp(lambda t)`` with ``lambda = 5.6 1/s`` (time constant 178 ms), so a 20 ms hold
lets a deviation grow by 12 %; a full 20 N held the wrong way for 20 ms moves the pole by
``0.5 * 58.5 rad/s^2 * (20 ms)^2 = 0.012 rad`` and the cart by 3.6 mm, about a tenth of what the
20 N force limit can still recover. Stalls of 75-123 ms knocked the pole out in armed swing-ups
(issue record); 20 ms keeps a factor of four below that, and matches libfranka's 20 missed 1 ms
packets. ``deadline_late_max_fraction`` (10 %) over ``deadline_window_s`` (1 s of device time)
catches a loop that misses one tick in every few without ever missing 20 in a row.

Real time (``realtime_priority="auto"``): SCHED_FIFO at :data:`DEFAULT_REALTIME_PRIORITY`,
``mlockall`` and no garbage collection while armed where the process may use them
(:mod:`ftsmc.envs.hardware.realtime`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields

from ftsmc import validation as v
from ftsmc.errors import ConfigError
from ftsmc.params import param, validate

from .. import plant_params as shared
from .calibration import Calibration
from .protocol import CONTROL_PERIOD_US_MAX, CONTROL_PERIOD_US_MIN, WATCHDOG_TIMEOUT_US_MAX
from .transport import DEFAULT_BAUDRATE

__all__ = ["DEADLINE_HOLD_S", "DEFAULT_LINK_TIMEOUT_S", "DEFAULT_REALTIME_PRIORITY", "REALTIME_ENV",
           "DEFAULT_WATCHDOG_TIMEOUT_S", "INITIAL_STATES", "HardwareOptions"]

#: Values of the ``initial`` option.
INITIAL_STATES = ("hanging", "upright", "current")
#: Device watchdog [s] (see the module docstring).
DEFAULT_WATCHDOG_TIMEOUT_S = 0.100
#: Host-side link time-out [s].
DEFAULT_LINK_TIMEOUT_S = 0.250
#: Longest a command may be held by missed cycles before the run ends [s] (module docstring).
DEADLINE_HOLD_S = 0.020
#: SCHED_FIFO priority of ``realtime_priority="auto"``: the middle of 1-99, the level a
#: PREEMPT_RT kernel gives its threaded interrupt handlers by default, below the kernel's own
#: migration and watchdog threads (99). The loop sleeps in ``select`` between reports.
DEFAULT_REALTIME_PRIORITY = 50
#: Environment variable that sets what ``realtime_priority="auto"`` means (an integer 0-99).
REALTIME_ENV = "FTSMC_REALTIME_PRIORITY"


def auto_realtime_priority() -> int:
    """What ``realtime_priority="auto"`` asks for: :data:`REALTIME_ENV` if set, else
    :data:`DEFAULT_REALTIME_PRIORITY`; a bad value is a ConfigError naming the variable."""
    text = os.environ.get(REALTIME_ENV)
    if text is None:
        return DEFAULT_REALTIME_PRIORITY
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise ConfigError(REALTIME_ENV, "an integer SCHED_FIFO priority 0-99 (0: off)", text)
    return value


def _positive(default: float, doc: str, unit: str, high: float = math.inf) -> float:
    return param(default, doc, unit, low=0.0, low_open=True, high=high)


@dataclass(frozen=True)
class HardwareOptions:
    """The options of :class:`~ftsmc.envs.hardware.HardwareCartPendulum` (documented there),
    checked.

    ``calibration`` is the loaded :class:`~ftsmc.envs.hardware.calibration.Calibration` (or ``None``
    when none was given: only allowed without ``arm``). Derived values: :attr:`period_us`,
    :attr:`watchdog_us`, :attr:`soft_rail_m`, :attr:`late_s`, :attr:`max_ticks`.
    """

    port: str
    calibration: Calibration
    calibration_given: bool = True
    arm: bool = False
    # The options a rig shares with the MuJoCo rig: one declaration (ftsmc.envs.plant_params).
    force_limit_n: float = shared.FORCE_LIMIT_N.field()
    soft_rail_limit_m: float | None = shared.SOFT_RAIL_LIMIT_M.field()
    rate_limit_n_per_s: float = shared.RATE_LIMIT_N_PER_S.field()
    nonfinite: str = shared.NONFINITE.field()
    control_timestep_s: float = shared.CONTROL_TIMESTEP_S.field()
    duration_s: float | None = shared.DURATION_S.field()
    initial: str = param("hanging", "what reset() waits for", kind="choice",
                         options=INITIAL_STATES)
    velocity_cutoff_hz: float | None = shared.VELOCITY_CUTOFF_HZ.field()
    velocity_estimator: str = shared.VELOCITY_ESTIMATOR.field()
    watchdog_timeout_s: float = DEFAULT_WATCHDOG_TIMEOUT_S  # bounds depend on the period
    link_timeout_s: float = _positive(DEFAULT_LINK_TIMEOUT_S, "host-side link time-out", "s",
                                      high=10.0)
    late_threshold_s: float | None = None  # at most one period
    # The link time-out: a slower answer is a lost link.
    handshake_timeout_s: float = _positive(0.25, "wait for DEVICE_INFO per HELLO", "s",
                                           high=10.0)
    handshake_retries: int = param(5, "HELLOs before the handshake fails", kind="integer",
                                   low=1)
    reset_timeout_s: float = _positive(120.0, "longest reset()", "s")
    homing_force_limit_n: float = 5.0  # at most force_limit_n
    home_tolerance_m: float = _positive(0.005, "centred: cart within this band", "m")
    rest_angle_rad: float = _positive(0.01, "at rest: pole within this band", "rad")
    rest_hold_s: float = param(1.5, "at rest this long", "s", low=0.0)
    upright_tolerance_rad: float = _positive(0.15, "accepted upright start", "rad",
                                             high=math.pi / 2)
    hanging_tolerance_rad: float = _positive(0.1, "accepted hanging start", "rad",
                                             high=math.pi / 2)
    max_pole_rate_rad_s: float = _positive(60.0, "encoder plausibility: pole rate", "rad/s")
    max_cart_speed_m_s: float = _positive(5.0, "encoder plausibility: cart speed", "m/s")
    stuck_window_s: float = _positive(0.25, "stuck-encoder window", "s")
    stuck_force_n: float = _positive(4.0, "stuck-encoder force", "N")
    stuck_balance_s: float = _positive(1.5, "stuck cart encoder while balancing", "s")
    stuck_cart_speed_change_m_s: float = _positive(0.3, "stuck pole encoder: cart speed change",
                                                   "m/s")
    baudrate: int = param(DEFAULT_BAUDRATE, "UART rate", "bit/s", kind="integer", low=1)
    handle_signals: bool = param(True, "SIGTERM guard while connected", kind="boolean")
    realtime_priority: int | str | None = "auto"
    deadline_missed_max: int | None = param(None, "missed cycles in a row that end the run",
                                            kind="integer", low=1, optional=True)
    deadline_late_max_fraction: float = param(0.10, "late share of a window that ends the run",
                                              low=0.0, low_open=True, high=1.0)
    deadline_window_s: float = 1.0  # at least ten periods
    dt: float = field(init=False)

    def __post_init__(self):
        if not isinstance(self.port, (str, os.PathLike)) or not os.fspath(self.port):
            raise ConfigError("port", "a serial device path (str)", self.port)
        object.__setattr__(self, "port", os.fspath(self.port))
        v.boolean("arm", self.arm)
        if self.arm and not self.calibration_given:
            raise ConfigError("calibration", "given when arm=True (a motor's force scale cannot "
                              "be guessed: pass the rig's calibration file)", None)
        if self.arm and self.calibration.device_id is None:
            raise ConfigError("calibration.device.id", "given when arm=True (an armed run drives "
                              "only the rig whose DEVICE_INFO device_id it names)", None)
        validate(self)  # every declared field; then what depends on the period or calibration
        self._check_timing()
        self._check_limits()
        self._check_timeouts()
        v.positive("homing_force_limit_n", self.homing_force_limit_n, high=self.force_limit_n)
        if not (self.realtime_priority is None or self.realtime_priority == "auto" or
                (type(self.realtime_priority) is int and 0 <= self.realtime_priority <= 99)):
            raise ConfigError("realtime_priority", "'auto', None or 0 (off), or an integer "
                              "SCHED_FIFO priority 1-99", self.realtime_priority)
        v.real("deadline_window_s", self.deadline_window_s, low=10 * self.dt, high=3600.0)

    def _check_timing(self) -> None:
        dt = self.control_timestep_s
        period_us = round(dt * 1e6)
        if not (CONTROL_PERIOD_US_MIN <= period_us <= CONTROL_PERIOD_US_MAX
                and abs(period_us - dt * 1e6) < 1e-6):
            raise ConfigError("control_timestep_s", "a whole number of microseconds in "
                              f"[{CONTROL_PERIOD_US_MIN}, {CONTROL_PERIOD_US_MAX}] us (the "
                              "device's tick)", self.control_timestep_s)
        object.__setattr__(self, "dt", dt)

    def _check_limits(self) -> None:
        cal = self.calibration
        v.positive("force_limit_n", self.force_limit_n, high=cal.max_force_n)
        if not self.soft_rail_m < cal.end_stop_m:
            raise ConfigError("soft_rail_limit_m", f"soft_rail_limit_m < calibration limits."
                              f"end_stop_m = {cal.end_stop_m:g} m", self.soft_rail_m)

    def _check_timeouts(self) -> None:
        v.real("watchdog_timeout_s", self.watchdog_timeout_s, low=2 * self.dt,
               high=WATCHDOG_TIMEOUT_US_MAX * 1e-6)
        if self.late_threshold_s is not None:
            v.positive("late_threshold_s", self.late_threshold_s, high=self.dt)

    # -- derived ---------------------------------------------------------------------------------

    @property
    def period_us(self) -> int:
        """Control period [us] (the device's tick)."""
        return round(self.dt * 1e6)

    @property
    def watchdog_us(self) -> int:
        """Device watchdog [us]."""
        return round(self.watchdog_timeout_s * 1e6)

    @property
    def soft_rail_m(self) -> float:
        """The guard's soft rail limit [m] (the calibration's unless given)."""
        if self.soft_rail_limit_m is None:
            return self.calibration.soft_rail_limit_m
        return float(self.soft_rail_limit_m)

    @property
    def late_s(self) -> float:
        """A command leaving this long after its report's sampling instant is late [s]."""
        return 0.5 * self.dt if self.late_threshold_s is None else float(self.late_threshold_s)

    @property
    def missed_max(self) -> int:
        """Consecutive missed cycles the deadline budget allows (``deadline_missed_max``, else
        the cycles of :data:`DEADLINE_HOLD_S`)."""
        if self.deadline_missed_max is not None:
            return int(self.deadline_missed_max)
        return max(1, round(DEADLINE_HOLD_S / self.dt))

    @property
    def realtime(self) -> int:
        """The SCHED_FIFO priority to ask for (0: real-time scheduling off). ``"auto"`` is
        :data:`DEFAULT_REALTIME_PRIORITY`, or the environment's :data:`REALTIME_ENV` where set
        (0 turns it off: the test suite does, since workers holding SCHED_FIFO through their
        CPU-heavy parts starve everything else on a small machine)."""
        if self.realtime_priority == "auto":
            return auto_realtime_priority()
        return int(self.realtime_priority or 0)

    @property
    def max_ticks(self) -> int:
        """Ticks of a run (``duration_s``), practically unbounded without one."""
        if self.duration_s is None:
            return 2**62
        return max(1, math.ceil(self.duration_s / self.dt - 1e-9))

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The keyword options (every init field but ``calibration_given``)."""
        return tuple(f.name for f in fields(cls) if f.init and f.name != "calibration_given")
