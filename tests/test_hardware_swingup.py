"""Swing-up through the hardware adapter against the device emulator, at the 1 ms target period.

The ``swingup`` scenario's supervisor (energy swing-up, catch, FTSMC balance) runs unchanged; only
the plant is the rig behind its serial link (`hardware_backend`), here the emulated one
on a real pty. The emulator runs in lockstep (its clock advances one tick per command while
armed), so the result does not depend on how the machine schedules the two processes; the
real-time figures come from ``scripts/hardware_soak.py`` (``docs/hardware.md``).
"""

from __future__ import annotations

import numpy as np

from ftsmc.envs.emulator import EmulatorProcess
from ftsmc.envs.hardware import AdapterState
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.hardware_backend import hardware_scenario

PERIOD_S = 1e-3  # the target: holds on this 2-core machine (docs/hardware.md)
DURATION_S = 8.0
SWINGUP_WITHIN_S = 6.0  # measured 3.1 s, as on the simulated rig


def test_swingup_through_the_adapter_at_1_ms(tmp_path):
    with EmulatorProcess(tmp_path / "rig", lockstep=True) as emu:
        config = hardware_scenario(scenarios.load_scenario("swingup"), emu.link, True, None)
        config["plant_options"]["calibration"] = emu.options.calibration_dict()
        config["plant_options"]["control_timestep_s"] = PERIOD_S
        config["plant_options"]["link_timeout_s"] = 5.0  # outlasts any stall of the host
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
    # lockstep: every tick of the run was answered, every command echoed
    assert s["hw_cycles"] == len(result.data) == round(DURATION_S / PERIOD_S)
    assert s["hw_missed_cycles"] == 0 and s["hw_command_success_rate"] == 1.0
