"""The device's own stops and encoder checks (``docs/protocol.md`` section 8.6), on device ticks.

Pure integer-and-float logic on what a microcontroller has: the two encoder counts latched at
each tick, the tick's time, the applied motor command and the CONFIGURE settings. Nothing here
reads the emulator's physics, so the same code is what firmware would run.

* :class:`CartVelocity` -- the cart-velocity estimate from counts (a finite difference over
  the samples of the last :data:`VELOCITY_WINDOW_US`);
* :class:`Brake` -- the braking stop: a saturated proportional law on that estimate, the rest
  criterion and the brake time-out;
* :func:`predicted_stop` -- where the cart comes to rest if a braking stop started now;
* :class:`EncoderWatch` -- the stuck or disconnected encoder detectors.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

__all__ = [
    "BRAKE_LINEAR_S",
    "BRAKE_TIMEOUT_BASE_US",
    "BRAKE_TIMEOUT_MAX_US",
    "POLE_REVERSAL_COUNTS",
    "REST_HOLD_US",
    "REST_SPEED_S",
    "VELOCITY_WINDOW_US",
    "BlindBrake",
    "Brake",
    "BrakeSettings",
    "CartVelocity",
    "EncoderWatch",
    "predicted_stop",
    "rest_speed",
]

#: Span of the cart-velocity finite difference [us]: 4 ms resolves 1 count / 4 ms (7.7 mm/s on
#: the reference rig) and lags the true velocity by about 2 ms.
VELOCITY_WINDOW_US = 4_000
#: The brake law is proportional below the speed that ``brake_decel`` removes in this time [s]
#: (0.17 m/s for the reference rig), full ``brake_command`` above it: no chatter at rest.
BRAKE_LINEAR_S = 0.025
#: At rest: ``abs(v) <=`` the speed that ``brake_decel`` removes in this time [s] ...
REST_SPEED_S = 0.002
#: ... held this long [us].
REST_HOLD_US = 20_000
#: Brake time-out: this long [us] plus twice the time ``brake_decel`` needs to stop from the
#: speed at the start, at most :data:`BRAKE_TIMEOUT_MAX_US`; then motor off.
BRAKE_TIMEOUT_BASE_US = 250_000
BRAKE_TIMEOUT_MAX_US = 3_000_000
#: The motion check's bound on the cart's acceleration: this many times ``brake_decel`` (which
#: CONFIGURE sets to half of what ``brake_command`` gives the moving mass) per full command,
#: a factor two for friction, the pendulum's reaction and a brake figure set too low.
ACCEL_BOUND_FACTOR = 4
#: The motion check: a cart count that last changed at a speed of at least ``motion_speed``
#: (:class:`EncoderWatch`) and then stands this long [us] is stuck.
MOTION_STAND_US = 10_000
#: The impulse check: a standing cart count under one sign of command whose excess over
#: ``stuck_command`` adds up to ``stuck_command`` held this long [us] is stuck.
IMPULSE_US = 50_000
#: A pole direction reversal counts once the pole has moved back this many counts from its
#: extreme (a count flickering at an edge is no reversal).
POLE_REVERSAL_COUNTS = 3


class CartVelocity:
    """Cart velocity [counts/s] from the counts latched at the ticks: ``(c_k - c_j) / (t_k - t_j)``
    with ``j`` the oldest sample not older than :data:`VELOCITY_WINDOW_US` (at least the previous
    tick). 0 until two samples exist; :meth:`reset` at CONFIGURE."""

    def __init__(self) -> None:
        self._samples: collections.deque[tuple[int, int]] = collections.deque()
        self.value = 0.0

    def reset(self) -> None:
        self._samples.clear()
        self.value = 0.0

    def update(self, t_us: int, counts: int) -> float:
        s = self._samples
        s.append((t_us, counts))
        while len(s) > 2 and t_us - s[1][0] >= VELOCITY_WINDOW_US:
            s.popleft()
        t0, c0 = s[0]
        self.value = (counts - c0) * 1e6 / (t_us - t0) if t_us > t0 else 0.0
        return self.value


def rest_speed(brake_decel_counts_s2: int) -> float:
    """The largest speed that counts as at rest [counts/s]: what ``brake_decel`` removes in
    :data:`REST_SPEED_S` (13 mm/s for the reference rig), at least 1 count/s."""
    return max(1.0, brake_decel_counts_s2 * REST_SPEED_S)


def predicted_stop(counts: int, velocity: float, decel: float) -> float:
    """Where a braking stop at ``decel`` [counts/s^2] started now ends [counts]:
    ``x + v |v| / (2 a)``."""
    return counts + velocity * abs(velocity) / (2.0 * decel)


@dataclass(frozen=True)
class BrakeSettings:
    """The CONFIGURE fields a braking stop uses (captured when it starts)."""

    brake_command: int
    brake_decel_counts_s2: int


class Brake:
    """One braking stop, started at ``t_us`` with the cart at ``velocity`` [counts/s].

    Each tick, :meth:`command` gives the motor command: ``-brake_command * clip(v / v_lin, -1,
    1)`` with ``v_lin = brake_decel * BRAKE_LINEAR_S``. :meth:`finished` says when it ends:
    ``"rest"`` once ``abs(v) <=`` :func:`rest_speed` has held for ``REST_HOLD_US`` (counted from
    ``rest_since_us``, when the cart was already at rest before the stop), or ``"timeout"``
    after the brake time-out.
    """

    def __init__(self, settings: BrakeSettings, t_us: int, velocity: float, cause: str,
                 rest_since_us: int | None = None):
        self.settings = settings
        self.cause = cause
        self.started_us = t_us
        decel = float(settings.brake_decel_counts_s2)
        self._v_lin = max(1.0, decel * BRAKE_LINEAR_S)
        self._v_rest = rest_speed(settings.brake_decel_counts_s2)
        timeout = BRAKE_TIMEOUT_BASE_US + 2e6 * abs(velocity) / decel
        self.timeout_us = int(min(BRAKE_TIMEOUT_MAX_US, timeout))
        self._rest_since = rest_since_us

    def command(self, velocity: float) -> int:
        """The motor command that brakes a cart moving at ``velocity`` [counts/s]."""
        b = self.settings.brake_command
        u = -b * velocity / self._v_lin
        return int(round(max(-b, min(b, u))))

    def finished(self, t_us: int, velocity: float) -> str | None:
        """``"rest"``, ``"timeout"`` or None (go on braking), at the tick ``t_us``."""
        if abs(velocity) <= self._v_rest:
            if self._rest_since is None:
                self._rest_since = t_us
            if t_us - self._rest_since >= REST_HOLD_US:
                return "rest"
        else:
            self._rest_since = None
        if t_us - self.started_us >= self.timeout_us:
            return "timeout"
        return None


class BlindBrake:
    """The stop of a cart whose encoder is lost (CART_ENCODER_STUCK): no velocity to brake on,
    so ``-sign(v) brake_command`` for the time the nominal deceleration (twice
    ``brake_decel``, which CONFIGURE sets to half of what ``brake_command`` gives the moving
    mass) takes to remove ``v``, the cart's last known velocity [counts/s]
    (:meth:`EncoderWatch.velocity_guess`), then ``"blind"``: motor off. Without feedback it
    cannot end at rest: a heavier cart keeps some of its speed and a lighter one turns back at
    a fraction of it, both far less than coasting on at ``v``."""

    def __init__(self, settings: BrakeSettings, t_us: int, velocity: float, cause: str):
        self.settings = settings
        self.cause = cause
        self.started_us = t_us
        self._command = -settings.brake_command if velocity > 0 else settings.brake_command
        self.timeout_us = int(1e6 * abs(velocity) / (2.0 * settings.brake_decel_counts_s2))

    def command(self, _velocity: float) -> int:
        return self._command

    def finished(self, t_us: int, _velocity: float) -> str | None:
        return "blind" if t_us - self.started_us >= self.timeout_us else None


class EncoderWatch:
    """Stuck or disconnected encoders, judged on device ticks (section 8.6).

    * **cart, under load**: ``abs(applied command) >= stuck_command`` with one sign for
      ``stuck_window_us`` without one cart count; or, sooner under a larger command, the
      excess ``abs(command) - stuck_command`` of one sign adding up to ``stuck_command *``
      :data:`IMPULSE_US` while the count stands (``stuck_command`` is the allowance for
      static friction; the excess alone would move the cart by many counts);
    * **cart, in motion**: the count stands for :data:`MOTION_STAND_US` after it last changed
      at a speed of at least ``motion_speed = 2 (a W + sqrt(2 a))`` [counts/s], with ``a`` the
      acceleration bound (:data:`ACCEL_BOUND_FACTOR` times ``brake_decel`` per full command)
      and ``W`` the velocity window: a cart that fast cannot come to rest within one count
      (it needs ``v^2 / 2a`` of travel; ``a W`` bounds the estimate's lag), so a count that
      stands after it is an encoder that froze at speed;
    * **cart, balancing**: the cart count unchanged for ``stuck_window_us`` while the pole turned
      back (reversed its direction by ``POLE_REVERSAL_COUNTS``) at least twice: a pendulum on a
      cart that stands still swings freely, and a free pendulum reverses at most once per half
      period (0.58 s for the reference pole, more than 0.25 s for any pole longer than 9 cm),
      whereas a pole balanced upright reverses several times a second and needs the cart to
      move;
    * **pole**: the cart's velocity changed by more than ``dv`` while the pole count stood still
      (judged at the ticks where the cart count moved, so a frozen cart count is never taken for
      a stuck pole),
      with ``dv = stuck_window_us * brake_decel * stuck_command / brake_command`` (the velocity
      change that ``stuck_command`` gives over the window at the deceleration the host assumes
      for the brake): a cart that accelerates turns the pendulum on it.

    :meth:`update` returns ``"cart_load"``, ``"cart_motion"``, ``"cart_balance"``, ``"pole"``
    or None.
    """

    def __init__(self, stuck_window_us: int, stuck_command: int, brake_command: int,
                 brake_decel_counts_s2: int, command_limit: int | None = None):
        self.window_us = stuck_window_us
        self.stuck_command = stuck_command
        self.dv = stuck_window_us * 1e-6 * brake_decel_counts_s2 * stuck_command / brake_command
        full = brake_command if command_limit is None else max(command_limit, brake_command)
        # The nominal acceleration per command unit [counts/s^2]: twice brake_decel's.
        self._gain = 2.0 * brake_decel_counts_s2 / brake_command
        accel = ACCEL_BOUND_FACTOR * brake_decel_counts_s2 * full / brake_command
        self.motion_speed = 2.0 * (accel * VELOCITY_WINDOW_US * 1e-6 + math.sqrt(2.0 * accel))
        self.impulse = stuck_command * IMPULSE_US  # [command * us]
        self.reset(None, 0, 0)

    def reset(self, t_us: int | None, pole: int, cart: int) -> None:
        """Start over (at ARM): nothing is known about the window before ``t_us``."""
        self._t0 = t_us
        self._cart = cart
        self._cart_since = t_us
        self._load_sign = 0
        self._load_since = t_us
        self._excess = 0.0  # of the one-sign command while the count stands [command * us]
        self._last_t = t_us
        self._change_speed = 0.0  # |velocity| at the last count change [counts/s]
        self._change_velocity = 0.0  # ... with its sign
        self._impulse = 0.0  # signed command since the last count change [command * us]
        self._pole = pole
        self._pole_since = t_us
        self._v_range: tuple[float, float] | None = None
        self._pole_extreme = pole
        self._pole_dir = 0
        self._reversals: collections.deque[int] = collections.deque()

    def update(self, t_us: int, pole: int, cart: int, command: int, velocity: float) -> str | None:
        if self._t0 is None:
            self.reset(t_us, pole, cart)
        moved = cart != self._cart
        if moved:
            self._cart, self._cart_since = cart, t_us
            self._change_speed, self._change_velocity = abs(velocity), velocity
            self._impulse = 0.0
            self._reversals.clear()
        else:
            self._impulse += command * (t_us - self._last_t)
        sign = (command > 0) - (command < 0) if abs(command) >= self.stuck_command else 0
        if sign != self._load_sign or moved:
            self._load_sign, self._load_since = sign, t_us
            self._excess = 0.0
        elif sign:
            self._excess += (abs(command) - self.stuck_command) * (t_us - self._last_t)
        self._last_t = t_us
        self._track_pole(t_us, pole)
        if pole != self._pole:
            self._pole, self._pole_since = pole, t_us
            self._v_range = None
        if moved or self._v_range is None:
            # A velocity change is evidence against the pole only at ticks where the cart
            # count moved: a cart encoder that froze at speed drops the estimate to 0 within
            # VELOCITY_WINDOW_US, which is the cart's fault, not the pole's.
            lo, hi = self._v_range or (velocity, velocity)
            self._v_range = (min(lo, velocity), max(hi, velocity))
        w = self.window_us
        if sign and (t_us - self._load_since >= w or self._excess >= self.impulse):
            return "cart_load"
        if self._change_speed >= self.motion_speed and t_us - self._cart_since >= \
                MOTION_STAND_US:
            return "cart_motion"
        if t_us - self._cart_since >= w:
            while self._reversals and t_us - self._reversals[0] > w:
                self._reversals.popleft()
            if len(self._reversals) >= 2:
                return "cart_balance"
        if self._v_range[1] - self._v_range[0] > self.dv:
            return "pole"
        return None

    def velocity_guess(self) -> float:
        """The cart's velocity [counts/s] if its count froze at the last change: the estimate
        then, plus what the commands since would have added at the nominal acceleration
        (friction and the pendulum left out): what :class:`BlindBrake` brakes against."""
        return self._change_velocity + self._gain * self._impulse * 1e-6

    def _track_pole(self, t_us: int, pole: int) -> None:
        """Count direction reversals of the pole (with a hysteresis of POLE_REVERSAL_COUNTS)."""
        d = pole - self._pole_extreme
        if self._pole_dir == 0:
            if abs(d) >= POLE_REVERSAL_COUNTS:
                self._pole_dir = 1 if d > 0 else -1
                self._pole_extreme = pole
        elif d * self._pole_dir > 0:
            self._pole_extreme = pole
        elif abs(d) >= POLE_REVERSAL_COUNTS:
            self._pole_dir = -self._pole_dir
            self._pole_extreme = pole
            self._reversals.append(t_us)
