"""The emulated device's stops (``docs/protocol.md`` section 8.6): latching a fault, the braking
stop in state STOPPING, the device's own position limit and the stuck-encoder checks, all on
device ticks. :class:`DeviceStops` is a base class of
:class:`~ftsmc.envs.emulator.device.RigEmulator`, which provides the state it uses; the
arithmetic is in :mod:`.stops` (what firmware would run).
"""

from __future__ import annotations

import time
from typing import Any

from ..hardware.protocol import DeviceState, FaultFlag
from .stops import (
    BRAKE_TIMEOUT_MAX_US,
    BlindBrake,
    Brake,
    BrakeSettings,
    EncoderWatch,
    predicted_stop,
    rest_speed,
)

__all__ = ["COAST_FAULTS", "DeviceStops"]

#: Faults after which the device cannot brake, so it switches the motor off and the cart coasts:
#: the cart encoder is lost (no velocity to brake on; a CART_ENCODER_STUCK found while ARMED
#: first brakes blind, :class:`~.stops.BlindBrake`), the end-stop switch is wired to the
#: driver's hardware interlock, the driver or the e-stop cut the motor power.
COAST_FAULTS = int(FaultFlag.END_STOP_NEG | FaultFlag.END_STOP_POS | FaultFlag.DRIVER
                   | FaultFlag.ESTOP | FaultFlag.ENCODER | FaultFlag.CART_ENCODER_STUCK)
#: The record's ``settled`` event: the true cart speed below this [m/s] ...
_SETTLED_SPEED_M_S = 0.005
#: ... for this long [us] (or this long after the stop or fault at most) ends the follow-up.
_SETTLED_HOLD_US = 100_000
_FOLLOW_MAX_US = 10_000_000
_STUCK_FAULT = {"cart_load": FaultFlag.CART_ENCODER_STUCK,
                "cart_motion": FaultFlag.CART_ENCODER_STUCK,
                "cart_balance": FaultFlag.CART_ENCODER_STUCK,
                "pole": FaultFlag.POLE_ENCODER_STUCK}


class DeviceStops:
    """Faults, braking stops and the device's own limits for
    :class:`~ftsmc.envs.emulator.device.RigEmulator`."""

    def _latch(self, fault: FaultFlag, now: int, **info: Any) -> None:
        """Latch ``fault`` and end ARMED: a braking stop, or motor off for a
        :data:`COAST_FAULTS` fault (also during a stop)."""
        self.faults |= int(fault)
        self.counters[f"fault_{fault.name.lower()}"] += 1
        self._event("fault", fault=fault.name, flags=self.faults, **info)
        self._follow(now, fault.name)
        if fault is FaultFlag.CART_ENCODER_STUCK and self.state is DeviceState.ARMED:
            self._begin_stop(now, fault.name, blind=self._watch.velocity_guess())
        elif int(fault) & COAST_FAULTS:
            if self.state is DeviceState.STOPPING:
                self._end_stop(now, "coast")
            self._motor_off()
            if self.state is DeviceState.ARMED:
                self._set_state(DeviceState.DISARMED, now)
        elif self.state is DeviceState.ARMED:
            self._begin_stop(now, fault.name)

    def _begin_stop(self, now: int, cause: str, blind: float | None = None) -> None:
        """ARMED -> STOPPING: brake the cart to rest (then DISARMED, or UNCONFIGURED if the
        session ended meanwhile); ``blind``: the cart encoder is lost, brake open loop against
        this velocity guess [counts/s] (:class:`~.stops.BlindBrake`)."""
        cfg = self.configuration
        settings = BrakeSettings(cfg.brake_command, cfg.brake_decel_counts_s2)
        if blind is None:
            v = self._velocity.value
            self._brake = Brake(settings, now, v, cause, self._rest_since_us)
        else:
            v = blind
            self._brake = BlindBrake(settings, now, v, cause)
        self._after_stop = DeviceState.DISARMED
        self._stop_x_range = (self.physics.x, self.physics.x)
        self._follow(now, cause)
        self.counters["stops"] += 1
        self._event("stop", cause=cause, v_counts_s=round(v), x_m=self.physics.x,
                    v_m_s=self.physics.x_dot, timeout_us=self._brake.timeout_us)
        self._set_state(DeviceState.STOPPING, now)
        self._apply_command(self._brake.command(v), now)

    def _brake_tick(self, tick_us: int, velocity: float) -> None:
        x = self.physics.x
        lo, hi = self._stop_x_range
        self._stop_x_range = (min(lo, x), max(hi, x))
        done = self._brake.finished(tick_us, velocity)
        if done is None:
            self._apply_command(self._brake.command(velocity), tick_us)
        else:
            self._end_stop(tick_us, done)

    def _end_stop(self, now: int, how: str) -> None:
        """The stop ends (``rest``, ``timeout`` or ``coast``): motor off, to the state after it."""
        b, self._brake = self._brake, None
        self._motor_off()
        self.counters[f"stop_{how}"] += 1
        self._event("stop_end", how=how, cause=b.cause, duration_us=now - b.started_us,
                    x_m=self.physics.x, v_m_s=self.physics.x_dot,
                    max_abs_x_m=max(map(abs, self._stop_x_range)),
                    min_x_m=self._stop_x_range[0], max_x_m=self._stop_x_range[1])
        after = self._after_stop
        self._set_state(after, now)
        if after is DeviceState.UNCONFIGURED:
            self.next_tick_us = None

    def _follow(self, now: int, what: str) -> None:
        """Record (diagnosis only: the device never sees it) where the true cart goes after a
        fault or stop until it is still: the ``settled`` event's ``max_abs_x_m`` is the closest
        approach to the hard stops, also where the cart coasts."""
        if self._motion is None:
            x = self.physics.x
            self._motion = {"what": what, "t0": now, "lo": x, "hi": x, "still": None}

    def _follow_motion(self, now: int) -> None:
        f = self._motion
        if f is None:
            return
        x, v = self.physics.x, self.physics.x_dot
        f["lo"], f["hi"] = min(f["lo"], x), max(f["hi"], x)
        if abs(v) >= _SETTLED_SPEED_M_S:
            f["still"] = None
        elif f["still"] is None:
            f["still"] = now
        still = f["still"] is not None and now - f["still"] >= _SETTLED_HOLD_US
        if still or now - f["t0"] >= _FOLLOW_MAX_US:
            self._end_follow(now, still)

    def _end_follow(self, now: int, still: bool) -> None:
        """The ``settled`` event (``still``: at rest; else the follow-up timed out or the
        emulator shut down first)."""
        f, self._motion = self._motion, None
        if f is None:
            return
        farthest = max(abs(f["lo"]), abs(f["hi"]))
        self._event("settled", after=f["what"], x_m=self.physics.x, max_abs_x_m=farthest,
                    min_x_m=f["lo"], max_x_m=f["hi"], v_m_s=self.physics.x_dot, still=still,
                    hard_stop=farthest >= self.options.rail_half_travel_m - 1e-3,
                    duration_us=now - f["t0"])

    def _track_rest(self, tick_us: int, velocity: float) -> None:
        """Since when the cart is at rest (a stop of a cart at rest ends at the next tick)."""
        if abs(velocity) > rest_speed(self.configuration.brake_decel_counts_s2):
            self._rest_since_us = None
        elif self._rest_since_us is None:
            self._rest_since_us = tick_us

    def _device_checks(self, tick_us: int, pole: int, cart: int, velocity: float) -> None:
        """The device's own position limit (ARMED) and the stuck-encoder checks (ARMED and
        STOPPING), at every tick."""
        cfg = self.configuration
        if self.state is DeviceState.ARMED:
            stop = predicted_stop(cart, velocity, cfg.brake_decel_counts_s2)
            if not cfg.position_min_counts <= stop <= cfg.position_max_counts:
                self._latch(FaultFlag.POSITION_LIMIT, tick_us, cart_counts=cart,
                            v_counts_s=round(velocity), predicted_stop_counts=round(stop))
                return
        found = self._watch.update(tick_us, pole, cart, self.applied_command, velocity)
        if found is not None:
            fault = _STUCK_FAULT[found]
            if not self.faults & fault:
                self._latch(fault, tick_us, check=found, cart_counts=cart, pole_counts=pole,
                            v_counts_s=round(velocity), x_m=self.physics.x,
                            v_m_s=self.physics.x_dot)

    def _new_watch(self) -> EncoderWatch:
        cfg = self.configuration
        return EncoderWatch(cfg.stuck_window_us, cfg.stuck_command, cfg.brake_command,
                            cfg.brake_decel_counts_s2, cfg.command_limit)

    def brake_before_exit(self) -> None:
        """The emulator is shutting down: a stop while ARMED, then ticks in real time until the
        cart is at rest (at most the longest brake time-out)."""
        if self.state is DeviceState.ARMED:
            self._begin_stop(self.now_us(), "emulator shutdown")
        deadline = time.monotonic() + BRAKE_TIMEOUT_MAX_US * 1e-6 + 0.5
        while self.state is DeviceState.STOPPING and time.monotonic() < deadline:
            self._realtime_step()
