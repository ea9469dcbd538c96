"""The Gymnasium and hardware score cards of ``ftsmc evaluate --backend gym|hardware``:
``gym_card.json``/``gym_card.md`` and ``hardware_card.json``/``hardware_card.md``, every
sentence generated from the card's episodes or runs (docs/evaluate.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ftsmc.experiment.fileio import jsonable

__all__ = ["gym_markdown", "hardware_markdown", "write_backend_card"]


def _num(value: Any, fmt: str = ".4g") -> str:
    return "n/a" if value is None else format(value, fmt)


def _rate(block: dict, runs: int) -> str:
    lo, hi = block["success_ci95"]
    return f"{block['successes']}/{runs} = {block['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]"


def gym_markdown(card: dict) -> str:
    """The Gymnasium card: ranked by mean episode return."""
    n = card["episodes"]
    task = (", each drawn from the robustness box (less the measurement delay)" if card["box"]
            else ", the nominal task")
    lines = ["# Score card (Gymnasium)", "",
             f"`{card['gym_id']}`: one action per {card['period_s'] * 1e3:g} ms, force limit "
             f"{card['force_limit_n']:g} N, {n} episodes (seeds {card['seed']} to "
             f"{card['seed'] + n - 1}){task}. Every controller acts through `env.step` at that "
             "rate; "
             "the return is the env's own reward summed over the episode. An episode succeeds "
             "when it is not terminated and the pole is upright (|theta| < 0.05 rad) over its "
             "last second.", "",
             "| rank | controller | mean return | std | success (95 % Wilson) | median swing-up "
             "[s] |", "|---|---|---|---|---|---|"]
    for i, label in enumerate(card["ranking"], 1):
        b = card["controllers"][label]
        lines.append(f"| {i} | {label} | {b['return_mean']:.1f} | {b['return_std']:.1f} | "
                     f"{_rate(b, n)} | {_num(b['median_swingup_time_s'])} |")
    return "\n".join(lines) + "\n"


def hardware_markdown(card: dict) -> str:
    """The hardware card: ranked by success rate, then median IAE e1; stopped runs named."""
    n = card["runs"]
    lines = ["# Score card (hardware)", "",
             f"{n} armed run(s) of {card['duration_s']:g} s per controller on `{card['port']}`"
             + (f" (calibration `{card['calibration']}`)" if card["calibration"] else "")
             + ". A run succeeds when " + " and ".join(f"`{c}`" for c in card["success"])
             + "; a run the rig stopped early fails.", "",
             "| rank | controller | success (95 % Wilson) | swing-up [s] | IAE e1 | max abs u "
             "[N] | rail margin [m] | jitter p99 [us] | late cycles |",
             "|---|---|---|---|---|---|---|---|---|"]
    for i, label in enumerate(card["ranking"], 1):
        b = card["controllers"][label]
        m = b["median"]
        lines.append(f"| {i} | {label} | {_rate(b, n)} | {_num(m['swingup_time_s'])} | "
                     f"{_num(m['iae_e1'])} | {_num(m['max_abs_u'])} | "
                     f"{_num(m['rail_margin_m'])} | {_num(m['hw_jitter_p99_us'])} | "
                     f"{_num(m['hw_late_cycles'])} |")
    lines += ["", "Medians over the runs with the metric."]
    stops = [(label, i, r["stopped"]) for label, b in card["controllers"].items()
             for i, r in enumerate(b["runs"]) if r["stopped"]]
    for label, i, reason in stops:
        lines.append(f"- {label} run {i} stopped: {reason}")
    return "\n".join(lines) + "\n"


def write_backend_card(card: dict, out: Path) -> list[Path]:
    """``<kind>_card.json`` and ``<kind>_card.md`` in ``out`` (kind: gym or hardware)."""
    kind = "hardware" if card.get("backend") == "hardware" else "gym"
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{kind}_card.json", out / f"{kind}_card.md"]
    paths[0].write_text(json.dumps(jsonable(card), indent=2) + "\n")
    paths[1].write_text(hardware_markdown(card) if kind == "hardware" else gym_markdown(card))
    return paths
