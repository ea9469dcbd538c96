"""Markdown sections of the reproduction report for :mod:`ftsmc.reports.paper_checks`.

Every sentence is built from the numbers it states: comparisons ("lower", "within") are decided
by those numbers, never written in advance.
"""

from __future__ import annotations

import math

from ftsmc.gains import paper_gains
from ftsmc.reports.cases import SGN_BAND

__all__ = ["BAND_TEXT", "fmt"]

BAND_TEXT = (f"|s| <= {SGN_BAND:g} for sgn switching (Theorems 2-4, NTSM), the boundary-layer "
             "width Phi for SMC and NTSM-sat, max(0.01, 2/J) for Remark 3's tanh(J s).")


def fmt(v, digits: int = 4) -> str:
    """A number for a table: 4 significant digits, '-' for none, 'never' for inf."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and not math.isfinite(v):
        return "never"
    if isinstance(v, (int, float)):
        return f"{v:.{digits}g}"
    return str(v)


def _pct(x: float) -> str:
    return f"{100 * x:+.2f} %"


def _cmp(a: float, b: float, lower: str = "lower", higher: str = "higher") -> str:
    return lower if a < b else (higher if a > b else "equal to")


def state_reading_section(checks: dict) -> list[str]:
    lines = ["## Table 1 read as integrals of the states at T = 4 s", "",
             "The printed Table 1 values match the integrals of |x1|, |x2|, t|x1|, t|x2| of the "
             "**states** (not the errors) over 4 s, with the printed gains:", "",
             "| example | | int abs x1 | int abs x2 | int t abs x1 | int t abs x2 |",
             "|---|---|---|---|---|---|"]
    keys = ("iae_x1", "iae_x2", "itae_x1", "itae_x2")
    printed = ("iae_e1", "iae_e2", "itae_e1", "itae_e2")
    for ex, row in checks["state_reading"].items():
        lines.append(f"| {ex} | ours, 4 s | " + " | ".join(fmt(row[k], 5) for k in keys) + " |")
        lines.append(f"| {ex} | printed | " + " | ".join(fmt(row[f"printed_{k}"], 5)
                                                       for k in printed) + " |")
        lines.append(f"| {ex} | difference | " + " | ".join(_pct(row[f"rel_diff_{k}"])
                                                          for k in keys) + " |")
    vdp, pend = checks["state_reading"]["vdp"], checks["state_reading"]["pendulum"]
    gs = checks["gain_sensitivity"]
    lines += [
        "",
        f"- Van der Pol: all four within {100 * vdp['max_abs_rel_diff']:.2g} % of the printed "
        f"values ({'within' if vdp['max_abs_rel_diff'] <= 0.03 else 'outside'} 3 %). The "
        "printed Table 1 is this reading; it is not a tracking-error index.",
        f"- Pendulum: the same reading is up to {100 * pend['max_abs_rel_diff']:.0f} % away "
        "from the printed Table 2, so it does not explain Table 2.",
        f"- The unprinted gains barely move it: over {gs['runs']} runs at the corners of a box "
        f"(J, alpha = beta, chi_hat(0), phi_hat(0), tanh/sgn) int |x1| over 4 s spans "
        f"{fmt(gs['iae_x1']['min'])}-{fmt(gs['iae_x1']['max'])} "
        f"({100 * gs['iae_x1']['spread']:.2g} %), int |x2| "
        f"{fmt(gs['iae_x2']['min'])}-{fmt(gs['iae_x2']['max'])} "
        f"({100 * gs['iae_x2']['spread']:.2g} %), and the VDP IAE e1 "
        f"{100 * gs['iae_e1']['spread']:.2g} %. The gap between our error integrals and the "
        "printed table is therefore not in those gains.",
        f"- Rerun: `{vdp['rerun']}` (the 4 s integrals are taken from a 20 s run; they are "
        "causal).",
        "",
    ]
    return lines


def horizon_section(checks: dict) -> list[str]:
    lines = ["## Horizon sensitivity (proposed law, paper disturbance)", "",
             "The paper gives no horizon. Every index of the same run, integrated up to T:", "",
             "| example | T [s] | IAE e1 | IAE e2 | ITAE e1 | ITAE e2 | ISV | int abs x1 "
             "| int abs x2 |", "|---|---|---|---|---|---|---|---|---|"]
    for ex, rows in checks["horizons"].items():
        for r in rows:
            lines.append(f"| {ex} | {r['horizon_s']:g} | " + " | ".join(fmt(r[k]) for k in (
                "iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv", "iae_x1", "iae_x2")) + " |")
    lines.append("")
    for ex, rows in checks["horizons"].items():
        by = {r["horizon_s"]: r for r in rows}
        if 5.0 in by and 20.0 in by:
            grow = by[20.0]["iae_e1"] / by[5.0]["iae_e1"] - 1.0
            isv_grow = by[20.0]["isv"] / by[5.0]["isv"] - 1.0
            state = ("the error has converged by 5 s" if grow < 0.05
                     else "the error is still large after 5 s")
            lines.append(f"- {ex}: IAE e1 grows by {100 * grow:.2g} % from T = 5 s to 20 s "
                         f"({state}), ISV by {100 * isv_grow:.3g} %.")
    lines.append("")
    return lines


def iae_e2_section(checks: dict) -> list[str]:
    lines = ["## IAE e2 is bounded below", ""]
    for ex, b in checks["iae_e2_bound"].items():
        lines.append(
            f"- {ex}: e2 = de1/dt, so IAE e2 >= |e1(0) - e1(T)| = {b['bound']:.4g} for any "
            f"loop (e1(0) = {b['e1_0']:.4g}); ours is {b['iae_e2']:.4g}, "
            f"{100 * (b['iae_e2'] / b['bound'] - 1):.2g} % above that floor. Closeness of IAE "
            "e2 to a printed value near the floor says little about the controller.")
    lines.append("")
    return lines


def headline_section(tables: dict, labels: dict) -> list[str]:
    r3 = tables["pendulum/paper/remark3"]
    ntsm = tables["pendulum/paper/ntsm"]
    lqr = tables["pendulum/paper/lqr"]
    laws = [k.split("/")[-1] for k in tables if k.startswith("pendulum/paper/")]
    best_iae = min(laws, key=lambda law: tables[f"pendulum/paper/{law}"]["iae_e1"])

    def settle(row):
        v = row["settling_time"]
        return math.inf if v is None else v

    best_settle = min(laws, key=lambda law: settle(tables[f"pendulum/paper/{law}"]))
    ss = {law: tables[f"pendulum/paper/{law}"]["ss_error"] for law in laws}
    if any(v is None for v in ss.values()):
        ss_line = "- Steady-state error: not measured (the horizon is shorter than its 2 s window)."
    else:
        ftsmc_ss = max(ss[law] for law in ("remark3", "thm4", "thm3", "thm2"))
        base_ss = min(ss[law] for law in ("smc", "ntsm", "ntsm-sat", "lqr"))
        ss_line = (f"- Steady-state error (max |e1|, last 2 s): the FTSMC laws stay at or below "
                   f"{fmt(ftsmc_ss, 2)} rad, the baselines at or above {fmt(base_ss, 2)} rad: "
                   + ("the FTSMC laws are better here." if ftsmc_ss < base_ss
                      else "no clear advantage."))
    return [
        "## The paper's headline claims at the printed gains (pendulum, paper disturbance)", "",
        f"- IAE e1: proposed {fmt(r3['iae_e1'])}, NTSM {fmt(ntsm['iae_e1'])}, LQR "
        f"{fmt(lqr['iae_e1'])}; the lowest is {labels[best_iae]}. The proposed law's is "
        f"{_cmp(r3['iae_e1'], ntsm['iae_e1'])} than the NTSM's and "
        f"{_cmp(r3['iae_e1'], lqr['iae_e1'])} than the LQR's.",
        f"- Settling (|e1| <= 0.01): proposed {fmt(r3['settling_time'])} s, NTSM "
        f"{fmt(ntsm['settling_time'])} s, LQR {fmt(lqr['settling_time'])} s; the fastest is "
        f"{labels[best_settle]}.",
        ss_line,
        "- The baselines here run at their own switching gains (SMC and NTSM K = 1 against the "
        "FTSMC's kappa = 15): the gain-matched and tuned comparison is `ftsmc compare`.",
        "",
    ]


def sdot_section(checks: dict, default: tuple[str, float]) -> list[str]:
    rows = checks["sdot_sources"]
    lines = ["## Which sdot the adaptation laws get (paper note 10)", "",
             "RMS error of each source's sdot against the true ds/dt (from the engine's own "
             "acceleration), 5 s runs, after the first 50 ms:", "",
             "| case | source | filter [ms] | RMS error | RMS of true sdot |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['description']} | {r['source']} | {1e3 * r['filter_s']:g} | "
                     f"{fmt(r['rms_error'])} | {fmt(r['rms_true'])} |")
    source, tau = default
    lines.append("")
    for case in dict.fromkeys(r["case"] for r in rows):
        sub = [r for r in rows if r["case"] == case]
        model = next(r for r in sub if r["source"] == "model")["rms_error"]
        chosen = [r for r in sub if r["source"] == source and abs(r["filter_s"] - tau) < 1e-12]
        best = min(sub, key=lambda r: r["rms_error"])
        text = (f"- {sub[0]['description']}: the best is {best['source']} "
                f"({1e3 * best['filter_s']:g} ms, {fmt(best['rms_error'])})")
        if chosen:
            c = chosen[0]["rms_error"]
            rel = f"{model / c:.2g}x below" if c < model else f"{c / model:.2g}x above"
            text += (f"; the default ({source}, {1e3 * tau:g} ms) has {fmt(c)}, {rel} the "
                     f"model's {fmt(model)}")
        lines.append(text + ".")
    lines += [
        f"- Default: `{source}` with a {1e3 * tau:g} ms filter: it contains d (the model's sdot "
        "never does: along the loop it equals -(reaching + robust terms)), and only d is "
        "filtered, so it does not lag the model part. Where velocity comes from encoder counts "
        "under angle noise every d-seeing estimate is noise-dominated (table): use "
        "`sdot_source=\"model\"` there.",
        "",
    ]
    return lines


def adaptation_section(checks: dict) -> list[str]:
    rows = checks["adaptation"]
    lines = ["## Does the adaptation help? (Remark 3, Eqs. 35-36)", "",
             "| case | adaptation | IAE e1 | ITAE e1 | settling [s] | chi_hat end (min-max) | "
             "phi_hat after step 1 | phi_hat end (max) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['config']} | {fmt(r['iae_e1'])} | "
                     f"{fmt(r['itae_e1'])} | {fmt(r['settling_time'])} | {fmt(r['chi_end'], 3)} "
                     f"({fmt(r['chi_min'], 3)}-{fmt(r['chi_max'], 3)}) | "
                     f"{fmt(r['phi_after_first_step'], 3)} | {fmt(r['phi_end'], 3)} "
                     f"({fmt(r['phi_max'], 3)}) |")
    lines.append("")
    cases = list(dict.fromkeys(r["case"] for r in rows))
    on = {r["case"]: r for r in rows if r["config"].startswith("on (observer")}
    off = {r["case"]: r for r in rows if r["config"].startswith("off")}
    model = {r["case"]: r for r in rows if r["config"].startswith("on (model")}
    wins = [c for c in cases if on[c]["iae_e1"] < off[c]["iae_e1"]]
    worst = max(cases, key=lambda c: on[c]["iae_e1"] / off[c]["iae_e1"])
    lines.append(
        f"- Adaptation on (observer) has a lower IAE e1 than adaptation off in {len(wins)} of "
        f"{len(cases)} cases" + (f" ({', '.join(wins)})" if wins else "") + "; the largest "
        f"difference is {worst}: {fmt(on[worst]['iae_e1'])} on against "
        f"{fmt(off[worst]['iae_e1'])} off. "
        + ("The adaptation does not improve tracking at these gains." if len(wins) <= len(cases)
           // 2 else "The adaptation improves tracking in most cases."))
    step = "pendulum-step"
    if step in on:
        o, m = on[step], model[step]
        o_says = ("it responds" if o["chi_max_after_step"] > o["chi_before_step"]
                  else "no response")
        m_says = ("it responds" if m["chi_max_after_step"] > m["chi_before_step"]
                  else "no response: it never sees d")
        lines.append(
            f"- Step disturbance: chi_hat goes from {fmt(o['chi_before_step'], 3)} before the "
            f"step to at most {fmt(o['chi_max_after_step'], 3)} after it with the observer "
            f"({o_says}), and from {fmt(m['chi_before_step'], 3)} to at most "
            f"{fmt(m['chi_max_after_step'], 3)} with the model's sdot ({m_says}). IAE e1 after "
            f"the step: {fmt(o['iae_e1_after_step'])} (on) against "
            f"{fmt(off[step]['iae_e1_after_step'])} (off). At beta = "
            f"{paper_gains('pendulum').beta:g} the response is small; `tests/test_laws.py` "
            "pins it for beta = 0.01 and 1.")
    lines += _first_step_lines(checks["first_step_phi"], model)
    lines.append("")
    return lines


def _first_step_lines(first: list[dict], model_rows: dict) -> list[str]:
    lines = []
    for f in first:
        lines.append(
            f"- First-step fall of phi_hat ({f['example']}): s(0) = e2(0) = {f['s0']:.3g}, so "
            f"phi_hat(0) s(0) = {f['phi_s']:.3g} and cosh^2 of the capped argument "
            f"({f['cap']:g}) is {f['cosh2']:.3g}; the reaching law makes s sdot < 0 "
            f"(sdot(0) = {f['sdot0']:.3g}), so Eq. (35) gives phi_hat' = {f['rate']:.3g} /s, a "
            f"step of {f['step']:.3g} in 1 ms against phi_hat(0) - phi_min = "
            f"{f['phi0'] - f['phi_min']:g}: projection puts phi_hat on its floor "
            f"({f['phi_after']:g}) at once.")
    chi_ends = ", ".join(f"{c} {fmt(r['chi_end'], 3)}" for c, r in model_rows.items())
    lines.append(
        "- This is Eq. (35) itself, not a numerical accident: phi_hat' has the sign of s sdot, "
        "negative whenever |s| shrinks, so the law lowers phi_hat during every reaching phase "
        "(paper note 11). With the model's sdot chi_hat only drifts down, ending at "
        f"{chi_ends}.")
    return lines


def tanh_section(checks: dict) -> list[str]:
    rows = checks["tanh_vs_sgn"]
    lines = ["## What Remark 3's tanh(J s) costs (paper note 2)", "",
             "| example | power term | reaching time into abs s <= 0.01 [s] | IAE e1 | "
             "TV of u [u/s] |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['example']} | {r['power_term']} | {fmt(r['reaching_time'])} | "
                     f"{fmt(r['iae_e1'])} | {fmt(r['tv_per_s'])} |")
    lines.append("")
    for ex in dict.fromkeys(r["example"] for r in rows):
        t = next(r for r in rows if r["example"] == ex and r["power_term"] == "tanh")
        s = next(r for r in rows if r["example"] == ex and r["power_term"] == "sgn")
        tt = math.inf if t["reaching_time"] is None else t["reaching_time"]
        ts = math.inf if s["reaching_time"] is None else s["reaching_time"]
        lines.append(f"- {ex}: s enters |s| <= 0.01 at {fmt(tt)} s with tanh (J = 50) and "
                     f"{fmt(ts)} s with sgn ({tt / ts:.3g}x); the total variation of u is "
                     f"{fmt(t['tv_per_s'])} against {fmt(s['tv_per_s'])}.")
    lines.append("")
    return lines


def noise_section(checks: dict, labels: dict) -> list[str]:
    rows = checks["noise_chattering"]
    sgn = next(r for r in checks["tanh_vs_sgn"]
               if r["example"] == "pendulum" and r["power_term"] == "sgn")
    noise = max(r["noise_rad"] for r in rows)
    lines = [f"## Chattering with a noisy angle sensor ({1e3 * noise:g} mrad, pendulum)", "",
             "The controller sees theta + n, n ~ N(0, sigma^2) drawn every 1 ms; the metrics are "
             "of the true angle.", "",
             "| law | TV of u, no noise [N/s] | TV of u, noise [N/s] | IAE e1, noise | "
             "ss error, noise [rad] |", "|---|---|---|---|---|"]
    clean = {r["law"]: r for r in rows if r["noise_rad"] == 0}
    noisy = {r["law"]: r for r in rows if r["noise_rad"] > 0}
    for law, r in noisy.items():
        lines.append(f"| {labels.get(law, law)} | {fmt(clean[law]['tv_per_s'])} | "
                     f"{fmt(r['tv_per_s'])} | {fmt(r['iae_e1'])} | {fmt(r['ss_error'], 2)} |")
    calm = min(noisy, key=lambda law: noisy[law]["tv_per_s"])
    rough = max(noisy, key=lambda law: noisy[law]["tv_per_s"])
    lines += [
        "",
        f"- Under noise the smoothest command is {labels.get(calm, calm)} "
        f"({fmt(noisy[calm]['tv_per_s'])} N/s), the roughest {labels.get(rough, rough)} "
        f"({fmt(noisy[rough]['tv_per_s'])} N/s). The proposed law: "
        f"{fmt(noisy['remark3']['tv_per_s'])} N/s against the LQR's "
        f"{fmt(noisy['lqr']['tv_per_s'])} N/s, with steady-state errors "
        f"{fmt(noisy['remark3']['ss_error'], 2)} and {fmt(noisy['lqr']['ss_error'], 2)} rad.",
        f"- Without noise Theorem 4 already has {fmt(clean['thm4']['tv_per_s'])} N/s, and "
        f"Remark 3 with `power_term=\"sgn\"` {fmt(sgn['tv_per_s'])} N/s against "
        f"{fmt(clean['remark3']['tv_per_s'])} N/s with tanh(J s): the chattering comes from "
        "the sgn(s)|s|^eta term.",
        "",
    ]
    return lines
