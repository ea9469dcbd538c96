"""What :meth:`HardwareCartPendulum.reset` runs before a run: centre the cart, calm the pole
(:func:`reach_initial_state`).

Protocol 1.0 latches an end-stop fault the instant a switch closes and refuses to arm while one
is pressed, so homing *onto* a switch would leave the cart stranded on it. The cart is therefore
centred with a position loop on the cart encoder, whose zero the calibration fixes (the
reference rig is powered up with the cart at the rail centre, ``docs/hardware.md``). While the
pendulum hangs, the same loop damps its swing: with the cart acceleration ``a`` the pole energy
about the hanging rest changes as ``dE/dt = -m L theta' a`` (``theta`` counter-clockwise
positive, ``L`` the centre-of-mass distance), so a force that follows ``+theta'`` removes
energy.

The damping force is ``F_d tanh(theta' / w_0)``: nearly bang-bang for large swings (bounded, so
the cart stays near the centre), steep for small ones, so that it still beats the cart's
Coulomb friction when the swing is a few milliradians (a linear ``c theta'`` stalls where
``c theta'`` falls below the friction: at 0.04 rad for ``c = 0.5 N s/rad`` and 0.1 N). The
centring loop is soft (``k_p = 8 N/m``: 2.7 rad/s, below the pendulum's 5.4 rad/s) so that it
does not fight the damping, and a bounded integral breaks the cart's static friction. The gains
were chosen on the MuJoCo rig with the reference rig's encoders and the velocity-from-counts
estimator (0.1 N friction, 5 N limit, 5 mm and 0.01 rad tolerances): centred and calm after 3.6 s
from ``x = 0.2 m`` at rest, 8.5 s after a swing of 1 rad, 15.4 s after a fall from upright, the
cart staying within 0.1 m of the centre. On the emulated rig (encoder counts, lockstep) the pole
is damped with a windowed count rate (:class:`CountRate`), and a fall from upright is calm
after 21 s of device time.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from .lifecycle import DeviceFaultError, HardwareError
from .protocol import DeviceState
from .session import fault_names

__all__ = ["CountRate", "HomingController", "InitialStateNotReached", "RestDetector",
           "reach_initial_state", "wrap_to"]


class HomingController:
    """``F = F_d tanh(theta' / w_0) - k_p e - k_i int(e) - k_d x'`` [N] with ``e = x -
    x_target`` (the damping term only while hanging); clamped afterwards by the homing guard.

    Parameters
    ----------
    damping_force_n : ``F_d`` [N]; swing_rate_rad_s : ``w_0`` [rad/s];
    kp_n_m : ``k_p`` [N/m]; kd_ns_m : ``k_d`` [N s/m];
    ki_n_ms : ``k_i`` [N/(m s)]: the integral finds the force that breaks the cart's static
        friction, which the soft ``k_p`` alone cannot within the tolerance (0.1 N needs 25 mm);
    integral_limit_n : bound of ``|k_i int(e)|`` [N] (no wind-up); dt_s : control period [s].
    """

    def __init__(self, dt_s: float, damping_force_n: float = 0.5,
                 swing_rate_rad_s: float = 0.3, kp_n_m: float = 8.0, kd_ns_m: float = 4.0,
                 ki_n_ms: float = 20.0, integral_limit_n: float = 0.3):
        self.dt_s = dt_s
        self.damping_force_n = damping_force_n
        self.swing_rate_rad_s = swing_rate_rad_s
        self.kp_n_m, self.kd_ns_m, self.ki_n_ms = kp_n_m, kd_ns_m, ki_n_ms
        self.integral_limit_n = integral_limit_n
        self.reset()

    def reset(self) -> None:
        self._integral_n = 0.0

    def force(self, x_m: float, x_dot_m_s: float, theta_dot_rad_s: float,
              damp_swing: bool, x_target_m: float = 0.0) -> float:
        """The homing force [N] for one control period."""
        e = x_m - x_target_m
        lim = self.integral_limit_n
        self._integral_n = max(-lim, min(lim, self._integral_n + self.ki_n_ms * e * self.dt_s))
        f = -self.kp_n_m * e - self._integral_n - self.kd_ns_m * x_dot_m_s
        if damp_swing:
            # No dead band and no breakaway minimum: both were tried on the emulated rig and
            # turned the cart and pole into a relay limit cycle (+-45 mm, +-29 counts).
            f += self.damping_force_n * math.tanh(theta_dot_rad_s / self.swing_rate_rad_s)
        return f


class CountRate:
    """Rate of an encoder [counts/s] over the last ``window_ticks`` control periods.

    Homing damps the pole with this rate, not with the run's 50 Hz estimator: a single count
    step reads as ``step / dt`` filtered, 0.41 rad/s on the reference rig, a damping pulse of
    0.44 N that kicks a pole at rest by a count or two and keeps it swinging at the edge of
    the rest band. Over a 40 ms window one count reads 0.038 rad/s (a 0.06 N pulse, below the
    cart's static friction), while a real swing (5.4 rad/s natural frequency, 20 ms lag) is
    still damped in phase. Measured on the emulated reference rig in lockstep, homing after a
    fall from 0.05 rad off upright: 50.7 s before (filtered rate, band anchored at its first
    sample), over 40 s with the filtered rate and :class:`RestDetector`'s centred band, 21 s
    with this rate and the centred band.
    """

    def __init__(self, window_ticks: int, dt_s: float):
        self.window_ticks = max(1, int(window_ticks))
        self.dt_s = dt_s
        self._samples: deque[tuple[int, int]] = deque()
        self._tick = 0

    def update(self, counts: int, ticks: int = 1) -> float:
        """Feed the counts of a report ``ticks`` periods after the previous one; the rate."""
        self._tick += max(1, int(ticks))
        self._samples.append((self._tick, int(counts)))
        while self._tick - self._samples[0][0] > self.window_ticks:
            self._samples.popleft()
        first_tick, first_counts = self._samples[0]
        span = self._tick - first_tick
        return 0.0 if span == 0 else (counts - first_counts) / (span * self.dt_s)


class RestDetector:
    """True once the pole and cart counts have stayed within a band for ``hold_ticks`` ticks.

    Counts, not estimated velocities: a single count step gives the filtered velocity a spike
    (``step / dt`` before the low-pass), while a resting encoder does not change at all. The
    band is about the middle of what was seen since the hold began (``max - min <= 2 band``),
    not about its first sample: a pole that still swings by +-4 counts (6 mrad) is at rest for
    a 6-count band, while a band anchored at the first sample, an extreme of the swing, would
    refuse it until the swing is under 3 counts, which the pivot's own damping takes minutes
    to reach.

    Parameters
    ----------
    pole_band_counts, cart_band_counts : int
        Largest distance from the middle of the band that still counts as resting [counts].
    hold_ticks : int
        Ticks the band must hold.
    """

    def __init__(self, pole_band_counts: int, cart_band_counts: int, hold_ticks: int):
        self.pole_band = max(0, int(pole_band_counts))
        self.cart_band = max(0, int(cart_band_counts))
        self.hold_ticks = max(1, int(hold_ticks))
        self._pole: tuple[int, int] | None = None  # (min, max) since the hold began
        self._cart: tuple[int, int] | None = None
        self._ticks = 0

    def update(self, pole_counts: int, cart_counts: int, ticks: int = 1) -> bool:
        """Feed one sample, ``ticks`` control periods after the previous one; at rest?"""
        if self._pole is None:
            self._restart(pole_counts, cart_counts)
            return False
        pole = (min(self._pole[0], pole_counts), max(self._pole[1], pole_counts))
        cart = (min(self._cart[0], cart_counts), max(self._cart[1], cart_counts))
        if pole[1] - pole[0] > 2 * self.pole_band or cart[1] - cart[0] > 2 * self.cart_band:
            self._restart(pole_counts, cart_counts)
            return False
        self._pole, self._cart = pole, cart
        self._ticks += ticks
        return self._ticks >= self.hold_ticks

    def _restart(self, pole_counts: int, cart_counts: int) -> None:
        self._pole = (pole_counts, pole_counts)
        self._cart = (cart_counts, cart_counts)
        self._ticks = 0


def wrap_to(theta: float, centre: float) -> float:
    """``theta`` shifted by whole turns into ``[centre - pi, centre + pi)`` [rad]."""
    return theta - 2.0 * math.pi * math.floor((theta - centre + math.pi) / (2.0 * math.pi))


class InitialStateNotReached(HardwareError):
    """:meth:`~ftsmc.envs.hardware.HardwareCartPendulum.reset` could not bring the rig to its
    initial state (time-out, a cart that is not centred for ``initial="upright"``, a pendulum
    that rests away from hanging); the motor was stopped."""


#: Window of the pole rate that the homing damps with [s] (see :class:`CountRate`).
POLE_RATE_WINDOW_S = 0.04


def reach_initial_state(initial: str, options, observer, controller: HomingController,
                        guard, cycle: Callable[[float], tuple[Any, int, str | None]]) -> None:
    """Answer every report with a homing (or zero) force until ``initial`` holds.

    ``cycle(force_n)`` sends the force, waits for the next report and returns ``(report,
    ticks since the previous one, plausibility fault or None)``; ``observer`` holds the state
    (:class:`~ftsmc.envs.hardware.observer.StateObserver`), ``guard`` clamps the homing force.

    Raises :class:`~ftsmc.envs.hardware.lifecycle.DeviceFaultError` for a device or sensor fault
    (the caller latches it) and :class:`InitialStateNotReached` otherwise.
    """
    if initial == "current":
        return
    o, cal = options, options.calibration
    hold = max(1, round(o.rest_hold_s / o.dt))
    rest = RestDetector(max(1, math.floor(o.rest_angle_rad / cal.pole_encoder.step)),
                        max(1, math.floor(o.home_tolerance_m / cal.cart_encoder.step)), hold)
    hanging = initial == "hanging"
    if not hanging and abs(observer.x) > o.home_tolerance_m:
        raise InitialStateNotReached(
            f"initial='upright' needs the cart centred (|x| <= {o.home_tolerance_m:g} m), it "
            f"is at x = {observer.x:.4f} m: it cannot be homed with the pole up")
    deadline = time.monotonic() + o.reset_timeout_s
    upright_ticks = 0
    controller.reset()
    pole_rate = CountRate(round(POLE_RATE_WINDOW_S / o.dt), o.dt)
    theta_dot = 0.0
    while True:
        force = 0.0
        if hanging:
            f = controller.force(observer.x, observer.x_dot, theta_dot, damp_swing=True)
            force, _ = guard.filter(f, 0.0)
        r, ticks, fault = cycle(force)
        theta_dot = pole_rate.update(r.pole_counts, ticks) * cal.pole_encoder.step
        if r.fault_flags or r.device_state != DeviceState.ARMED:
            raise DeviceFaultError(f"device fault during reset: {fault_names(r.fault_flags)}")
        if fault is not None:
            raise DeviceFaultError(fault)
        if hanging:
            centred = abs(observer.x) <= o.home_tolerance_m
            if rest.update(r.pole_counts, r.cart_counts, ticks) and centred:
                error = abs(wrap_to(observer.theta, math.pi) - math.pi)
                if error > o.hanging_tolerance_rad:
                    raise InitialStateNotReached(
                        f"the pendulum rests at theta = {observer.theta:.3f} rad, {error:.3f} "
                        "rad from hanging: check the calibration's pole_encoder."
                        "reference_counts/reference_rad")
                return
        else:
            upright = abs(wrap_to(observer.theta, 0.0)) <= o.upright_tolerance_rad
            upright_ticks = upright_ticks + ticks if upright else 0
            if upright_ticks >= hold:
                return
        if time.monotonic() > deadline:
            raise InitialStateNotReached(
                f"reset: initial state {initial!r} not reached within {o.reset_timeout_s:g} s "
                f"(x = {observer.x:.4f} m, theta = {observer.theta:.3f} rad); motor stopped")
