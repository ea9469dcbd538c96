"""Identification from logs (``ftsmc identify``): the excitation, the log reader, the fit on a
perturbed MuJoCo rig whose true values the log does not carry, and the outputs."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ftsmc.cli.main import main
from ftsmc.envs.hardware.calibration import Calibration
from ftsmc.envs.mujoco_rig import MujocoCartPendulum
from ftsmc.errors import ConfigError
from ftsmc.excitation import ExcitationController, ExcitationSignal
from ftsmc.experiment.identification.fit import FitOptions
from ftsmc.experiment.identification.identify import identify
from ftsmc.experiment.identification.logdata import read_log
from ftsmc.experiment.identification.outputs import motor_map_to_calibration
from ftsmc.experiment.identification.parameters import actuator_force
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.experiment.scenarios import apply_overrides, build, load_scenario
from ftsmc.io import RunInfo, make_sink, run_guard

#: The perturbed rig of the issue: pole mass x1.3, length x0.92, Coulomb friction 0.8 N, 3 ms
#: measurement delay (3 control steps at 1 ms).
PERTURBED = ["plant_options.pole_mass_scale=1.3", "plant_options.pole_length_scale=0.92",
             "plant_options.cart_friction_n=0.8", "plant_options.measurement_delay_steps=3"]
#: A short excitation: 4 s chirp, 3 s PRBS, 1 s free swing.
SHORT = ["controller.chirp_s=4.0", "controller.prbs_s=3.0", "controller.free_s=1.0"]
TRUE_POLE_MASS_KG, TRUE_POLE_LENGTH_M, TRUE_FRICTION_N, TRUE_DELAY_S = 0.13, 0.46, 0.8, 3e-3
EXAMPLE_CALIBRATION = Path(__file__).resolve().parents[1] / "examples" / "calibration.toml"


def record(path, overrides, duration_s, seed=0):
    """Run the excitation and log it with NO scenario in the log: the truth stays hidden."""
    config = apply_overrides(load_scenario("excite"), overrides)
    built = build(config, duration_s=duration_s, seed=seed)
    sink = make_sink(path)
    with run_guard(sink):
        result = run_closed_loop(
            built.env, built.controller, built.reference, state_keys=built.state_keys,
            duration_s=duration_s, sinks=[sink], progress=False,
            run_info=RunInfo("excite", control_period_s=built.env.control_timestep()))
    return result


@pytest.fixture(scope="module")
def perturbed_fit(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ident")
    log = folder / "excite.mcap"
    record(log, PERTURBED + SHORT, 8.0)
    held_out = folder / "held_out.mcap"
    record(held_out, PERTURBED + SHORT + ["controller.seed=5"], 8.0, seed=1)
    done = identify([log], folder / "out", validate=[held_out],
                    options=FitOptions(progress=False), on_phase=PHASES.append)
    return log, done


PHASES: list[str] = []


def test_identify_says_each_phase_as_it_begins(perturbed_fit, tmp_path, capsys):
    _, done = perturbed_fit
    assert PHASES == ["reading 1 log", "fitting: the equation-error start, then the iterations",
                      "replaying 1 held-out log",
                      f"writing the outputs into {done.paths['calibration'].parent}"]
    # without a terminal (here: pytest's captured stderr), nothing is printed
    from ftsmc.experiment.identification.identify import _phase_printer

    _phase_printer(True)("reading 1 log")
    assert capsys.readouterr().err == ""


def test_short_log_recovers_the_perturbed_rig_with_the_truth_hidden(perturbed_fit):
    log, done = perturbed_fit
    raw = log.read_bytes()
    for secret in (b"pole_mass_scale", b"pole_length_scale", b"measurement_delay",
                   b"cart_friction"):
        assert secret not in raw  # the fit cannot have read the true values
    assert read_log(log).config == {}
    v = done.result.values
    assert abs(v["pole_mass_kg"] / TRUE_POLE_MASS_KG - 1) < 0.05
    assert abs(v["pole_length_m"] / TRUE_POLE_LENGTH_M - 1) < 0.05
    assert abs(v["cart_friction_n"] / TRUE_FRICTION_N - 1) < 0.15
    assert abs(v["delay_s"] - TRUE_DELAY_S) < 1e-3  # one control step
    # The start was the nominal (paper) rig, far from the truth, and the fit closed the gap.
    assert done.result.rms["theta_rms_rad"] < 0.2 * done.result.rms_start["theta_rms_rad"]
    assert done.validation["replay_rms"]["x_rms_m"] < 0.2 * \
        done.validation["replay_rms_start"]["x_rms_m"]
    assert all(math.isfinite(w) and w > 0 for w in done.result.intervals.values())


def test_outputs_are_accepted_by_the_rig_the_adapter_and_the_scenarios(perturbed_fit):
    _, done = perturbed_fit
    v, paths = done.result.values, done.paths
    env = MujocoCartPendulum(model_xml=str(paths["rig"]), theta0=math.pi)
    assert env.params.pole_mass_kg == pytest.approx(v["pole_mass_kg"], rel=1e-5)
    assert env.params.pole_length_m == pytest.approx(v["pole_length_m"], rel=1e-5)
    m = env.mj_model
    friction = m.dof_frictionloss[m.joint("slider").dofadr[0]]
    assert friction == pytest.approx(v["cart_friction_n"], rel=1e-5)
    cal = Calibration.from_toml(paths["calibration"])
    assert cal.model.pole_mass_kg == pytest.approx(v["pole_mass_kg"])
    built = build(load_scenario(str(paths["twin"])), duration_s=0.01)
    assert built.nominal_model.params.pole_length_m == pytest.approx(v["pole_length_m"])
    assert built.env.params.pole_mass_kg == pytest.approx(v["pole_mass_kg"], rel=1e-5)
    record_ = json.loads(paths["json"].read_text())
    assert record_["parameters"]["delay_s"]["value"] == pytest.approx(v["delay_s"])
    nominal = tomllib.loads(paths["nominal"].read_text())
    assert nominal["nominal"]["cart_mass_kg"] == pytest.approx(v["cart_mass_kg"])
    html = paths["report"].read_text()
    assert "Held-out data" in html and "pole_length_m" in html


def test_model_xml_errors_name_the_option(tmp_path):
    with pytest.raises(ConfigError, match="model_xml"):
        MujocoCartPendulum(model_xml=str(tmp_path / "missing.xml"))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody/></mujoco>")
    with pytest.raises(ConfigError, match="body 'cart'"):
        MujocoCartPendulum(model_xml=str(bad))


def test_excitation_keeps_the_cart_on_the_rail_and_inside_the_force_limit():
    for overrides in ([], PERTURBED):
        config = apply_overrides(load_scenario("excite"), overrides)
        built = build(config, duration_s=20.0)
        result = run_closed_loop(built.env, built.controller, built.reference,
                                 state_keys=built.state_keys, duration_s=20.0, progress=False)
        assert result.summary["steps"] == 20000  # no guard stop
        assert result.summary["max_abs_x_m"] < 0.3
        assert result.summary["max_abs_u"] <= 15.0
        # The pole swings widely (the chirp crosses its resonance) but never goes over the top.
        theta = np.asarray(result["theta"])
        assert 0.3 < np.max(np.abs(theta - math.pi)) < math.pi - 0.5


def test_excitation_signal_is_a_deterministic_schedule():
    s = ExcitationSignal(chirp_s=2.0, prbs_s=1.0, free_s=1.0, seed=3)
    t = np.arange(0, 8.0, 1e-3)
    f = np.array([s.force(x) for x in t])
    # It repeats with the period (but for a sample at a PRBS edge, where t % period rounds).
    assert np.count_nonzero(~np.isclose(f[:4000], f[4000:])) <= 10
    assert np.max(np.abs(f[:2000])) <= s.amplitude_n
    prbs = f[2000:3000]
    assert set(np.round(np.abs(prbs), 12)) == {s.prbs_amplitude_n}
    assert np.all(f[3000:4000] == 0.0)
    assert [s.segment(x) for x in (0.5, 2.5, 3.5)] == ["chirp", "prbs", "free"]
    with pytest.raises(ConfigError, match="chirp_f1_hz"):
        ExcitationSignal(chirp_f0_hz=2.0, chirp_f1_hz=1.0)
    c = ExcitationController(dt=1e-3, u_limit=5.0)
    # Heading out near the rail limit: no excitation, a brake toward the centre, clamped.
    assert c.compute_cart_pole(0.3, math.pi, 0.0, 0.35, 0.5, 0.0, 0.0, 0.0) == -5.0
    assert c.internals()[0] == 0.0


def test_log_reader_matches_mcap_ros2_on_every_message(tmp_path):
    path = tmp_path / "run.mcap"
    record(path, SHORT, 0.5)
    log = read_log(path)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [d for _, _, _, d in reader.iter_decoded_messages(topics=["/joint_states"])]
    assert len(decoded) == len(log.t_s) == 500
    assert np.array_equal(log.x_m, [d.position[0] for d in decoded])
    assert np.array_equal(log.theta_dot_rad_s, [d.velocity[1] for d in decoded])
    assert np.array_equal(log.force_n, [d.effort[0] for d in decoded])
    assert log.dt_s == 1e-3 and not log.resampled


def test_motor_map_turns_into_a_calibration_that_delivers_the_commanded_force():
    old = Calibration.from_dict({"pole_encoder": {"counts_per_rev": 4096},
                                 "cart_encoder": {"counts_per_m": 30000.0},
                                 "motor": {"newtons_per_full_scale": 25.0,
                                           "deadband_fraction": 0.02, "max_force_n": 15.0}})
    gain, deadband = 0.8, 0.6  # the rig gives 0.8 N per commanded N beyond a 0.6 N dead band
    fs, d = motor_map_to_calibration(gain, deadband, 25.0, 0.02)
    new = old.replace(newtons_per_full_scale=fs, deadband_fraction=d)
    for force in (-12.0, -3.0, 0.7, 5.0, 15.0):
        fraction = new.fraction_from_force(force)
        # What the old calibration would have called this fraction, through the fitted map.
        logged = old.force_from_command(round(fraction * 32767))
        applied = actuator_force(np.array([logged]), gain, 0.0, deadband)[0]
        assert applied == pytest.approx(force, abs=25.0 / 32767 * 2)


def test_cli_bad_input_exits_2_naming_the_parameter(tmp_path, capsys):
    assert main(["identify", str(tmp_path / "none.mcap"), "--out", str(tmp_path)]) == 2
    assert "LOG must satisfy an existing MCAP file" in capsys.readouterr().err
    log = tmp_path / "run.mcap"
    record(log, SHORT, 0.5)
    assert main(["identify", str(log), "--out", str(tmp_path), "--fit", "pole_mas"]) == 2
    assert "--fit must satisfy names among" in capsys.readouterr().err
    assert main(["identify", str(log), "--out", str(tmp_path), "--start",
                 "pole_mass_kg=50"]) == 2
    assert "start.pole_mass_kg" in capsys.readouterr().err


def test_emulator_takes_the_rig_parameters_and_a_sensor_delay():
    from ftsmc.envs.emulator.options import EmulatorOptions
    from ftsmc.envs.emulator.physics import EmulatorPhysics

    options = EmulatorOptions(pole_mass_kg=0.13, pole_length_m=0.46, cart_mass_kg=1.2,
                              sensor_delay_ticks=3)
    m = EmulatorPhysics(options).model
    pole = m.body("pole").id
    assert m.body_mass[pole] == pytest.approx(0.13)
    assert m.body_ipos[pole][2] == pytest.approx(0.23)  # uniform rod: centre of mass at l/2
    assert m.body_inertia[pole][0] == pytest.approx(0.13 * 0.46**2 / 12)
    assert m.body_mass[m.body("cart").id] == pytest.approx(1.2)
    assert "--sensor-delay-ticks" in options.to_args()
    with pytest.raises(ConfigError, match="emulator.pole_length_m"):
        EmulatorOptions(pole_length_m=0.0)
    with pytest.raises(ConfigError, match="sensor_delay_ticks"):
        EmulatorOptions(sensor_delay_ticks=-1)


@pytest.mark.slow
def test_hardware_path_recovers_the_emulated_perturbed_rig(tmp_path):
    """Sim to real: the excitation through the hardware adapter, over the serial protocol, on
    ``ftsmc rig-emulator`` started with the perturbed rig; the fit sees quantised encoders, the
    adapter's clock and its missed cycles. Watchdog and link timeout are lengthened and both
    loops ask for SCHED_FIFO (a warning where not permitted), so that a host stalled by a loaded
    test machine does not end the run."""
    from ftsmc.envs.emulator.options import EmulatorOptions
    from ftsmc.envs.emulator.process import EmulatorProcess
    from ftsmc.experiment.hardware_backend import hardware_scenario

    options = EmulatorOptions(pole_mass_kg=TRUE_POLE_MASS_KG, pole_length_m=TRUE_POLE_LENGTH_M,
                              cart_friction_n=TRUE_FRICTION_N, sensor_delay_ticks=3,
                              realtime_priority=10)
    log = tmp_path / "hw.mcap"
    with EmulatorProcess(tmp_path / "rig", options) as emu:
        config = hardware_scenario(apply_overrides(load_scenario("excite"), SHORT), emu.link,
                                   True, str(EXAMPLE_CALIBRATION))
        config["plant_options"].update(watchdog_timeout_s=0.2, link_timeout_s=0.2,
                                       realtime_priority=10)
        built = build(config, duration_s=8.0)
        sink = make_sink(log)
        with built.env, run_guard(sink):
            run_closed_loop(built.env, built.controller, built.reference,
                            state_keys=built.state_keys, duration_s=8.0, sinks=[sink],
                            progress=False, run_info=RunInfo("excite", control_period_s=1e-3))
            response_p99_s = built.env.run_statistics()["hw_response_p99_us"] * 1e-6
    done = identify([log], tmp_path / "out", options=FitOptions(progress=False),
                    calibration=str(EXAMPLE_CALIBRATION))
    v = done.result.values
    assert abs(v["pole_mass_kg"] / TRUE_POLE_MASS_KG - 1) < 0.05
    assert abs(v["pole_length_m"] / TRUE_POLE_LENGTH_M - 1) < 0.05
    assert abs(v["cart_friction_n"] / TRUE_FRICTION_N - 1) < 0.15
    # Encoders 3 ticks late, plus the command's way to the device: the host's response to a
    # report (measured in this run; it grows with the machine's load) and the device's wait for
    # its next tick to apply it, at most one control step.
    assert TRUE_DELAY_S - 1e-3 < v["delay_s"] < TRUE_DELAY_S + 1e-3 + response_p99_s, (
        v["delay_s"], response_p99_s)
