"""From state reports to the observation: :class:`StateObserver`, with the encoder checks.

The observation for tick ``t_k`` comes from that report alone: positions from its counts
through the calibration, velocities from the counts through
:class:`ftsmc.envs.sensors.CountsVelocityEstimator` (missing ticks interpolated). Two plausibility
checks latch a fault (the adapter stops the motor):

* a *glitch*: a sample implying a pole rate above ``max_pole_rate_rad_s`` or a cart speed above
  ``max_cart_speed_m_s`` (:meth:`StateObserver.update`);
* a *stuck or disconnected encoder* (:class:`StuckEncoderMonitor`): commanded force against
  measured motion over a window of device time (the reports' ``device_time_us``, so a loaded
  host that skips reports does not stretch it; the device runs the same check on its own
  clock since protocol 2.0, this is the host's second line). The cart cannot stay within one
  count while ``stuck_force_n`` of one sign is applied for ``stuck_window_s`` (4 N for 0.25 s
  moves the reference cart by about 0.1 m, 3000 counts), and the pole cannot stay within one
  count while the cart's velocity changes by ``stuck_cart_speed_change_m_s`` within the window
  (the cart's acceleration drives the pole: ``l theta'' = g sin(theta) - x'' cos(theta)``;
  0.3 m/s in 0.25 s swings the hanging reference pole by about 0.1 rad, 60 counts, and holding
  it still needs ``x'' = g tan(theta)`` exactly, a velocity change below 0.01 m/s in 0.25 s for
  a pole within one count of upright).
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque

import numpy as np

from ..sensors import CountsVelocityEstimator
from .calibration import Calibration
from .homing import wrap_to
from .protocol import StateReport

__all__ = ["BalanceWatch", "StateObserver", "StuckEncoderMonitor"]

#: Longer gaps between two reports re-start the velocity estimators instead of interpolating.
MAX_INTERPOLATED_TICKS = 64


class StuckEncoderMonitor:
    """Commanded force against measured motion over a sliding window of ``window_us`` of
    device time.

    :meth:`update` takes one report's counts, the force in effect [N], the cart velocity
    estimate [m/s] and the report's ``device_time_us``; it returns the fault's description
    once an encoder is implausibly still. The window is the device's clock, not a count of
    host steps: a host that falls behind and skips reports does not stretch it.
    """

    def __init__(self, window_us: int, force_n: float, cart_speed_change_m_s: float,
                 period_us: int = 1000):
        self.window_us = max(2 * period_us, int(window_us))
        self.force_n = force_n
        self.speed_change = cart_speed_change_m_s
        # (device_time_us, x_dot) of the window and the one entry before it: at most one entry
        # per tick of it.
        self._x_dot: deque[tuple[int, float]] = deque(maxlen=self.window_us // period_us + 2)
        self.reset()

    def reset(self) -> None:
        self._pole = self._cart = None
        self._pole_since = self._cart_since = 0  # device time the counts last changed [us]
        self._push_sign = 0.0
        self._x_dot.clear()

    def update(self, pole_counts: int, cart_counts: int, force_n: float,
               x_dot_m_s: float, tick_us: int) -> str | None:
        history = self._x_dot
        history.append((tick_us, x_dot_m_s))
        # Keep the newest entry at or before the window's start (it opens the window): a host
        # that answers every 3rd report never has one exactly ``window_us`` old.
        while len(history) > 1 and tick_us - history[1][0] >= self.window_us:
            history.popleft()
        if pole_counts != self._pole:
            self._pole, self._pole_since = pole_counts, tick_us
        sign = math.copysign(1.0, force_n) if abs(force_n) >= self.force_n else 0.0
        if not (sign and sign == self._push_sign and cart_counts == self._cart):
            self._cart, self._cart_since = cart_counts, tick_us  # a push starts (or none)
        self._push_sign = sign
        window_ms = self.window_us / 1e3
        if sign and tick_us - self._cart_since >= self.window_us:
            return (f"cart encoder stuck or disconnected: {force_n:+.1f} N applied for "
                    f"{window_ms:g} ms and the cart encoder did not change")
        if tick_us - self._pole_since >= self.window_us and \
                tick_us - history[0][0] >= self.window_us:
            spread = max(v for _, v in history) - min(v for _, v in history)
            if spread >= self.speed_change:
                return (f"pole encoder stuck or disconnected: the cart's velocity changed by "
                        f"{spread:.2f} m/s in {window_ms:g} ms and the pole encoder did not "
                        "change")
        return None


class StateObserver:
    """The rig's state at the latest report (``theta`` [rad], ``x`` [m] and their rates).

    Parameters
    ----------
    calibration : Calibration
    dt_s : control period [s]
    cutoff_hz : velocity estimator low-pass cut-off (or the observer's pole) [Hz] or None
    max_pole_rate_rad_s, max_cart_speed_m_s : glitch thresholds
    stuck : StuckEncoderMonitor
    estimator : ``lowpass`` or ``observer`` (:data:`ftsmc.envs.sensors.VELOCITY_ESTIMATORS`)
    """

    def __init__(self, calibration: Calibration, dt_s: float, cutoff_hz: float | None,
                 max_pole_rate_rad_s: float, max_cart_speed_m_s: float,
                 stuck: StuckEncoderMonitor, estimator: str = "lowpass"):
        self.calibration = calibration
        self.dt = dt_s
        self.max_pole_rate = max_pole_rate_rad_s
        self.max_cart_speed = max_cart_speed_m_s
        self.stuck = stuck
        self._pole = CountsVelocityEstimator(dt_s, cutoff_hz, estimator)
        self._cart = CountsVelocityEstimator(dt_s, cutoff_hz, estimator)
        self.pole_ref_counts = calibration.pole_reference_counts
        self.theta = self.x = self.theta_dot = self.x_dot = 0.0
        self.tick_us = 0
        self.report: StateReport | None = None

    def _positions(self, report: StateReport) -> tuple[float, float]:
        cal = self.calibration
        theta = cal.pole_reference_rad + (report.pole_counts - self.pole_ref_counts) * \
            cal.pole_encoder.step
        return theta, cal.x_from_counts(report.cart_counts)

    def start(self, report: StateReport) -> None:
        """Restart the estimators at ``report`` (at rest)."""
        self.tick_us = report.device_time_us
        self.report = report
        self.theta, self.x = self._positions(report)
        self._pole.reset(self.theta, 0.0)
        self._cart.reset(self.x, 0.0)
        self.theta_dot = self.x_dot = 0.0
        self.stuck.reset()

    def update(self, report: StateReport, ticks: int, force_n: float) -> str | None:
        """Take ``report``, ``ticks`` periods after the previous one, with ``force_n`` [N] in
        effect; return a plausibility fault's description, else None."""
        theta, x = self._positions(report)
        span = ticks * self.dt
        fault = None
        if abs(theta - self.theta) > self.max_pole_rate * span:
            fault = (f"pole encoder jumped {theta - self.theta:+.4f} rad in {span * 1e3:g} ms "
                     f"(> {self.max_pole_rate:g} rad/s): glitch")
        elif abs(x - self.x) > self.max_cart_speed * span:
            fault = (f"cart encoder jumped {x - self.x:+.5f} m in {span * 1e3:g} ms "
                     f"(> {self.max_cart_speed:g} m/s): glitch")
        self._estimate(theta, x, ticks, span)
        self.theta, self.x = theta, x
        self.tick_us = report.device_time_us
        self.report = report
        stuck = self.stuck.update(report.pole_counts, report.cart_counts, force_n, self.x_dot,
                                  report.device_time_us)
        return fault or stuck

    def _estimate(self, theta: float, x: float, ticks: int, span: float) -> None:
        if ticks == 1:
            self.theta_dot = self._pole.update(theta)
            self.x_dot = self._cart.update(x)
        elif ticks > MAX_INTERPOLATED_TICKS:  # a pause between runs, not a lost report
            self._pole.reset(theta, (theta - self.theta) / span)
            self._cart.reset(x, (x - self.x) / span)
            self.theta_dot, self.x_dot = self._pole.velocity, self._cart.velocity
        else:
            th0, x0 = self.theta, self.x
            for i in range(1, ticks + 1):
                a = i / ticks
                self.theta_dot = self._pole.update(th0 + a * (theta - th0))
                self.x_dot = self._cart.update(x0 + a * (x - x0))

    def rereference(self, centre_rad: float) -> None:
        """Shift the pole reference by whole turns so that theta lies within pi of
        ``centre_rad`` (the encoder counts turns; the interface does not wrap theta)."""
        turns = round((self.theta - wrap_to(self.theta, centre_rad)) / (2.0 * math.pi))
        if turns:
            self.pole_ref_counts += turns * self.calibration.pole_counts_per_rev
            self.theta -= 2.0 * math.pi * turns
            self._pole.reset(self.theta, self.theta_dot)

    def observation(self) -> OrderedDict[str, np.float64]:
        """The state as the spec's own type and key order (an ``OrderedDict``, as
        ``cart_pole_observation_spec()``): rad, rad/s, m, m/s."""
        return OrderedDict((("theta", np.float64(self.theta)),
                            ("theta_dot", np.float64(self.theta_dot)),
                            ("x", np.float64(self.x)), ("x_dot", np.float64(self.x_dot))))


class BalanceWatch:
    """A stuck cart encoder while the pole is balanced: the pole stays within ``band_rad`` of
    upright for ``hold_us`` of device time while the cart count does not change.

    With the cart standing still the pole is a free inverted pendulum, which leaves any band
    around upright within a few time constants (``sqrt(2 L / 3 g)``, 0.18 s for the reference
    0.5 m pole: from one count, 1.5 mrad, to 0.1 rad takes 4.2 of them, 0.77 s); a pole that
    stays up far longer than that is being balanced, which moves the cart by many counts. So a
    cart count that stands through it is frozen. Judged only while a run is under way (an
    operator may hold the pole up over a cart at rest while ``reset()`` waits), in device time.
    """

    def __init__(self, hold_us: int, band_rad: float = 0.1):
        self.hold_us = int(hold_us)
        self.band_rad = float(band_rad)
        self.reset()

    def reset(self) -> None:
        self._cart: int | None = None
        self._since = 0  # device time from which the count stood and the pole stayed up [us]

    def update(self, tick_us: int, cart_counts: int, theta_rad: float) -> str | None:
        upright = abs(math.remainder(theta_rad, 2.0 * math.pi)) <= self.band_rad
        if cart_counts != self._cart or not upright:
            self._cart, self._since = cart_counts, tick_us
            return None
        if tick_us - self._since >= self.hold_us:
            return (f"cart encoder stuck or disconnected: the pole stayed within "
                    f"{self.band_rad:g} rad of upright for {(tick_us - self._since) / 1e6:.2f} s "
                    "and the cart encoder did not change (a pole is not balanced without "
                    "moving the cart)")
        return None
