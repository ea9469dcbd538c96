"""A stuck cart encoder while the pole is balanced (``envs/hardware/observer.py``,
``BalanceWatch``): the pole cannot stay up with the cart standing still, so a cart count that
stands while it does is frozen."""

from __future__ import annotations

import math

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware import AdapterState
from ftsmc.envs.hardware.observer import BalanceWatch
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.hardware_backend import hardware_scenario


def test_the_pole_up_over_a_standing_count_for_the_hold_is_a_stuck_cart():
    w = BalanceWatch(1_500_000)
    found = [w.update(1000 * k, 42, 0.02 * math.sin(k / 50)) for k in range(1600)]
    assert found.index(next(f for f in found if f)) == 1500
    assert found[1500].startswith("cart encoder stuck or disconnected: the pole stayed within "
                                  "0.1 rad of upright for 1.50 s")
    # a count that moves, or a pole that leaves the band, starts the hold again
    w = BalanceWatch(1_500_000)
    assert all(w.update(1000 * k, k // 700, 0.0) is None for k in range(3000))
    w = BalanceWatch(1_500_000)
    assert all(w.update(1000 * k, 42, 0.0 if k % 1000 else 0.2) is None for k in range(3000))
    # upright is any whole turn away (the pole's angle is not wrapped); hanging never counts
    w = BalanceWatch(1_500_000)
    assert w.update(0, 7, 2 * math.pi + 0.05) is None and w.update(1_500_000, 7, 4 * math.pi)
    w = BalanceWatch(1_500_000)
    assert all(w.update(1000 * k, 7, math.pi) is None for k in range(3000))


def test_a_cart_encoder_frozen_while_balancing_ends_the_swingup_run(tmp_path):
    """The swing-up scenario through the adapter (lockstep): the cart encoder freezes 7 s after
    the first ARM, with the pole balanced; the run ends within the hold of 1.5 s of device time
    with the stuck-cart fault (the host's or the device's), the cart far from the end stops."""
    options = EmulatorOptions(lockstep=True, stuck_sensor="cart", stuck_after_s=7.0)
    with EmulatorProcess(tmp_path / "rig", options) as emu:
        config = hardware_scenario(scenarios.load_scenario("swingup"), emu.link, True, None)
        config["plant_options"]["calibration"] = emu.options.calibration_dict()
        config["plant_options"]["link_timeout_s"] = 5.0
        built = scenarios.build(config, duration_s=15.0)
        with built.env as env:
            result = runner.run_closed_loop(
                env, built.controller, built.reference, state_keys=built.state_keys,
                duration_s=built.duration_s, nominal_model=built.nominal_model)
            assert env.state is AdapterState.FAULT
            t_end_us = round(env.diagnostics()["device_time_s"] * 1e6)
    records = emu.records()  # the emulator has stopped: its record is complete
    (frozen,) = [e["tick_us"] for e in records if e["ev"] == "inject"]
    reason = result.stop_reason
    assert reason.startswith("cart encoder stuck or disconnected: the pole stayed within") or \
        reason == "device fault: CART_ENCODER_STUCK", reason
    assert t_end_us - frozen <= 1_500_000 + 10_000, t_end_us - frozen
    assert result.summary["upright_held_s"] > 1.0  # it was balancing when the encoder froze
    settled = [e for e in records if e["ev"] == "settled"]
    assert settled and max(e["max_abs_x_m"] for e in settled) < 0.3
