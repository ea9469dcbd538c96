"""Swing-up through the hardware adapter against the device emulator, at the 1 ms target period.

The ``swingup`` scenario's supervisor (energy swing-up, catch, FTSMC balance) runs unchanged; only
the plant is the rig behind its serial link (`hardware_backend`), here the emulated one
on a real pty, in real time. ``docs/hardware.md`` records the figures this test prints.
"""

from __future__ import annotations

import numpy as np

from envs.emulator import EmulatorProcess
from envs.hardware import AdapterState
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.hardware_backend import hardware_scenario

PERIOD_S = 1e-3  # the target: holds on this 2-core machine (docs/hardware.md)
DURATION_S = 8.0
SWINGUP_WITHIN_S = 6.0  # measured 3.1 s, as on the simulated rig


def test_swingup_through_the_adapter_at_1_ms(tmp_path):
    with EmulatorProcess(tmp_path / "rig") as emu:
        config = hardware_scenario(scenarios.load_scenario("swingup"), emu.link, True, None)
        config["plant_options"]["calibration"] = emu.options.calibration_dict()
        config["plant_options"]["control_timestep_s"] = PERIOD_S
        # Shared 2-core machines stall a process for milliseconds now and then (measured up to
        # 7 ms under load, docs/hardware.md); this test is about the swing-up, so the device
        # watchdog (tested in test_emulator.py) gets 50 ms instead of the protocol's 10 ms.
        config["plant_options"]["watchdog_timeout_s"] = 0.05
        built = scenarios.build(config, duration_s=DURATION_S)
        with built.env as env:
            assert env.initial == "hanging" and env.control_timestep() == PERIOD_S
            result = runner.run_closed_loop(
                env, built.controller, built.reference, state_keys=built.state_keys,
                duration_s=built.duration_s, nominal_model=built.nominal_model,
                summary_extras=lambda r, e: e.run_statistics())
            end_state = env.state
        assert env.state is AdapterState.DISCONNECTED
    s = result.summary
    assert result.stop_reason == "duration reached" and end_state is AdapterState.CONFIGURED
    assert s["swingup_time_s"] <= SWINGUP_WITHIN_S
    assert s["upright_held_s"] >= DURATION_S - SWINGUP_WITHIN_S - 0.1
    assert s["max_abs_x_m"] < built.env.guard.soft_rail_limit_m
    assert np.max(np.abs(result["force_n"])) <= 20.0
    assert s["hw_faults"] == 0 and s["guard"]["soft_limit_stops"] == 0
    # every tick of the run was answered or counted as missed
    assert s["hw_cycles"] == len(result.data)
    assert s["hw_cycles"] + s["hw_missed_cycles"] >= round(DURATION_S / PERIOD_S)
    print(f"swing-up at {PERIOD_S * 1e3:g} ms: upright after {s['swingup_time_s']:.3f} s; "
          f"jitter p50/p99/max {s['hw_jitter_p50_us']:.0f}/{s['hw_jitter_p99_us']:.0f}/"
          f"{s['hw_jitter_max_us']:.0f} us; response p50/p99/max {s['hw_response_p50_us']:.0f}/"
          f"{s['hw_response_p99_us']:.0f}/{s['hw_response_max_us']:.0f} us; late "
          f"{s['hw_late_cycles']:.0f}, missed {s['hw_missed_cycles']:.0f} of "
          f"{s['hw_cycles'] + s['hw_missed_cycles']:.0f}; command success "
          f"{s['hw_command_success_rate']:.4f}")
