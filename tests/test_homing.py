"""Homing (``ftsmc.envs.hardware.homing``): the rest band, the windowed pole rate, and the time a
reset needs after the pole fell from upright, on the emulated rig in lockstep."""

from __future__ import annotations

import math

import pytest

import ftsmc.envs
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.homing import CountRate, RestDetector


def _swing(amplitude_counts: int, ticks: int, period_ticks: int = 1160):
    return [round(2048 + amplitude_counts * math.sin(2 * math.pi * k / period_ticks))
            for k in range(ticks)]


def test_the_rest_band_is_centred_on_the_swing_not_on_its_first_sample():
    # A 6-count band accepts a +-4 count swing (8 counts peak to peak) wherever it starts ...
    detector = RestDetector(pole_band_counts=6, cart_band_counts=1, hold_ticks=1500)
    start = 290  # at the swing's maximum: a band anchored here would refuse it
    counts = _swing(4, 3000)[start:]
    assert any(detector.update(c, 0) for c in counts)
    # ... and refuses a +-7 count one however long it holds.
    detector = RestDetector(pole_band_counts=6, cart_band_counts=1, hold_ticks=1500)
    assert not any(detector.update(c, 0) for c in _swing(7, 6000))
    # The cart's band restarts the hold as well.
    detector = RestDetector(pole_band_counts=6, cart_band_counts=1, hold_ticks=3)
    assert [detector.update(2048, x) for x in (0, 1, 3, 3, 3, 3)] == [False] * 5 + [True]


def test_count_rate_reads_one_count_over_its_window():
    rate = CountRate(window_ticks=40, dt_s=1e-3)
    readings = [rate.update(0) for _ in range(50)] + [rate.update(1)]
    assert readings[-1] == pytest.approx(1 / 0.040)  # counts/s: one count over 40 ms
    for _ in range(40):
        last = rate.update(1)
    assert last == 0.0  # the step has left the window
    # lost reports: a gap of 5 ticks counts as 5 periods
    rate = CountRate(window_ticks=40, dt_s=1e-3)
    rate.update(0)
    assert rate.update(10, ticks=5) == pytest.approx(10 / 0.005)


@pytest.mark.slow
def test_reset_after_a_fall_from_upright_is_calm_within_30_s_of_device_time(tmp_path):
    # Powered up 0.05 rad from upright: the pole falls when the adapter arms, and reset() must
    # damp it to rest (rest band 0.01 rad, held 1.5 s) and centre the cart. Lockstep, so the
    # device time is one tick per host command whatever the load. Measured: 21 s (50.7 s
    # with the filtered rate and the band anchored at its first sample).
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True, theta0_rad=0.05))
    emu.start()
    try:
        env = ftsmc.envs.make("hardware", port=emu.link, arm=True, link_timeout_s=5.0,
                              calibration=emu.options.calibration_dict())
        with env:
            ts = env.reset()
    finally:
        emu.stop()  # the record is complete once the emulator stopped
    commands = sum(1 for r in emu.records() if r["ev"] == "rx" and r.get("type") == "FORCE_COMMAND")
    assert abs(float(ts.observation["theta"]) - math.pi) <= 0.1
    assert abs(float(ts.observation["x"])) <= 0.005
    assert commands * 1e-3 <= 30.0, commands
