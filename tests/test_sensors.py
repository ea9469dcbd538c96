"""The shared measurement chain (envs/sensors.py): quantiser, velocity estimator, noise, delay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftsmc.envs.sensors import (
    CountsVelocityEstimator,
    DelayLine,
    EncoderQuantizer,
    MeasurementNoise,
)
from ftsmc.errors import ConfigError


def test_rotary_encoder_step_is_one_count_and_error_is_at_most_half_a_count():
    enc = EncoderQuantizer.rotary(4096)
    assert enc.step == pytest.approx(2.0 * math.pi / 4096, rel=1e-15)
    values = np.random.default_rng(0).uniform(-7.0, 7.0, 5000)
    quantized = np.array([enc.quantize(v) for v in values])
    counts = quantized / enc.step
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    assert np.max(np.abs(quantized - values)) <= 0.5 * enc.step * (1 + 1e-12)
    # The error is spread over the whole count (uniform, zero mean), not biased to one side.
    err = (quantized - values) / enc.step
    assert abs(np.mean(err)) < 0.02
    assert np.std(err) == pytest.approx(1.0 / math.sqrt(12.0), rel=0.05)


def test_linear_encoder_counts_round_trip():
    enc = EncoderQuantizer.linear(20000)
    assert enc.step == pytest.approx(5e-5, rel=1e-15)
    for counts in (-12345, -1, 0, 1, 9999):
        assert enc.counts(enc.to_units(counts)) == counts
    assert enc.counts(0.123456) == 2469


@pytest.mark.parametrize("bad", [0, -10, math.inf, math.nan, "4096", True])
def test_encoder_rejects_bad_resolution_naming_it(bad):
    with pytest.raises(ConfigError, match="counts_per_rev") as info:
        EncoderQuantizer.rotary(bad)
    assert repr(bad) in str(info.value)


def test_backward_difference_is_exact_on_a_ramp():
    est = CountsVelocityEstimator(1e-3)
    est.reset(0.0)
    v = [est.update(2.5 * 1e-3 * k) for k in range(1, 50)]
    np.testing.assert_allclose(v, 2.5, rtol=1e-12)


def test_filtered_estimate_converges_geometrically_with_the_documented_pole():
    dt, fc = 1e-3, 20.0
    est = CountsVelocityEstimator(dt, cutoff_hz=fc)
    alpha = 1.0 - math.exp(-2.0 * math.pi * fc * dt)
    assert est.alpha == pytest.approx(alpha, rel=1e-15)
    est.reset(0.0, 0.0)
    errors = [3.0 - est.update(3.0 * dt * k) for k in range(1, 200)]
    expected = [3.0 * (1.0 - alpha) ** k for k in range(1, 200)]
    np.testing.assert_allclose(errors, expected, rtol=1e-9, atol=1e-12)
    # After one time constant 1 / (2 pi fc) the error has dropped by e.
    n_tau = round(1.0 / (2.0 * math.pi * fc * dt))
    assert errors[n_tau - 1] / 3.0 == pytest.approx(math.exp(-n_tau * 2 * math.pi * fc * dt))


def test_raw_difference_of_counts_is_a_multiple_of_step_over_dt():
    enc = EncoderQuantizer.rotary(2048)
    est = CountsVelocityEstimator(1e-3)
    est.reset(enc.quantize(0.0))
    t = np.arange(1, 300) * 1e-3
    v = np.array([est.update(enc.quantize(math.sin(3.0 * tk))) for tk in t])
    unit = enc.step / 1e-3
    np.testing.assert_allclose(v / unit, np.round(v / unit), atol=1e-9)


def test_observer_gains_put_both_poles_of_its_error_dynamics_at_the_documented_place():
    dt, fc = 1e-3, 30.0
    est = CountsVelocityEstimator(dt, cutoff_hz=fc, estimator="observer")
    r = math.exp(-2.0 * math.pi * fc * dt)
    # The alpha-beta error dynamics z^2 - (2 - g_p - g_v) z + (1 - g_p): a double pole at r.
    poles = np.roots([1.0, -(2.0 - est.gain_position - est.alpha), 1.0 - est.gain_position])
    np.testing.assert_allclose(poles, [r, r], rtol=0, atol=1e-6)
    # From a wrong start on a ramp the velocity error decays as (c0 + c1 k) r^k, to zero.
    est.reset(0.0, 0.0)
    errors = np.array([3.0 - est.update(3.0 * dt * k) for k in range(1, 400)])
    k = np.arange(1, 400)
    c = np.linalg.lstsq(np.stack((r ** k, k * r ** k), axis=1), errors, rcond=None)[0]
    np.testing.assert_allclose(errors, c[0] * r ** k + c[1] * k * r ** k, rtol=0, atol=1e-9)
    assert abs(errors[-1]) < 1e-4


def test_observer_passes_less_quantisation_noise_than_the_low_pass_of_the_same_cutoff():
    """At 1024 counts/rev, a slow swing (0.2 rad at 1.5 Hz): the estimate's error against the
    true rate, measured after the start transient. The ramp's lag is the observer's price
    (2 / (2 pi f_c) against 1 / (2 pi f_c)), the noise it removes is the gain."""
    dt, fc = 1e-3, 50.0
    enc = EncoderQuantizer.rotary(1024)
    t = np.arange(4000) * dt
    w = 2.0 * math.pi * 1.5
    theta, rate = 0.2 * np.sin(w * t), 0.2 * w * np.cos(w * t)
    spread = {}
    for kind in ("lowpass", "observer"):
        est = CountsVelocityEstimator(dt, cutoff_hz=fc, estimator=kind)
        est.reset(enc.quantize(theta[0]), rate[0])
        v = np.array([est.update(enc.quantize(p)) for p in theta[1:]])
        residual = v[500:] - rate[1:][500:]
        # The noise: what is left after the best fit of a delayed, scaled copy of the rate.
        basis = np.stack((np.cos(w * t[1:][500:]), np.sin(w * t[1:][500:])), axis=1)
        fit = basis @ np.linalg.lstsq(basis, residual, rcond=None)[0]
        spread[kind] = float(np.std(residual - fit))
    # Measured: 0.53 rad/s (low-pass) and 0.17 rad/s (observer) at these settings.
    assert spread["observer"] < 0.45 * spread["lowpass"], spread


@pytest.mark.parametrize("bad", ["kalman", "", None, 1])
def test_velocity_estimator_rejects_an_unknown_kind_naming_it(bad):
    with pytest.raises(ConfigError, match="velocity_estimator.*lowpass, observer"):
        CountsVelocityEstimator(1e-3, cutoff_hz=50.0, estimator=bad)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_velocity_estimator_rejects_bad_cutoff(bad):
    with pytest.raises(ConfigError, match="velocity_cutoff_hz"):
        CountsVelocityEstimator(1e-3, cutoff_hz=bad)


def test_noise_is_reproducible_for_a_seed_and_has_the_configured_spread():
    std = (0.01, 0.0, 0.002, 0.5)
    a = MeasurementNoise(std, rng=42)
    b = MeasurementNoise(std, rng=np.random.default_rng(42))
    sa = np.array([a.sample() for _ in range(20000)])
    sb = np.array([b.sample() for _ in range(20000)])
    assert np.array_equal(sa, sb)
    np.testing.assert_allclose(sa.std(axis=0), std, rtol=0.03)
    assert np.all(sa[:, 1] == 0.0)
    np.testing.assert_allclose(sa.mean(axis=0), 0.0, atol=0.02)
    assert a.active
    assert not MeasurementNoise((0.0, 0.0)).active
    assert not np.array_equal(sa[:10], np.array([MeasurementNoise(std, rng=43).sample()
                                                 for _ in range(10)]))


def test_noise_rejects_negative_std_naming_the_channel():
    with pytest.raises(ConfigError, match="x_noise_std_m.*-0.1"):
        MeasurementNoise((0.0, -0.1), names=("theta_noise_std_rad", "x_noise_std_m"))


@pytest.mark.parametrize("k", [0, 1, 3, 10])
def test_delay_line_delays_by_exactly_k_samples(k):
    line = DelayLine(k)
    line.reset(-1)
    out = [line.push(i) for i in range(30)]
    assert out == [-1] * k + list(range(30 - k))


@pytest.mark.parametrize("bad", [-1, 1.5, "2", True])
def test_delay_line_rejects_bad_length(bad):
    with pytest.raises(ConfigError, match="measurement_delay_steps"):
        DelayLine(bad)


# -- the chain over N rigs ------------------------------------------------------------------

CHAIN_OPTIONS = [
    dict(),
    dict(seed=4, theta_noise_std_rad=1e-3, theta_dot_noise_std_rad_s=0.02, x_noise_std_m=1e-4,
         x_dot_noise_std_m_s=1e-3),
    dict(pole_counts_per_rev=4096, cart_counts_per_m=20000.0, velocity_from_counts=True),
    dict(pole_counts_per_rev=1000, velocity_from_counts=True, velocity_cutoff_hz=None,
         measurement_delay_steps=3, seed=9, x_noise_std_m=2e-4),
    dict(measurement_delay_steps=1),
    dict(pole_counts_per_rev=1024, cart_counts_per_m=16000.0, velocity_from_counts=True,
         velocity_estimator="observer", velocity_cutoff_hz=30.0, seed=5, theta_noise_std_rad=1e-3),
    dict(pole_counts_per_rev=2048, velocity_from_counts=True, velocity_estimator="observer",
         measurement_delay_steps=2),
]


def _trajectory(steps=400):
    t = np.arange(steps) * 1e-3
    return np.stack((np.sin(7 * t) + 0.3, 7 * np.cos(7 * t), 0.2 * np.sin(3 * t),
                     0.6 * np.cos(3 * t)))


def _by_the_pieces(options, true):
    """The chain written with the scalar classes, as the hardware adapter composes them."""
    from ftsmc.envs.rig_options import SensorOptions

    o = SensorOptions(**options)
    pole = EncoderQuantizer.rotary(o.pole_counts_per_rev) if o.pole_counts_per_rev else None
    cart = EncoderQuantizer.linear(o.cart_counts_per_m) if o.cart_counts_per_m else None
    est = [CountsVelocityEstimator(1e-3, o.velocity_cutoff_hz, o.velocity_estimator)
           for _ in range(2)] \
        if o.velocity_from_counts else None
    noise = MeasurementNoise(o.noise_std, rng=o.seed)
    delay = DelayLine(o.measurement_delay_steps)
    out = []
    for k, (theta, theta_dot, x, x_dot) in enumerate(true.T.tolist()):
        n = noise.sample()
        theta, x = theta + n[0], x + n[2]
        theta = pole.quantize(theta) if pole else theta
        x = cart.quantize(x) if cart else x
        if est is not None:
            if k == 0:
                est[0].reset(theta, theta_dot)
                est[1].reset(x, x_dot)
            else:
                theta_dot, x_dot = est[0].update(theta), est[1].update(x)
        sample = (theta, theta_dot + n[1], x, x_dot + n[3])
        if k == 0:
            delay.reset(sample)
            out.append(sample)
        else:
            out.append(delay.push(sample))
    return np.array(out).T


def _chain_run(chain, true):
    rows = [chain.reset(*true[:, 0])]
    rows += [chain.measure(*true[:, k]) for k in range(1, true.shape[1])]
    return np.array([np.stack([np.asarray(v, dtype=float) for v in r]) for r in rows])


@pytest.mark.parametrize("index", range(len(CHAIN_OPTIONS)))
def test_one_rig_chain_equals_the_scalar_pieces_bit_for_bit(index):
    from ftsmc.envs.rig_options import SensorOptions
    from ftsmc.envs.sensors import MeasurementChain

    true = _trajectory()
    chain = MeasurementChain(1e-3, [SensorOptions(**CHAIN_OPTIONS[index])])
    got = _chain_run(chain, true)  # (steps, 4) of floats
    np.testing.assert_array_equal(got, _by_the_pieces(CHAIN_OPTIONS[index], true).T)
    assert chain.plain == (index == 0)


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_n_rig_chain_equals_n_one_rig_chains_bit_for_bit(engine, monkeypatch):
    """Both engines of the N-rig chain: its arithmetic compiled (ftsmc/compiled: `make test`
    installs a C compiler) and numpy's."""
    from ftsmc.envs.rig_options import SensorOptions
    from ftsmc.envs.sensors import NOISE_BLOCK, MeasurementChain

    monkeypatch.setenv("FTSMC_KERNEL", "1" if engine == "compiled" else "0")

    steps = NOISE_BLOCK + 50  # crosses a refill of the noise blocks
    true = [_trajectory(steps) * (1 + 0.1 * i) for i in range(len(CHAIN_OPTIONS))]
    batch = MeasurementChain(1e-3, [SensorOptions(**o) for o in CHAIN_OPTIONS])
    stacked = np.stack(true, axis=-1)  # (4, steps, N)
    rows = [batch.reset(*stacked[:, 0])]
    rows += [batch.measure(*stacked[:, k]) for k in range(1, steps)]
    got = np.array([np.stack(r) for r in rows])  # (steps, 4, N)
    for i, options in enumerate(CHAIN_OPTIONS):
        single = _chain_run(MeasurementChain(1e-3, [SensorOptions(**options)]), true[i])
        np.testing.assert_array_equal(got[:, :, i], single, err_msg=str(options))
    assert (batch.kernel_status == "compiled") == (engine == "compiled"), batch.kernel_status


def test_the_hardware_observer_estimates_with_the_same_observer_bit_for_bit():
    """The host's StateObserver (``velocity_estimator="observer"``) on a 1024-count pole and a
    1 cm pulley's cart: its rates equal CountsVelocityEstimator's on the same positions."""
    import dataclasses

    from ftsmc.envs.hardware.calibration import Calibration
    from ftsmc.envs.hardware.messages import StateReport
    from ftsmc.envs.hardware.observer import StateObserver, StuckEncoderMonitor

    cal = Calibration(pole_counts_per_rev=1024, cart_counts_per_m=16297.0)
    host = StateObserver(cal, 1e-3, 30.0, 1e3, 1e3, StuckEncoderMonitor(250_000, 4.0, 0.3),
                         estimator="observer")
    field_names = {f.name for f in dataclasses.fields(StateReport)}
    defaults = {name: 0 for name in field_names}

    def report(k, pole, cart):
        return StateReport(**{**defaults, "seq": k, "device_time_us": 1000 * k,
                              "pole_counts": pole, "cart_counts": cart})

    true = _trajectory(300)
    pole = [round((th - math.pi) * 1024 / (2 * math.pi)) for th in true[0] + math.pi]
    cart = [round(x * 16297.0) for x in true[2]]
    host.start(report(0, pole[0], cart[0]))
    ref = [CountsVelocityEstimator(1e-3, 30.0, "observer") for _ in range(2)]
    ref[0].reset(host.theta, 0.0)
    ref[1].reset(host.x, 0.0)
    for k in range(1, 300):
        assert host.update(report(k, pole[k], cart[k]), 1, 0.0) is None
        assert host.theta_dot == ref[0].update(host.theta)
        assert host.x_dot == ref[1].update(host.x)
    assert ref[0].gain_position < 1.0  # the observer, not the low-pass
