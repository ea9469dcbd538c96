"""The adaptation study of ``ftsmc compare``: where the adaptive gains of Eqs. (35)-(36) help.

The task (:data:`STAIRCASE_CASE`): the pendulum with its paper disturbance plus a staircase of
:data:`STEPS` steps of :data:`STEP_RAD_S2` rad/s^2, at a small switching gain ``kappa =``
:data:`KAPPA` so the disturbance exceeds what the fixed part of the law rejects. Rows:

* Remark 3 (Eqs. 34-36) over the (alpha, beta) grid :data:`RATES` (Eq. 35's rate alpha moves
  ``phi_hat``, Eq. 36's beta moves ``chi_hat``);
* the same law with adaptation frozen (alpha = beta = :data:`FROZEN`, so ``chi_hat`` and
  ``phi_hat`` keep their initial values) at fixed gains ``chi_hat(0)`` = :data:`FIXED_CHI`;
* Theorem 3 (Eqs. 17-18, ``chi_hat' = psi |s|``) over :data:`PSI`.

Every row is IAE e1 and the other scores of one run (:func:`ftsmc.reports.cases.scores`).
"""

from __future__ import annotations

from ftsmc.reports.cases import Case, run_case, scores

__all__ = ["FIXED_CHI", "KAPPA", "PSI", "RATES", "STAIRCASE_CASE", "adaptation_study"]

KAPPA = 1.0
STEP_RAD_S2 = 2.0
STEPS = (2.0, 4.0, 6.0, 8.0)
RATES = (0.001, 0.01, 0.1, 1.0, 10.0, 100.0)
FROZEN = 1e-12
#: Up to chi_max = 50, the projection's upper bound (chi_hat(0) <= chi_max).
FIXED_CHI = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 50.0)
PSI = (0.07, 0.7, 7.0, 70.0, 700.0)
_STAIRS = ", ".join(f'{{kind = "step", amplitude = {STEP_RAD_S2!r}, time_s = {t!r}}}'
                    for t in STEPS)
STAIRCASE_CASE = Case(
    "pendulum-staircase", "pendulum",
    overrides=(f'plant_options.disturbance=["paper-pendulum", {_STAIRS}]',),
    description=f"pendulum, paper disturbance + {len(STEPS)} steps of {STEP_RAD_S2:g} "
                f"rad/s^2 at {', '.join(f'{t:g}' for t in STEPS)} s, kappa = {KAPPA:g}")


def _row(law: str, sets: tuple[str, ...], duration_s: float, **labels) -> dict:
    run = run_case(STAIRCASE_CASE, law, (f"gains.kappa={KAPPA!r}", *sets), duration_s)
    s = scores(run)
    return {"law": law, **labels, "iae_e1": s["iae_e1"], "tv_per_s": s["tv_per_s"],
            "max_abs_u": s["max_abs_u"], "ss_error": s["ss_error"], "diverged": s["diverged"],
            "rerun": run.command}


def adaptation_study(duration_s: float = 12.0, rates: tuple[float, ...] = RATES,
                     fixed_chi: tuple[float, ...] = FIXED_CHI,
                     psi: tuple[float, ...] = PSI) -> dict:
    """Run the grid, the frozen rows and Theorem 3's rows; returns them and the verdicts.
    ``fixed_chi`` must hold 1.0 (the default chi_hat(0), the frozen reference) and ``rates``
    0.01 (the default alpha = beta)."""
    grid = [_row("remark3", (f"gains.alpha={a!r}", f"gains.beta={b!r}"), duration_s,
                 alpha=a, beta=b) for a in rates for b in rates]
    frozen = [_row("remark3", (f"gains.alpha={FROZEN!r}", f"gains.beta={FROZEN!r}",
                               f"gains.chi0={c!r}"), duration_s, chi0=c) for c in fixed_chi]
    thm3 = [_row("thm3", (f"gains.psi={p!r}",), duration_s, psi=p) for p in psi]
    return {"case": STAIRCASE_CASE.description, "duration_s": duration_s, "kappa": KAPPA,
            "frozen_rate": FROZEN, "grid": grid, "frozen": frozen, "thm3": thm3,
            "verdict": verdict(grid, frozen, thm3)}


def _ok(rows: list[dict]) -> list[dict]:
    return [r for r in rows if not r["diverged"] and r["iae_e1"] is not None]


def verdict(grid: list[dict], frozen: list[dict], thm3: list[dict]) -> dict:
    """The numbers the report's sentences quote: the frozen law at the default chi_hat(0) = 1,
    the best cell of the grid and its cut, the cells that help by more than 5 %, the best
    fixed gain and the best Theorem 3 row."""
    base = next(r for r in frozen if r["chi0"] == 1.0)
    cells = _ok(grid)
    best = min(cells, key=lambda r: r["iae_e1"])
    helps = [r for r in cells if r["iae_e1"] < 0.95 * base["iae_e1"]]
    default = next(r for r in grid if r["alpha"] == 0.01 and r["beta"] == 0.01)
    fixed = min(_ok(frozen), key=lambda r: r["iae_e1"])
    psi = min(_ok(thm3), key=lambda r: r["iae_e1"])
    lowest_beta = min((r["beta"] for r in helps), default=None)
    exactly = lowest_beta is not None and {(r["alpha"], r["beta"]) for r in helps} == {
        (r["alpha"], r["beta"]) for r in cells if r["beta"] >= lowest_beta}
    spread = max((max(col) - min(col)) / min(col) for col in (
        [r["iae_e1"] for r in cells if r["beta"] == b] for b in {r["beta"] for r in cells}))
    return {"frozen_iae": base["iae_e1"], "default_iae": default["iae_e1"],
            "best": {"alpha": best["alpha"], "beta": best["beta"], "iae_e1": best["iae_e1"]},
            "best_cut": 1.0 - best["iae_e1"] / base["iae_e1"],
            "helps": [[r["alpha"], r["beta"]] for r in helps], "cells": len(cells),
            "helps_from_beta": lowest_beta, "helps_exactly_from_beta": exactly,
            "alpha_spread": spread,
            "best_fixed": {"chi0": fixed["chi0"], "iae_e1": fixed["iae_e1"]},
            "best_thm3": {"psi": psi["psi"], "iae_e1": psi["iae_e1"]}}
