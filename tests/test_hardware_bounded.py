"""The host's checks count device time and keep bounded memory (envs/hardware/observer.py,
lifecycle.py): a host that answers only some reports neither stretches nor blinds the
stuck-encoder windows, and a long-lived adapter's record does not grow with its runs."""

from __future__ import annotations

import pytest

from ftsmc.envs.hardware.lifecycle import HISTORY_MAX, AdapterState, Lifecycle
from ftsmc.envs.hardware.observer import StuckEncoderMonitor

WINDOW_US = 250_000


def monitor() -> StuckEncoderMonitor:
    return StuckEncoderMonitor(WINDOW_US, force_n=4.0, cart_speed_change_m_s=0.3, period_us=1000)


def first_fault(every_ticks: int, report):
    """Feed the reports a host answers (every ``every_ticks``-th tick of 1 ms) to a monitor;
    ``report(tick_us) -> (pole, cart, force, x_dot)``. Returns (fault tick, updates, fault)."""
    m = monitor()
    for k in range(0, 2000, every_ticks):
        tick = k * 1000
        fault = m.update(*report(tick), tick)
        if fault is not None:
            return tick, k // every_ticks + 1, fault
    return None, None, None


def stuck_cart(tick_us):  # 5 N, the cart encoder frozen, the pole moving
    return tick_us // 1000, 0, 5.0, 0.0


def stuck_pole(tick_us):  # the cart's velocity changes by 2 m/s^2, the pole frozen
    return 0, tick_us // 100, 1.0, 2.0 * tick_us * 1e-6


@pytest.mark.parametrize("every", [1, 2, 3, 7, 50])
def test_a_stuck_cart_is_found_one_window_of_device_time_after_the_push(every):
    tick, updates, fault = first_fault(every, stuck_cart)
    # the first answered report at or after 250 ms, however few the host answered
    assert tick == -(-WINDOW_US // (every * 1000)) * every * 1000
    assert updates == tick // (every * 1000) + 1
    assert fault == ("cart encoder stuck or disconnected: +5.0 N applied for 250 ms and the "
                     "cart encoder did not change")


@pytest.mark.parametrize("every", [1, 2, 3, 7, 50])
def test_a_stuck_pole_is_found_one_window_of_device_time_after_it_froze(every):
    tick, _, fault = first_fault(every, stuck_pole)
    assert tick == -(-WINDOW_US // (every * 1000)) * every * 1000  # never blind to it
    assert fault is not None and fault.startswith(
        "pole encoder stuck or disconnected: the cart's velocity changed by ")
    assert fault.endswith(" m/s in 250 ms and the pole encoder did not change")


def test_moving_encoders_are_never_stuck_and_the_window_memory_is_bounded():
    m = monitor()
    for k in range(20_000):
        assert m.update(k, k, 5.0, 2.0 * (k % 500) * 1e-3, k * 1000) is None
    assert len(m._x_dot) <= m._x_dot.maxlen == WINDOW_US // 1000 + 2


def test_the_lifecycle_record_keeps_the_last_entries_only():
    life = Lifecycle()
    life.to(AdapterState.CONFIGURED, "connect")
    for k in range(1000):
        life.to(AdapterState.ARMED, f"arm {k}")
        life.note(f"note {k}")
        life.to(AdapterState.CONFIGURED, f"stop {k}")
    assert len(life.history) == HISTORY_MAX == 256
    # the last 85 (arm, note, stop) and the "stop" before them
    assert life.notes()[-1] == "note 999" and len(life.notes()) == HISTORY_MAX // 3 == 85
    assert life.history[-1][3] == "stop 999"
    path = life.path()
    assert path[0] == life.history[0][1].value == "armed"  # where the oldest kept entry left
    assert path[-2:] == ["armed", "configured"] and len(path) == 1 + 1 + 2 * 85
