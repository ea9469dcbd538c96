"""Checks of the paper's claims beyond Tables 1-2, each computed from its own runs.

Used by :mod:`ftsmc.reports.reproduce`; every function returns plain data (rows of numbers and
the commands that reproduce them) and the report turns them into tables and sentences:

* :func:`state_reading` -- the printed Table 1 read as integrals of the *states* ``|x1|``,
  ``|x2|``, ``t|x1|``, ``t|x2|`` over a short horizon (what matches it, at 4 s);
* :func:`horizon_table` -- every index at several horizons (the paper gives none);
* :func:`gain_sensitivity` -- how much the unprinted gains (J, alpha = beta, chi_hat(0),
  phi_hat(0), tanh/sgn) move the state reading;
* :func:`sdot_sources` -- how well each ``sdot_source`` estimates the true ``ds/dt``;
* :func:`adaptation` -- adaptation on against off, and the first-step fall of phi_hat;
* :func:`tanh_vs_sgn` -- what Remark 3's ``tanh(J s)`` costs the finite-time reaching;
* :func:`noise_chattering` -- the command's total variation with 1 mrad of angle noise.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ftsmc import metrics
from ftsmc.envs.plant_params import CONTROL_TIMESTEP_S
from ftsmc.gains import paper_gains
from ftsmc.laws import Remark3
from ftsmc.models import ReducedPendulumModel, VanDerPolModel
from ftsmc.reports.cases import Case, CaseRun, run_case, scores

__all__ = ["adaptation", "first_step_phi", "gain_sensitivity", "horizon_table",
           "noise_chattering", "sdot_sources", "state_reading", "tanh_vs_sgn"]

STATE_KEYS = ("iae_x1", "iae_x2", "itae_x1", "itae_x2")
HORIZONS_S = (1.0, 2.0, 4.0, 5.0, 10.0, 20.0)


def state_integrals(run: CaseRun, horizon_s: float) -> dict[str, float]:
    """``int |x1|, int |x2|, int t|x1|, int t|x2|`` over ``[0, horizon_s]`` (states, not errors)."""
    res = run.result
    t = res["t"]
    end = min(horizon_s, float(t[-1]))
    x1, x2 = res.data[:, 1], res.data[:, 2]
    return {"iae_x1": metrics.iae(t, x1, t_end=end), "iae_x2": metrics.iae(t, x2, t_end=end),
            "itae_x1": metrics.itae(t, x1, t_end=end), "itae_x2": metrics.itae(t, x2, t_end=end)}


def error_integrals(run: CaseRun, horizon_s: float) -> dict[str, float]:
    """IAE/ITAE of e1, e2 and the (zero-order-hold) ISV over ``[0, horizon_s]``."""
    res = run.result
    t = res["t"]
    end = min(horizon_s, float(t[-1]))
    e1 = res.data[:, 1] - res["ref"]
    e2 = res.data[:, 2] - res["ref_dot"]
    u = res.data[:, res.fields.index("force_n" if "force_n" in res else "u")]
    return {"iae_e1": metrics.iae(t, e1, t_end=end), "iae_e2": metrics.iae(t, e2, t_end=end),
            "itae_e1": metrics.itae(t, e1, t_end=end), "itae_e2": metrics.itae(t, e2, t_end=end),
            "isv": metrics.isv(t, u, t_end=end, method="zoh")}


def state_reading(run: CaseRun, printed: dict[str, float], horizon_s: float = 4.0) -> dict:
    """The state integrals at ``horizon_s`` beside the printed IAE/ITAE (one row)."""
    ours = state_integrals(run, horizon_s)
    keys = ("iae_e1", "iae_e2", "itae_e1", "itae_e2")
    row = {"horizon_s": horizon_s, **ours}
    for k, pk in zip(STATE_KEYS, keys, strict=True):
        row[f"printed_{pk}"] = printed[pk]
        row[f"rel_diff_{k}"] = ours[k] / printed[pk] - 1.0
    row["max_abs_rel_diff"] = max(abs(row[f"rel_diff_{k}"]) for k in STATE_KEYS)
    row["rerun"] = run.command
    return row


def horizon_table(run: CaseRun, horizons=HORIZONS_S) -> list[dict]:
    """Every index of ``run`` at each horizon: error integrals, ISV and state integrals."""
    rows = []
    for h in horizons:
        if h > float(run.result["t"][-1]) + 2 * run.built.env.control_timestep():
            continue
        rows.append({"horizon_s": h, **error_integrals(run, h), **state_integrals(run, h)})
    return rows


def gain_sensitivity(horizon_s: float = 4.0) -> dict:
    """The VDP state reading (IAE of x1, x2 at ``horizon_s``) over a grid of the gains the paper
    does not print, at the corners of a box: J in {10, 200}, alpha = beta in {1e-3, 1e-1},
    chi_hat(0) in {0.5, 2}, phi_hat(0) in {5, 20}, power term tanh or sgn (32 runs of
    ``horizon_s``; the state reading is causal, so a 4 s run gives the 4 s integrals)."""
    case = Case("vdp", "vdp")
    values = {k: [] for k in ("iae_x1", "iae_x2", "iae_e1")}
    grid = itertools.product((10.0, 200.0), (1e-3, 1e-1), (0.5, 2.0), (5.0, 20.0),
                             ("tanh", "sgn"))
    n = 0
    for j, ab, chi0, phi0, power in grid:
        sets = (f"gains.tanh_steepness={j}", f"gains.alpha={ab}", f"gains.beta={ab}",
                f"gains.chi0={chi0}", f"gains.phi0={phi0}", f'controller.power_term="{power}"')
        run = run_case(case, "remark3", sets, duration_s=horizon_s)
        st = state_integrals(run, horizon_s)
        values["iae_x1"].append(st["iae_x1"])
        values["iae_x2"].append(st["iae_x2"])
        values["iae_e1"].append(run.result.summary["iae_e1"])
        n += 1
    out: dict = {"runs": n, "horizon_s": horizon_s}
    for k, v in values.items():
        a = np.array(v)
        out[k] = {"min": float(a.min()), "max": float(a.max()),
                  "spread": float(a.max() / a.min() - 1.0)}
    return out


# -- sdot --------------------------------------------------------------------------------------
SDOT_CONFIGS = (("model", 0.0), ("difference", 0.005), ("difference", 0.02),
                ("observer", 0.005), ("observer", 0.02), ("observer", 0.1))
SDOT_CASES = (
    Case("vdp-square", "vdp-square", description="VDP, square disturbance"),
    Case("pendulum-square", "pendulum-square", description="pendulum, square disturbance"),
    Case("rig-encoder-noise", "paper-track",
         plant={"theta_noise_std_rad": 1e-3, "velocity_from_counts": True,
                "pole_counts_per_rev": 4000},
         description="MuJoCo rig, 4000-count encoder, velocity from counts, 1 mrad noise"),
)


def _true_sdot(run: CaseRun) -> np.ndarray:
    """``x2'' - x2d'' + c1 S1(e1) + c2 S2(e2)`` with the engine's own acceleration."""
    res = run.result
    surf = run.built.controller.surface
    terms = np.array([surf.terms(a, b) for a, b in zip(res["e1"], res["e2"], strict=True)])
    accel = next(f for f in res.fields if f.endswith("_engine"))
    return res[accel] - res["ref_ddot"] + surf.c1 * terms[:, 0] + surf.c2 * terms[:, 1]


def sdot_sources(duration_s: float = 5.0) -> list[dict]:
    """RMS error of each source's ``sdot`` against the true one (after 50 ms), per case."""
    rows = []
    for case in SDOT_CASES:
        for source, tau in SDOT_CONFIGS:
            run = run_case(case, "remark3", (f'controller.sdot_source="{source}"',
                                             f"controller.sdot_filter_s={tau}"), duration_s)
            late = run.result["t"] > 0.05
            truth = _true_sdot(run)
            err = run.result["sdot"][late] - truth[late]
            rows.append({"case": case.name, "description": case.description, "source": source,
                         "filter_s": tau, "rms_error": float(np.sqrt(np.mean(err**2))),
                         "rms_true": float(np.sqrt(np.mean(truth[late] ** 2))),
                         "rerun": run.command})
    return rows


# -- adaptation --------------------------------------------------------------------------------
STEP_TIME_S = 8.0
ADAPT_CASES = (
    Case("vdp", "vdp"), Case("vdp-square", "vdp-square"), Case("pendulum", "pendulum"),
    Case("pendulum-square", "pendulum-square"),
    Case("pendulum-step", "pendulum",
         overrides=('plant_options.disturbance=["paper-pendulum", '
                    f'{{kind = "step", amplitude = 5.0, time_s = {STEP_TIME_S}}}]',),
         description=f"pendulum, paper disturbance plus a 5 rad/s^2 step at {STEP_TIME_S:g} s"),
)
ADAPT_CONFIGS = {
    "on (observer)": ('controller.sdot_source="observer"',),
    "on (model sdot)": ('controller.sdot_source="model"',),
    "off (alpha = beta = 1e-12)": ("gains.alpha=1e-12", "gains.beta=1e-12"),
}


def adaptation(duration_s: float = 20.0) -> list[dict]:
    """Remark 3 with adaptation on (observer or model sdot) and off, per case."""
    rows = []
    for case in ADAPT_CASES:
        for label, sets in ADAPT_CONFIGS.items():
            run = run_case(case, "remark3", sets, duration_s)
            res = run.result
            t, chi, phi = res["t"], res["chi_hat"], res["phi_hat"]
            row = {"case": case.name, "config": label, **scores(run),
                   "chi_end": float(chi[-1]), "chi_min": float(chi.min()),
                   "chi_max": float(chi.max()), "phi_after_first_step": float(phi[0]),
                   "phi_end": float(phi[-1]), "phi_max": float(phi.max()), "rerun": run.command}
            if case.name == "pendulum-step":
                k = int(np.searchsorted(t, STEP_TIME_S))
                row["chi_before_step"] = float(chi[k - 1])
                row["chi_max_after_step"] = float(chi[k:].max())
                row["iae_e1_after_step"] = metrics.iae(t, res["e1"], t_start=STEP_TIME_S)
            rows.append(row)
    return rows


def first_step_phi(example: str = "pendulum") -> dict:
    """The first Euler step of Eq. (35) at the paper's initial state, recomputed."""
    g = paper_gains(example)
    if example == "pendulum":
        model, x0, ref = ReducedPendulumModel(), (0.5, -1.0), (0.0, 0.5, 0.0)
    else:
        model, x0, ref = VanDerPolModel(), (1.5, 4.0), (0.0, 10.0, 0.0)
    law = Remark3(model, g, dt=CONTROL_TIMESTEP_S.default, sdot_source="model")
    law.compute(0.0, *x0, *ref)
    _, _, s, sdot, _, phi = law.internals()[:6]
    b = model.b(*x0, 0.0)
    arg = abs(g.phi0 * s)
    cosh2 = math.cosh(min(arg, g.cosh_argument_limit)) ** 2
    rate = (g.alpha * b * math.tanh(g.tanh_steepness * b) * cosh2 * sdot * s
            / (s * s + g.s_regularisation**2) / g.chi0)
    return {"example": example, "s0": s, "sdot0": sdot, "phi0": g.phi0, "phi_s": g.phi0 * s,
            "cap": g.cosh_argument_limit, "cosh2": cosh2, "rate": rate, "step": rate * law.dt,
            "phi_after": phi, "phi_min": g.phi_min}


# -- tanh / sgn, noise ----------------------------------------------------------------------------
def tanh_vs_sgn(duration_s: float = 20.0, band: float = 0.01) -> list[dict]:
    """Remark 3 with ``tanh(J s)`` (the paper's) and ``sgn(s)`` power terms, reaching time into
    the same band for both."""
    rows = []
    for example in ("vdp", "pendulum"):
        for power in ("tanh", "sgn"):
            run = run_case(Case(example, example), "remark3",
                           (f'controller.power_term="{power}"',), duration_s)
            res = run.result
            reach = metrics.reaching_time(res["t"], res["s"], band=band)
            rows.append({"example": example, "power_term": power, "band": band,
                         "reaching_time": None if not math.isfinite(reach) else reach,
                         **{k: v for k, v in scores(run).items() if k != "reaching_time"},
                         "rerun": run.command})
    return rows


NOISE_LAWS = ("remark3", "thm4", "thm3", "thm2", "smc", "ntsm", "ntsm-sat", "lqr")


def noise_chattering(std_rad: float = 1e-3, duration_s: float = 20.0) -> list[dict]:
    """Every pendulum law with and without ``std_rad`` of angle noise: total variation of the
    force, IAE and steady-state error of the true angle."""
    rows = []
    for noise in (0.0, std_rad):
        case = Case("pendulum-noise" if noise else "pendulum", "pendulum", angle_noise_rad=noise)
        for law in NOISE_LAWS:
            run = run_case(case, law, (), duration_s)
            rows.append({"law": law, "noise_rad": noise, **scores(run), "rerun": run.command})
    return rows
