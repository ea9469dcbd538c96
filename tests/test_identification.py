"""Identification from logs (``ftsmc identify``): the excitation, the log reader, the fit on a
perturbed MuJoCo rig whose true values the log does not carry, and the outputs."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script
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
#: The emulated driver's dead band (of 25 N full scale: 0.15 N) in the hardware-path test.
TRUE_DEADBAND_FRACTION = 0.006
TRUE_DEADBAND_N = TRUE_DEADBAND_FRACTION * 25.0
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
    # exact positions: the short cart window, and the noise it read said
    (windows,) = record_["fit"]["start_velocities"]
    assert windows["cart_position_noise_m"] < 1e-5
    assert (windows["cart_window_s"], windows["pole_window_s"]) == (0.061, 0.101)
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
    ``ftsmc rig-emulator`` started with the perturbed rig and a motor driver with a 0.15 N dead
    band the host's calibration does not know; the fit sees quantised encoders, the
    adapter's clock and its missed cycles. Watchdog and link timeout are lengthened, the deadline
    budget is opened (its own tests are in test_deadline_budget.py) and both loops ask for
    SCHED_FIFO (a warning where not permitted), so that a host stalled by a loaded test machine
    does not end the run: a CI run on a busy machine once ended it inside the first second."""
    from ftsmc.envs.emulator.options import EmulatorOptions
    from ftsmc.envs.emulator.process import EmulatorProcess
    from ftsmc.experiment.hardware_backend import hardware_scenario

    options = EmulatorOptions(pole_mass_kg=TRUE_POLE_MASS_KG, pole_length_m=TRUE_POLE_LENGTH_M,
                              cart_friction_n=TRUE_FRICTION_N, sensor_delay_ticks=3,
                              deadband_fraction=TRUE_DEADBAND_FRACTION, realtime_priority=10)
    log = tmp_path / "hw.mcap"
    with EmulatorProcess(tmp_path / "rig", options) as emu:
        config = hardware_scenario(apply_overrides(load_scenario("excite"), SHORT), emu.link,
                                   True, str(EXAMPLE_CALIBRATION))
        config["plant_options"].update(watchdog_timeout_s=0.2, link_timeout_s=0.2,
                                       realtime_priority=10, deadline_missed_max=10**6,
                                       deadline_late_max_fraction=1.0)
        built = build(config, duration_s=8.0)
        sink = make_sink(log)
        with built.env, run_guard(sink):
            result = run_closed_loop(built.env, built.controller, built.reference,
                                     state_keys=built.state_keys, duration_s=8.0, sinks=[sink],
                                     progress=False,
                                     run_info=RunInfo("excite", control_period_s=1e-3))
            response_p99_s = built.env.run_statistics()["hw_response_p99_us"] * 1e-6
    assert result.stop_reason == "duration reached", (result.stop_reason, result.summary)
    done = identify([log], tmp_path / "out", options=FitOptions(progress=False),
                    calibration=str(EXAMPLE_CALIBRATION))
    v = done.result.values
    # The driver's dead band, which the host's calibration does not know: the data support it,
    # so the fit keeps it, near its size in newtons (measured: 0.1488 N +-0.0154 for 0.15; the
    # fit's gain 1 leaves the driver's 1 / (1 - fraction) to the masses).
    assert done.result.deadband_test.startswith("kept"), done.result.deadband_test
    assert abs(v["force_deadband_n"] / TRUE_DEADBAND_N - 1) < 0.1, v["force_deadband_n"]
    assert abs(v["pole_mass_kg"] / TRUE_POLE_MASS_KG - 1) < 0.05
    assert abs(v["pole_length_m"] / TRUE_POLE_LENGTH_M - 1) < 0.05
    assert abs(v["cart_friction_n"] / TRUE_FRICTION_N - 1) < 0.15
    # Encoders 3 ticks late, plus the command's way to the device: the host's response to a
    # report (measured in this run; it grows with the machine's load) and the device's wait for
    # its next tick to apply it, at most one control step.
    assert TRUE_DELAY_S - 1e-3 < v["delay_s"] < TRUE_DELAY_S + 1e-3 + response_p99_s, (
        v["delay_s"], response_p99_s)


#: A noisy rig with coarse encoders: the study's rig with damping x2, a 1024-count pole encoder,
#: 16000 counts/m on the cart, velocities from the counts and position noise.
NOISY_ENCODERS = [
    "plant_options.pole_mass_scale=1.3", "plant_options.pole_length_scale=0.92",
    "plant_options.cart_friction_n=0.8", "plant_options.measurement_delay_steps=3",
    "plant_options.damping_scale=2.0", "plant_options.pole_counts_per_rev=1024",
    "plant_options.cart_counts_per_m=16000.0", "plant_options.velocity_from_counts=true",
    "plant_options.velocity_estimator='observer'", "plant_options.theta_noise_std_rad=0.001",
    "plant_options.x_noise_std_m=0.0002"]
NOISY_TRUTH = {"cart_damping_ns_m": 0.2, "pivot_damping_nms_rad": 2e-4, "delay_s": 3e-3,
               "cart_mass_kg": 1.0, "pole_mass_kg": 0.13, "pole_length_m": 0.46,
               "cart_friction_n": 0.8}


@pytest.fixture(scope="module")
def noisy_encoder_fit(tmp_path_factory):
    from ftsmc.experiment.identification.fit import fit
    from ftsmc.experiment.identification.identify import _fit_spec

    log = tmp_path_factory.mktemp("ident_noisy") / "excite.mcap"
    record(log, NOISY_ENCODERS, 20.0)
    run = read_log(log)
    return fit([run], _fit_spec(run.dt_s), FitOptions(progress=False))


def test_damping_and_delay_survive_coarse_encoders_and_noise(noisy_encoder_fit):
    v = noisy_encoder_fit.values
    # With the start states as read: -62 % and -53 %, the delay 0.49 ms off; with the cart's
    # drift along t projected out and the 151 ms window this rig's 0.2 mm of noise picks,
    # +10.2 %, -4.9 %, +0.03 ms; with the whole start state projected out, -0.35 %, -0.04 %,
    # +0.012 ms (the issue asks 25 % and 0.5 ms).
    assert abs(v["cart_damping_ns_m"] / NOISY_TRUTH["cart_damping_ns_m"] - 1) < 0.05
    assert abs(v["pivot_damping_nms_rad"] / NOISY_TRUTH["pivot_damping_nms_rad"] - 1) < 0.05
    assert abs(v["delay_s"] - NOISY_TRUTH["delay_s"]) < 0.1e-3


def test_unsupported_dead_band_is_dropped_by_its_wald_test(noisy_encoder_fit):
    result = noisy_encoder_fit
    # The rig has no dead band: its 95 % interval reached 0, so it was fixed at 0 and refitted.
    assert result.deadband_test.startswith("dropped"), result.deadband_test
    assert "force_deadband_n" not in result.free
    assert result.values["force_deadband_n"] == 0.0
    # ... and the friction the dead band used to absorb is back.
    assert abs(result.values["cart_friction_n"] / NOISY_TRUTH["cart_friction_n"] - 1) < 0.03


def test_stated_intervals_contain_the_hidden_truth(noisy_encoder_fit):
    result = noisy_encoder_fit
    outside = {k: (result.values[k] - t, result.intervals[k]) for k, t in NOISY_TRUTH.items()
               if abs(result.values[k] - t) > result.intervals[k]}
    assert len(outside) <= 1, outside  # 7 parameters at 95 %: one miss is within chance


def test_chunk_jackknife_intervals_cover_a_regression_with_correlated_chunk_errors():
    """A linear model whose errors share a random level per chunk: the naive Jacobian interval
    misses most of the time (34 of 400 draws held both parameters, measured), the jackknife
    over chunks holds both in 359 of 400 (0.90 for two parameters at 95 % each)."""
    from mujoco import sysid

    from ftsmc.experiment.identification.intervals import chunk_jackknife_intervals

    rng = np.random.default_rng(7)
    chunks, per_chunk, truth = 30, 50, np.array([1.0, -0.5])
    covered_jackknife = covered_naive = 0
    draws = 400
    for _ in range(draws):
        x = rng.normal(size=(chunks, per_chunk))
        jac = np.stack([np.ones(chunks * per_chunk), x.ravel()], axis=1)
        # a per-chunk level and a per-chunk slope error: correlated within a chunk
        error = (rng.normal(size=(chunks, 1)) + rng.normal(size=(chunks, 1)) * x
                 + 0.1 * rng.normal(size=(chunks, per_chunk)))
        y = jac @ truth + error.ravel()
        estimate, *_ = np.linalg.lstsq(jac, y, rcond=None)
        r = y - jac @ estimate
        residuals = list(r.reshape(chunks, per_chunk))
        wide = chunk_jackknife_intervals(jac, residuals)
        _, naive = sysid.calculate_intervals(residuals, jac)
        covered_jackknife += bool(np.all(np.abs(estimate - truth) <= wide))
        covered_naive += bool(np.all(np.abs(estimate - truth) <= naive))
    # joint coverage of 2 parameters at 95 % each: 0.90-0.95 when honest
    assert 0.87 * draws <= covered_jackknife <= 0.97 * draws, covered_jackknife
    assert covered_naive < 0.5 * draws, covered_naive


def test_jackknife_interval_is_exact_leave_one_chunk_out_on_a_linear_model():
    """On a linear least-squares problem the linearised delete-one-chunk moves are the exact
    ones: the half-width equals t times the jackknife of refits without each chunk."""
    from scipy import stats

    from ftsmc.experiment.identification.intervals import chunk_jackknife_intervals

    rng = np.random.default_rng(8)
    chunks, per_chunk = 12, 40
    jac = rng.normal(size=(chunks * per_chunk, 3))
    y = jac @ np.array([0.3, -1.0, 2.0]) + rng.normal(size=chunks * per_chunk)
    estimate, *_ = np.linalg.lstsq(jac, y, rcond=None)
    r = y - jac @ estimate
    refits = []
    for c in range(chunks):
        keep = np.ones(chunks * per_chunk, bool)
        keep[c * per_chunk:(c + 1) * per_chunk] = False
        refits.append(np.linalg.lstsq(jac[keep], y[keep], rcond=None)[0])
    refits = np.asarray(refits)
    spread = refits - refits.mean(axis=0)
    exact = stats.t.ppf(0.975, chunks - 1) * np.sqrt(
        np.diag(spread.T @ spread) * (chunks - 1) / chunks)
    np.testing.assert_allclose(
        chunk_jackknife_intervals(jac, list(r.reshape(chunks, per_chunk))), exact, rtol=1e-9)


@pytest.mark.parametrize("noise_m", [0.2e-3, 1e-3])
def test_cart_position_noise_is_read_from_the_positions_themselves(noise_m):
    """The white noise on the cart's logged positions, from their second differences: within
    5 % of the drawn standard deviation on an excitation-like motion (0.5 and 3 Hz, up to
    0.7 m/s) quantised to 40,000 counts/m. Exact positions read about 0, and the coarsest
    encoder of the wide box alone (16,000 counts/m) reads well under the long window's
    threshold."""
    from ftsmc.experiment.identification.fit import NOISY_CART_M, cart_position_noise_m

    t = np.arange(20_000) * 1e-3
    x = 0.1 * np.sin(2.0 * np.pi * 0.5 * t) + 0.02 * np.sin(2.0 * np.pi * 3.0 * t)
    assert cart_position_noise_m(x) < 5e-6
    assert cart_position_noise_m(np.round(x * 16_000.0) / 16_000.0) < 0.3 * NOISY_CART_M
    rng = np.random.default_rng(int(noise_m * 1e6))
    noisy = np.round((x + rng.normal(0.0, noise_m, x.size)) * 40_000.0) / 40_000.0
    assert cart_position_noise_m(noisy) == pytest.approx(noise_m, rel=0.05)


def test_the_cart_start_velocity_window_follows_the_noise():
    from types import SimpleNamespace

    from ftsmc.experiment.identification.fit import (
        CART_VELOCITY_WINDOW,
        NOISY_CART_M,
        NOISY_CART_VELOCITY_WINDOW,
        POLE_VELOCITY_WINDOW,
        start_velocity_windows,
    )

    rng = np.random.default_rng(5)
    smooth = 0.1 * np.sin(np.linspace(0.0, 20.0, 20_000))
    quiet = SimpleNamespace(x_m=smooth + rng.normal(0.0, 0.5 * NOISY_CART_M, smooth.size))
    noisy = SimpleNamespace(x_m=smooth + rng.normal(0.0, 2.0 * NOISY_CART_M, smooth.size))
    assert start_velocity_windows(quiet) == (CART_VELOCITY_WINDOW, POLE_VELOCITY_WINDOW)
    assert start_velocity_windows(noisy) == (NOISY_CART_VELOCITY_WINDOW, POLE_VELOCITY_WINDOW)
    assert CART_VELOCITY_WINDOW[0] < NOISY_CART_VELOCITY_WINDOW[0]


def test_projection_removes_exactly_the_part_along_the_basis():
    from ftsmc.experiment.identification.fit import without_start_state_error

    rng = np.random.default_rng(3)
    basis, _ = np.linalg.qr(rng.normal(size=(2000, 4)))
    along = basis @ rng.normal(size=4)
    assert np.max(np.abs(without_start_state_error(along, basis))) < 1e-12
    other = rng.normal(size=2000)
    out = without_start_state_error(other + along, basis)
    assert np.max(np.abs(basis.T @ out)) < 1e-12  # nothing along the basis is left
    np.testing.assert_allclose(out, other - basis @ (basis.T @ other), atol=1e-12)


def test_start_state_errors_leave_the_projected_residual_unchanged(noisy_encoder_fit):
    """At the fitted values, every chunk's start state moved by errors of the size coarse
    encoders leave (1 mm, 2 mrad, 1 cm/s, 50 mrad/s) multiplies the squared replay error as
    replayed 4.4 times and the objective the fit minimises by 1.003 (measured): the start state
    is a nuisance, which the fit does not take out of the parameters."""
    from ftsmc.experiment.identification.fit import Problem

    result = noisy_encoder_fit
    old = result.problem
    logs = list({id(c.log): c.log for c in old.chunks.values()}.values())
    problem = Problem("rig", old.spec, logs, 1.0, 0.05, old.scales, old.fixed)
    params = result.opt_params

    def costs():
        raw, _, _ = problem.raw_residual_fn(params.as_vector(), params)
        projected, _, _ = problem.residual_fn(params.as_vector(), params)
        return (float(sum(r @ r for r in raw)), float(sum(r @ r for r in projected)))

    raw_before, projected_before = costs()
    model = problem._compile(problem.values(params))
    nq = model.nq
    columns = (1 + problem._qx, 1 + problem._qth, 1 + nq + problem._qx, 1 + nq + problem._qth)
    rng = np.random.default_rng(11)
    for chunk in problem.sequences.measured_rollout:
        for column, error in zip(columns, (1e-3, 2e-3, 1e-2, 5e-2), strict=True):
            chunk.initial_state[column] += error * rng.choice((-1.0, 1.0))
    problem._basis.clear()  # as a fit from these start states would compute it
    raw_after, projected_after = costs()
    assert raw_after > 4.0 * raw_before, (raw_before, raw_after)
    assert projected_after < 1.02 * projected_before, (projected_before, projected_after)


@pytest.mark.slow
def test_coverage_script_runs_two_drawn_truths_with_honest_intervals(tmp_path):
    """scripts/identification_coverage.py on 2 truths of its 20-truth draw: every fitted value
    within 4 of its stated half-widths (loose: 2 truths x 8 parameters), the dead band dropped,
    and the swing-up with the identified model succeeding at least as often as with the nominal."""
    coverage = load_script("identification_coverage")
    rng = np.random.default_rng(2727)
    for index in range(2):
        plant, truth = coverage.draw(rng)
        row = coverage.one_truth(tmp_path, index, plant, truth)
        for name, cell in row["parameters"].items():
            assert abs(cell["error"]) <= 4 * cell["interval_95"], (index, name, cell)
        assert row["deadband_test"].startswith("dropped"), row["deadband_test"]
        # The twin closes the loop on both: the identified model swings up at least as often
        # as the nominal one (docs/identification.md 4b: 9/9 against 8/9, and 9/9 against 9/9,
        # from the 9 starts on these two truths).
        nominal, identified = (coverage.twin_score(row["twin"][k])[0]
                               for k in ("nominal", "identified"))
        assert identified >= nominal, row["twin"]
