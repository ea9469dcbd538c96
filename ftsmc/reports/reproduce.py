"""Reproduction of the paper's Section IV: Tables 1-2 and Figs. 2-7, 9-14.

``ftsmc reproduce --out DIR`` writes ``DIR/report.md``, ``DIR/tables.json`` and ``DIR/*.png``.
Every run is a built-in scenario (`scenarios`) with one override, so any row can
be rerun alone with ``ftsmc run <scenario> --set controller.law=<law>``.
"""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path

import numpy as np

from ftsmc.envs.plant_params import CONTROL_TIMESTEP_S
from ftsmc.models import ReducedPendulumModel, VanDerPolModel
from ftsmc.references import Sinusoid
from ftsmc.reports import checks_report, paper_checks
from ftsmc.reports.cases import Case, CaseRun, run_case, scores

#: The paper's step [s]: the plants' control period.
PAPER_DT_S = CONTROL_TIMESTEP_S.default

__all__ = ["PRINTED", "reproduce"]

METRIC_KEYS = ("iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv")

#: Tables 1 and 2 as printed ("method in [14]" is unidentified, paper note 18).
PRINTED = {
    "vdp": {
        "proposed": dict(zip(METRIC_KEYS, (5.2961, 24.843, 10.032, 52.452, 34.123), strict=True)),
        "method [14]": dict(zip(METRIC_KEYS, (5.3605, 25.085, 10.122, 52.657, 34.329),
                                strict=True)),
    },
    "pendulum": {
        "proposed": dict(zip(METRIC_KEYS, (0.2862, 0.5026, 0.1145, 0.3035, 2.153), strict=True)),
        "method [14]": dict(zip(METRIC_KEYS, (0.3242, 0.5014, 0.2034, 0.3278, 2.281),
                                strict=True)),
    },
}

#: Controllers compared in each example (the proposed law first).
CONTROLLERS = {
    "vdp": ("remark3", "thm4", "thm3", "thm2", "smc", "ntsm", "ntsm-sat"),
    "pendulum": ("remark3", "thm4", "thm3", "thm2", "smc", "ntsm", "ntsm-sat", "lqr"),
}
DISTURBANCES = ("paper", "triangle", "square")
#: Baseline options that differ from the class defaults, chosen once by hand per example (not
#: fitted to the tables): the VDP's large initial error (e2(0) = -6) needs a steeper NTSM.
BASELINE_OPTIONS = {
    "vdp": {"ntsm": {"beta": 10.0, "K": 2.0}, "ntsm-sat": {"beta": 10.0, "K": 2.0}},
    "pendulum": {},
}
LABELS = {
    "remark3": "proposed, Eqs. (34)-(36)",
    "thm4": "FTSMC Eqs. (25)-(28)",
    "thm3": "FTSMC Eqs. (17)-(18)",
    "thm2": "FTSMC Eq. (13)",
    "smc": "SMC, boundary layer",
    "ntsm": "NTSM (Feng 2002), sgn",
    "ntsm-sat": "NTSM (Feng 2002), sat",
    "lqr": "LQR stabiliser",
}


def _scenario_name(example: str, disturbance: str) -> str:
    return example if disturbance == "paper" else f"{example}-{disturbance}"


def _run(example: str, disturbance: str, law: str, duration_s: float) -> CaseRun:
    name = _scenario_name(example, disturbance)
    overrides = tuple(f"controller.{k}={v}"
                      for k, v in BASELINE_OPTIONS[example].get(law, {}).items())
    return run_case(Case(name, name), law, overrides, duration_s)


def _exact_tracking_input(example: str, horizon_s: float, dt: float = PAPER_DT_S):
    """``(t, u*)``: the input ``u* = (x2d' - f(x1d, x2d)) / b(x1d)`` that makes the nominal plant
    follow the example's reference exactly, ignoring d."""
    t = np.arange(0.0, horizon_s, dt)
    if example == "vdp":
        r, rd, rdd = Sinusoid(2.0, 5.0).arrays(t)
        model = VanDerPolModel()
    else:
        r, rd, rdd = Sinusoid(0.5, 1.0).arrays(t)
        model = ReducedPendulumModel()
    return t, (rdd - model.f(r, rd, t)) / model.b(r, rd, t)


def feedforward_isv(example: str, horizon_s: float, dt: float = PAPER_DT_S) -> float:
    """ISV of the exact-tracking input over ``horizon_s``: any controller that tracks well spends
    about this."""
    _, u = _exact_tracking_input(example, horizon_s, dt)
    return float(np.sum(u**2) * dt)


def _horizon_for_isv(example: str, isv: float, dt: float = PAPER_DT_S) -> float:
    """The horizon [s] at which the exact-tracking input's ISV reaches ``isv``."""
    t, u = _exact_tracking_input(example, 60.0, dt)
    idx = int(np.searchsorted(np.cumsum(u**2) * dt, isv))
    return float(t[min(idx, len(t) - 1)])


def reproduce(out: Path, duration_s: float = 20.0, progress: bool = True) -> Path:
    """Run every comparison, write the figures, ``tables.json`` and ``report.md``; return the
    report's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = [(ex, dist, law) for ex in ("vdp", "pendulum") for dist in DISTURBANCES
            for law in CONTROLLERS[ex]]
    runs: dict[str, CaseRun] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(plan), unit="run", delay=1.0, leave=False)
    for ex, dist, law in plan:
        runs[f"{ex}/{dist}/{law}"] = _run(ex, dist, law, duration_s)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()

    tables = {}
    for key, run in runs.items():
        s = run.result.summary
        sc = scores(run)
        tables[key] = {k: s.get(k) for k in METRIC_KEYS}
        tables[key].update({
            "max_abs_u": s.get("max_abs_u"), "reaching_time": sc["reaching_time"],
            "reaching_band": sc["reaching_band"], "settling_time": sc["settling_time"],
            "ss_error": sc["ss_error"],
            "chattering_tv_per_s": s.get("chattering_tv_per_s"),
            "chattering_hf_share": s.get("chattering_hf_share"),
            "horizon_s": duration_s, "rerun": run.command,
        })
    for ex, table in (("vdp", "table1"), ("pendulum", "table2")):
        for method, values in PRINTED[ex].items():
            tables[f"{table}/printed/{method}"] = dict(values)
    checks = run_checks(progress)
    tables["table1/state-integrals-4s"] = checks["state_reading"]["vdp"]
    tables["table2/state-integrals-4s"] = checks["state_reading"]["pendulum"]
    tables["checks"] = {k: v for k, v in checks.items() if k != "state_reading"}
    (out / "tables.json").write_text(json.dumps(tables, indent=2, default=_json) + "\n")

    figures = _figures(out, runs)
    report = out / "report.md"
    report.write_text(_report(runs, tables, figures, duration_s, checks))
    return report


def run_checks(progress: bool = False) -> dict:
    """The runs of :mod:`ftsmc.reports.paper_checks` at their own horizons (independent of the
    tables' horizon): 4 s for the state reading, 20 s for the rest."""
    steps = [
        ("reference", lambda: {ex: run_case(Case(ex, ex), "remark3", (), 20.0)
                               for ex in ("vdp", "pendulum")}),
        ("gain_sensitivity", paper_checks.gain_sensitivity),
        ("sdot_sources", paper_checks.sdot_sources),
        ("adaptation", paper_checks.adaptation),
        ("first_step_phi", lambda: [paper_checks.first_step_phi(ex)
                                    for ex in ("pendulum", "vdp")]),
        ("tanh_vs_sgn", paper_checks.tanh_vs_sgn),
        ("noise_chattering", paper_checks.noise_chattering),
    ]
    out: dict = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(steps), unit="check", delay=1.0, leave=False)
    for name, fn in steps:
        out[name] = fn()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    ref = out.pop("reference")
    out["state_reading"] = {ex: paper_checks.state_reading(ref[ex], PRINTED[ex]["proposed"])
                            for ex in ref}
    out["horizons"] = {ex: paper_checks.horizon_table(ref[ex]) for ex in ref}
    out["iae_e2_bound"] = {ex: _iae_e2_bound(ref[ex]) for ex in ref}
    return out


def _iae_e2_bound(run: CaseRun) -> dict:
    """``int |e2| >= |e1(0) - e1(T)|`` (e2 = e1'): what any loop that converges spends."""
    e1 = run.result.data[:, 1] - run.result["ref"]
    return {"e1_0": float(e1[0]), "bound": float(abs(e1[0] - e1[-1])),
            "iae_e2": run.result.summary["iae_e2"]}


def _json(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(type(v).__name__)


def _finite(v):
    return None if v is None or not math.isfinite(v) else v


# -- figures ------------------------------------------------------------------------------------
def _figures(out: Path, runs: dict[str, CaseRun]) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[tuple[str, str]] = []
    compare = ("remark3", "smc", "ntsm-sat")

    def save(fig, name, caption):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append((name, caption))

    for ex, first in (("vdp", 2), ("pendulum", 9)):
        x1n, x2n = ("x1", "x2") if ex == "vdp" else ("theta", "theta_dot")
        unit1, unit2, unit_u = ("", "", "") if ex == "vdp" else (" [rad]", " [rad/s]", " [N]")
        base = {law: runs[f"{ex}/paper/{law}"].result for law in compare}
        r0 = base["remark3"]
        cmd = "u" if ex == "vdp" else "force_n"

        def lines(column, ylabel, name, caption, reference=None, xlim=None, suffix="",
                  base=base, r0=r0):
            fig, ax = plt.subplots(figsize=(7, 3.2))
            if reference is not None:
                ax.plot(r0["t"], r0[reference], "k--", lw=1, label="reference")
            for law, res in base.items():
                ax.plot(res["t"], res[column], lw=1.1, label=LABELS[law] + suffix)
            ax.set(xlabel="t [s]", ylabel=ylabel)
            if xlim is not None:
                ax.set_xlim(0, min(xlim, float(r0["t"][-1])))
            ax.legend(fontsize=7)
            save(fig, name, caption)

        lines(x1n, f"{x1n}{unit1}", f"fig{first:02d}_{ex}_{x1n}.png",
              f"Fig. {first}: {x1n}(t) and its reference", reference="ref")
        lines(x2n, f"{x2n}{unit2}", f"fig{first + 1:02d}_{ex}_{x2n}.png",
              f"Fig. {first + 1}: {x2n}(t)", reference="ref_dot")
        lines(cmd, f"u{unit_u}", f"fig{first + 2:02d}_{ex}_u.png",
              f"Fig. {first + 2}: control u(t)")
        lines("s", "s", f"fig{first + 3:02d}_{ex}_s.png", f"Fig. {first + 3}: sliding variable "
              "s(t)", xlim=5.0, suffix=" (its own s)")

        fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
        for law, res in base.items():
            axes[0].plot(res["e1"], res["e2"], lw=1, label=LABELS[law])
        axes[0].set(xlabel="e1", ylabel="e2", title="error phase plane")
        axes[0].legend(fontsize=6)
        axes[1].plot(r0["s"], r0["sdot"], lw=1, color="C0")
        axes[1].set(xlabel="s", ylabel="sdot", title="proposed: s - sdot")
        save(fig, f"fig{first + 4:02d}_{ex}_phase.png",
             f"Fig. {first + 4}: phase portraits e1-e2 and s-sdot")

        fig, axes = plt.subplots(2, 1, figsize=(7, 4.6), sharex=True)
        for ax, dist in zip(axes, ("triangle", "square"), strict=True):
            res = runs[f"{ex}/{dist}/remark3"].result
            ax.plot(res["t"], res[cmd], lw=1)
            ax.set(ylabel=f"u{unit_u}", title=f"{dist} disturbance (proposed)")
        axes[-1].set(xlabel="t [s]")
        save(fig, f"fig{first + 5:02d}_{ex}_u_triangle_square.png",
             f"Fig. {first + 5}: control under (a) triangle, (b) square disturbance")

        res = runs[f"{ex}/paper/remark3"].result
        fig, axes = plt.subplots(2, 1, figsize=(7, 4.2), sharex=True)
        axes[0].plot(res["t"], res["chi_hat"])
        axes[0].set(ylabel="chi_hat")
        axes[1].plot(res["t"], res["phi_hat"])
        axes[1].set(ylabel="phi_hat", xlabel="t [s]")
        save(fig, f"adaptive_gains_{ex}.png",
             f"Adaptive gains of the proposed law, {ex} (paper note 11)")
    return written


# -- report -------------------------------------------------------------------------------------
_fmt = checks_report.fmt


def _report(runs, tables, figures, duration_s: float, checks: dict) -> str:
    lines = ["# Reproduction of Section IV (Tables 1-2, Figs. 2-7 and 9-14)", ""]
    lines += [
        "Generated by `ftsmc reproduce`. Every number and every comparison below was computed by",
        "this run; the printed values are the paper's. Each row can be rerun alone with the",
        "command in `tables.json`.",
        "",
    ]
    lines += _assumptions(runs, duration_s)
    for ex, table in (("vdp", "Table 1 (Van der Pol)"), ("pendulum", "Table 2 (pendulum)")):
        lines += _main_table(ex, table, tables)
    lines += checks_report.state_reading_section(checks)
    lines += checks_report.horizon_section(checks)
    lines += _isv_section(tables, duration_s)
    lines += checks_report.iae_e2_section(checks)
    lines += checks_report.headline_section(tables, LABELS)
    lines += checks_report.sdot_section(checks, _default_sdot())
    lines += checks_report.adaptation_section(checks)
    lines += checks_report.tanh_section(checks)
    lines += checks_report.noise_section(checks, LABELS)
    lines += ["## Figures", ""]
    for name, caption in figures:
        lines += [f"![{caption}]({name})", "", f"*{caption}* (`{name}`)", ""]
    return "\n".join(lines) + "\n"


def _default_sdot() -> tuple[str, float]:
    import inspect

    from ftsmc.laws import Remark3

    params = inspect.signature(Remark3.__init__).parameters
    return params["sdot_source"].default, params["sdot_filter_s"].default


def _assumptions(runs, duration_s: float) -> list[str]:
    from ftsmc.gains import paper_gains

    source, tau = _default_sdot()
    lines = [
        "## Assumptions (the paper gives none of these, paper note 12)",
        "",
        f"- Horizon: {duration_s:g} s for every run of Tables 1-2 below, metrics from t = 0 "
        "(ITAE weight t). Other horizons: the horizon-sensitivity table.",
        "- Control period 1 ms; plant integrated by fixed-step RK4 at 1 kHz with the command held",
        "  (zero-order hold) over each period; the disturbance is evaluated at every RK4 stage.",
        "- ISV is integrated as the held command (exact for a zero-order hold); IAE and ITAE by",
        "  the trapezoidal rule, split exactly at zero crossings (`ftsmc.metrics`).",
        "- Proposed law = Remark 3, Eqs. (34)-(36), with the brace of Eq. (34) restored "
        "(paper note 1)",
        "  and `kappa tanh(J s)|s|^eta` (the paper's Eq. 34; paper note 2).",
    ]
    for ex in ("vdp", "pendulum"):
        g = paper_gains(ex)
        lines.append(
            f"- {ex}: printed gains c1={g.c1:g}, c2={g.c2:g}, gamma1={g.gamma1:.4g}, "
            f"gamma2={g.gamma2:g}, rho1={g.rho1:g}, rho2={g.rho2:g}, eps1={g.eps1:g}, "
            f"eps2={g.eps2:g}, gamma (k_s)={g.k_s:g}, kappa={g.kappa:g}, eta={g.eta:g}, "
            f"psi={g.psi:g} (used by Eq. 18 only). Not printed, chosen here: alpha={g.alpha:g}, "
            f"beta={g.beta:g}, J={g.tanh_steepness:g}, chi_hat(0)={g.chi0:g}, "
            f"phi_hat(0)={g.phi0:g}, projection chi_hat in [{g.chi_min:g}, {g.chi_max:g}], "
            f"phi_hat in [{g.phi_min:g}, {g.phi_max:g}], chi (Eq. 13)={g.chi:g}."
        )
    smc = runs["pendulum/paper/smc"].built.controller
    ntsm = runs["pendulum/paper/ntsm"].built.controller
    ntsm_vdp = runs["vdp/paper/ntsm"].built.controller
    lqr = runs["pendulum/paper/lqr"].built.controller
    lines += [
        f"- sdot for the adaptation laws: `sdot_source=\"{source}\"`, filter {tau * 1e3:g} ms "
        "(paper note 10; the sdot-source table below is the measurement behind the choice).",
        "- Regularisations of (35)-(36): cosh^2 argument capped, sdot/s -> sdot s/(s^2+delta^2),",
        "  coth -> tanh/(tanh^2+delta^2), sgn(sdot)|sdot|^eta, projection onto the bounds",
        "  (paper note 6-9; `ftsmc.laws`).",
        "- Triangle and square disturbances extended periodically (periods 4 s and 2 s).",
        "- 'Method in [14]' is unidentified; the baselines are named and reproducible "
        "(paper note 18):",
        f"  boundary-layer SMC (lambda={smc.lam:g}, k_s={smc.k_s:g}, K={smc.K:g}, "
        f"Phi={smc.Phi:g}), NTSM of Feng-Yu-Man 2002 (beta={ntsm.beta:g}, "
        f"p/q={ntsm.p}/{ntsm.q}, K={ntsm.K:g}, Phi={ntsm.Phi:g}; beta={ntsm_vdp.beta:g}, "
        f"K={ntsm_vdp.K:g} for the VDP, whose e2(0) = -6 needs a steeper terminal surface), and",
        f"  for the pendulum an LQR on the linearised Eq. (42) (gains {lqr.k1:.4g}, "
        f"{lqr.k2:.4g}). These are NOT gain-matched to the FTSMC's kappa: `ftsmc compare` runs",
        "  every law at a matched switching gain and at tuned gains.",
        f"- Reaching time of s is measured into each law's own band: {checks_report.BAND_TEXT}",
        "  A dash: the law has no s (LQR) or never enters its band.",
        "- Steady-state error: max |e1| over the last 2 s. Settling: |e1| <= 0.01 from then on.",
        f"- Machine: Python {platform.python_version()}, numpy {np.__version__}.",
        "",
    ]
    return lines


def _main_table(ex: str, table: str, tables: dict) -> list[str]:
    lines = [f"## {table}, paper disturbance", "",
             "| method | IAE e1 | IAE e2 | ITAE e1 | ITAE e2 | ISV | max abs u | reaching s [s] "
             "(band) | settling [s] | ss error |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for method, values in PRINTED[ex].items():
        lines.append(f"| printed: {method} | " + " | ".join(_fmt(values[k]) for k in
                                                           METRIC_KEYS) + " | - | - | - | - |")
    for law in CONTROLLERS[ex]:
        row = tables[f"{ex}/paper/{law}"]
        band = "-" if row["reaching_band"] is None else f"{_fmt(row['reaching_time'])} " \
            f"({row['reaching_band']:g})"
        lines.append(f"| ours: {LABELS[law]} | " + " | ".join(
            _fmt(row[k]) for k in METRIC_KEYS) + f" | {_fmt(row['max_abs_u'])} | {band} | "
            f"{_fmt(row['settling_time'])} | {_fmt(row['ss_error'])} |")
    lines.append("")
    lines += [f"### {table}: robustness runs (triangle and square disturbances)", "",
              "| disturbance | method | IAE e1 | IAE e2 | ITAE e1 | ITAE e2 | ISV | "
              "chattering TV [u/s] |", "|---|---|---|---|---|---|---|---|"]
    for dist in ("triangle", "square"):
        for law in CONTROLLERS[ex]:
            row = tables[f"{ex}/{dist}/{law}"]
            lines.append(f"| {dist} | {LABELS[law]} | " + " | ".join(
                _fmt(row[k]) for k in METRIC_KEYS) + f" | {_fmt(row['chattering_tv_per_s'])} |")
    lines.append("")
    return lines


def _isv_section(tables, duration_s: float) -> list[str]:
    lines = ["## ISV cannot match, and why", ""]
    for ex, table in (("vdp", "Table 1"), ("pendulum", "Table 2")):
        ours = tables[f"{ex}/paper/remark3"]
        printed = PRINTED[ex]["proposed"]
        ff = feedforward_isv(ex, duration_s)
        t_star = _horizon_for_isv(ex, printed["isv"])
        lines += [
            f"- {table}: ours {_fmt(ours['isv'])} against the printed {printed['isv']}. The "
            f"input that makes the nominal plant follow the reference exactly, "
            f"u* = (x2d' - f(x_d))/b(x_d), has ISV = {ff:.4g} over {duration_s:g} s and reaches "
            f"the printed {printed['isv']} after only {t_star:.3g} s. Any controller that "
            f"tracks the reference for longer must spend more, so the printed ISV implies a "
            f"very short horizon, another definition, or a scaled u.",
        ]
    lines += [
        "- The baselines are tuned once by hand, not against the table; the proposed law is not",
        "  tuned toward the printed numbers either (paper note 17).",
        "",
    ]
    return lines
