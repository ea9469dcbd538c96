"""The reproduction's checks of the paper: Table 1's state reading, tanh/sgn, noise, bands."""

import math

import numpy as np
import pytest

from ftsmc.errors import ConfigError
from ftsmc.reports import paper_checks
from ftsmc.reports.cases import AngleNoise, Case, reaching_band, run_case, steady_state_error
from ftsmc.reports.reproduce import PRINTED


def test_table1_is_the_integrals_of_the_states_at_4_s():
    """paper note 17: the printed Table 1 (5.2961, 24.843, 10.032, 52.452) is int |x1|, |x2|,
    t|x1|, t|x2| of the states over 4 s within 3 % (measured 5.400, 24.770, 10.044, 52.001)."""
    run = run_case(Case("vdp", "vdp"), "remark3", (), 4.0)
    row = paper_checks.state_reading(run, PRINTED["vdp"]["proposed"], 4.0)
    assert row["max_abs_rel_diff"] < 0.03
    for key in paper_checks.STATE_KEYS:
        assert abs(row[f"rel_diff_{key}"]) < 0.03
    # ... and it is not the error reading: IAE e1 over 4 s is far from 5.2961.
    assert run.result.summary["iae_e1"] < 0.5 * PRINTED["vdp"]["proposed"]["iae_e1"]


def test_tanh_power_term_costs_the_finite_time_reaching_on_the_vdp():
    """paper note 2: with tanh(J s) (J = 50) s enters |s| <= 0.01 more than 5x later than with
    sgn(s) from the VDP's s(0) = -6 (measured 8.77 s against 0.78 s)."""
    rows = paper_checks.tanh_vs_sgn(duration_s=12.0)
    vdp = {r["power_term"]: r for r in rows if r["example"] == "vdp"}
    assert vdp["sgn"]["reaching_time"] < 1.5
    assert vdp["tanh"]["reaching_time"] > 5 * vdp["sgn"]["reaching_time"]


def test_angle_noise_reaches_the_controller_and_not_the_scored_state():
    case = Case("pendulum", "pendulum")
    clean = run_case(case, "lqr", (), 2.0)
    zero = run_case(Case("p0", "pendulum", angle_noise_rad=0.0), "lqr", (), 2.0)
    assert np.array_equal(clean.result.data, zero.result.data)
    noisy = run_case(Case("pn", "pendulum", angle_noise_rad=1e-3), "lqr", (), 2.0)
    # The LQR's logged e1 is what it saw: measured minus true error is the noise, std 1 mrad.
    seen = noisy.result["e1"] - (noisy.result.data[:, 1] - noisy.result["ref"])
    assert np.std(seen) == pytest.approx(1e-3, rel=0.1)
    with pytest.raises(ConfigError, match="noise.std_rad"):
        AngleNoise(clean.built.controller, -1.0)


def test_reaching_band_is_the_laws_own_layer():
    bands = {law: reaching_band(run_case(Case("p", "pendulum"), law, (), 0.01).built)
             for law in ("remark3", "thm4", "smc", "ntsm", "ntsm-sat", "lqr")}
    assert bands["smc"] == 0.05 and bands["ntsm-sat"] == 0.05  # Phi
    assert bands["remark3"] == pytest.approx(2 / 50)  # tanh(J s), J = 50
    assert bands["thm4"] == bands["ntsm"] == 0.01
    assert bands["lqr"] is None


def test_steady_state_error_is_the_late_maximum():
    t = np.linspace(0.0, 10.0, 10001)
    e = np.exp(-t) * np.cos(5 * t)
    assert steady_state_error(t, e, 2.0) == pytest.approx(np.max(np.abs(e[t >= 8.0])))
    with pytest.raises(ConfigError, match="window_s"):
        steady_state_error(t, e, 20.0)
    assert math.isfinite(steady_state_error(t, e, 0.5))
