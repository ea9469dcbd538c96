"""Gains validation: every sample of the valid region is accepted, each violation is named."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ftsmc.errors import ConfigError
from ftsmc.gains import GAMMA1_TOLERANCE, FTSMCGains, paper_gains

unit_open = st.floats(min_value=1e-6, max_value=1 - 1e-6)
positive = st.floats(min_value=1e-6, max_value=1e6)


@st.composite
def valid_gains(draw):
    gamma2 = draw(unit_open)
    chi_min = draw(st.floats(1e-3, 10))
    chi_max = chi_min + draw(st.floats(1e-3, 100))
    phi_min = draw(st.floats(1e-3, 10))
    phi_max = phi_min + draw(st.floats(1e-3, 100))
    return dict(
        c1=draw(positive), c2=draw(positive), gamma2=gamma2,
        gamma1=gamma2 / (2 - gamma2) + draw(st.floats(-0.999 * GAMMA1_TOLERANCE,
                                                       0.999 * GAMMA1_TOLERANCE)),
        rho1=draw(st.floats(1, 5)), rho2=draw(st.floats(1, 5)),
        eps1=draw(unit_open), eps2=draw(unit_open), k_s=draw(positive), kappa=draw(positive),
        eta=draw(unit_open), alpha=draw(positive), beta=draw(positive), psi=draw(positive),
        chi_min=chi_min, chi_max=chi_max, chi0=draw(st.floats(chi_min, chi_max)),
        phi_min=phi_min, phi_max=phi_max, phi0=draw(st.floats(phi_min, phi_max)),
    )


@given(valid_gains())
def test_every_sample_of_the_valid_region_is_accepted(values):
    g = FTSMCGains(**values)
    assert g.to_dict()["gamma2"] == values["gamma2"]


VIOLATIONS = [
    ("gamma2", 1.0, "0 < gamma2 < 1"),
    ("gamma2", 0.0, "0 < gamma2 < 1"),
    ("gamma1", 0.5, "gamma1 = gamma2/(2 - gamma2)"),
    ("rho1", 0.99, "1 <= rho1"),
    ("rho2", 0.5, "1 <= rho2"),
    ("eps1", 1.0, "0 < eps1 < 1"),
    ("eps2", 0.0, "0 < eps2 < 1"),
    ("c1", 0.0, "0 < c1"),
    ("c2", -1.0, "0 < c2"),
    ("kappa", 0.0, "0 < kappa"),
    ("k_s", -0.1, "0 < k_s"),
    ("eta", 1.0, "0 < eta < 1"),
    ("alpha", 0.0, "0 < alpha"),
    ("beta", -2.0, "0 < beta"),
    ("psi", 0.0, "0 < psi"),
    ("chi_min", 0.0, "0 < chi_min"),
    ("chi_max", 0.01, "chi_max > chi_min"),
    ("chi0", 1000.0, "chi_min <= chi0 <= chi_max"),
    ("phi0", 0.5, "phi_min <= phi0 <= phi_max"),
    ("tanh_steepness", 0.0, "0 < tanh_steepness"),
    ("kappa", math.inf, "finite"),
    ("c1", math.nan, "finite"),
    ("eta", "0.3", "a real number"),
]


@pytest.mark.parametrize(("name", "value", "constraint"), VIOLATIONS)
def test_each_violated_constraint_is_rejected_with_its_name(name, value, constraint):
    with pytest.raises(ConfigError) as info:
        FTSMCGains(**{name: value})
    message = str(info.value)
    assert message.startswith(f"gains.{name} must satisfy")
    assert constraint in message
    assert repr(float(value) if not isinstance(value, str) else value) in message \
        or str(value) in message
    assert info.value.parameter == f"gains.{name}"


@given(st.sampled_from(["c1", "c2", "kappa", "alpha", "beta", "psi"]),
       st.floats(max_value=0.0, allow_nan=False))
def test_non_positive_rates_rejected(name, value):
    with pytest.raises(ConfigError, match=f"gains.{name} must satisfy"):
        FTSMCGains(**{name: value})


def test_gamma1_derived_when_omitted_and_replace_keeps_the_relation():
    g = FTSMCGains(gamma2=0.6)
    assert g.gamma1 == pytest.approx(0.6 / 1.4, abs=0)
    h = g.replace(gamma2=0.8)
    assert h.gamma1 == pytest.approx(0.8 / 1.2)


def test_gains_are_frozen_and_unknown_names_rejected():
    g = FTSMCGains()
    with pytest.raises(AttributeError):
        g.kappa = 1.0
    with pytest.raises(ConfigError, match="gains.kapa must satisfy one of"):
        g.replace(kapa=1.0)


def test_paper_gains_are_the_printed_values():
    v = paper_gains("vdp")
    assert (v.kappa, v.k_s, v.eta, v.eps1, v.eps2, v.c1, v.c2) == (5, 0.3, 0.3, 0.05, 0.08, 0.5,
                                                                    1.2)
    p = paper_gains("pendulum")
    assert (p.kappa, p.k_s, p.eps1, p.eps2, p.psi) == (15, 0.5, 0.04, 0.07, 7)
    with pytest.raises(ConfigError, match="example must satisfy"):
        paper_gains("cartpole")


@pytest.mark.parametrize(("name", "value"), [("rho1", 238.0), ("rho2", 282.0)])
def test_a_rho_that_overflows_the_outer_gain_is_refused_by_name(name, value):
    """Found by the scenario fuzzer: eps**(gamma - rho) of Eq. (5) overflows for a large rho
    (eps < 1), which raised a bare OverflowError while the surface was built."""
    with pytest.raises(ConfigError, match=f"gains.{name}.*finite") as refused:
        FTSMCGains(**{name: value})
    assert str(value) in str(refused.value)
