"""The score card of ``ftsmc evaluate``: ``scorecard.json``, ``scorecard.md`` and
``scorecard.html`` (the robustness curves as plots), every sentence generated from the runs of
:func:`ftsmc.experiment.evaluate.evaluate_controllers` (docs/evaluate.md)."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path
from typing import Any

from ftsmc.experiment.evaluate import evaluate_controllers
from ftsmc.experiment.fileio import jsonable

__all__ = ["markdown", "scorecard", "write_card"]


def scorecard(names: list[str], out: str | Path, **options: Any) -> dict[str, Any]:
    """Run the evaluation of ``names`` and write its card into ``out``; returns the card."""
    out = Path(out)
    card = evaluate_controllers(names, out, **options)
    write_card(card, out)
    return card


def write_card(card: dict, out: Path) -> list[Path]:
    """The three files of the card in ``out``."""
    paths = [out / "scorecard.json", out / "scorecard.md", out / "scorecard.html"]
    paths[0].write_text(json.dumps(jsonable(card), indent=2) + "\n")
    paths[1].write_text(markdown(card))
    paths[2].write_text(_html(card))
    return paths


def _level(x: float) -> str:
    """A factor level: integers in full (16777216, not 1.67772e+07)."""
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def _num(value: Any, fmt: str = ".4g") -> str:
    return "n/a" if value is None else format(value, fmt)


def markdown(card: dict) -> str:
    """The card as Markdown: settings, ranking, nominal metrics, robustness thresholds."""
    s = card["settings"]
    lines = [f"# Score card{' (quick)' if s['quick'] else ''}", "",
             f"Scenario `{s['scenario']}`, {s['duration_s']:g} s per run, seed {s['seed']}. "
             "A run succeeds when " + " and ".join(f"`{c}`" for c in s["success"]) + ".", "",
             "## Ranking", "",
             "By the Monte Carlo box success rate, then by the nominal IAE e1.", "",
             "| rank | controller | box success (95 % Wilson) | nominal success | swing-up [s] "
             "| IAE e1 | ISV | max abs u [N] | work [J] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for rank, label in enumerate(card["ranking"], 1):
        c = card["controllers"][label]
        n, b = c["nominal"], c["box"]
        lo, hi = b["success_ci95"]
        lines.append(
            f"| {rank} | {label}{' (user)' if c['user'] else ''} | {b['successes']}/{b['runs']}"
            f" = {b['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | "
            + ("error: " + n["error"] if "error" in n else
               f"{'yes' if n['success'] else 'no'} | {_num(n['swingup_time_s'])} | "
               f"{_num(n['iae_e1'])} | {_num(n['isv'])} | {_num(n['max_abs_u'])} | "
               f"{_num(n['work_j'])}") + " |")
    lines += ["", "## Robustness: the mildest level where success falls below 90 %", "",
              f"{s['repeats']} run(s) per level; one factor at a time, the others nominal. "
              "'held' means every level tried kept 90 % or more.", "",
              "| factor | levels | " + " | ".join(card["ranking"]) + " |",
              "|---|---|" + "---|" * len(card["ranking"])]
    for f in card["factors"]:
        levels = ", ".join(_level(x) for x in f["levels"]) + (f" {f['unit']}" if f["unit"]
                                                              else "")
        cells = [card["controllers"][c]["first_level_below_90"][f["name"]]
                 for c in card["ranking"]]
        lines.append(f"| {f['name']} (`{f['key']}`) | {levels} | "
                     + " | ".join("held" if x is None else _level(x) for x in cells) + " |")
    lines += ["", f"Box: {s['mc_samples']} Monte Carlo runs per controller over the "
              "parameters of `examples/sweeps/robustness.toml` (docs/evaluate.md).", ""]
    return "\n".join(lines)


def _plot_png(card: dict, factor: dict) -> str:
    """One factor's success-rate curves as a base64 PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.0))
    for label in card["ranking"]:
        curve = card["controllers"][label]["curves"][factor["name"]]
        ax.plot(range(len(curve)), [p["success_rate"] for p in curve], marker="o", label=label)
    ax.set_xticks(range(len(factor["levels"])), [_level(x) for x in factor["levels"]])
    ax.axhline(0.9, color="grey", lw=0.8, ls="--")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(f"{factor['name']}" + (f" [{factor['unit']}]" if factor["unit"] else ""))
    ax.set_ylabel("success rate")
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _html(card: dict) -> str:
    body = ["<h2>Robustness curves</h2>"]
    for f in card["factors"]:
        body.append(f'<figure><img alt="{html.escape(f["name"])}" src="data:image/png;base64,'
                    f'{_plot_png(card, f)}"><figcaption>{html.escape(f["name"])} '
                    f'(<code>{html.escape(f["key"])}</code>)</figcaption></figure>')
    text = html.escape(markdown(card))
    return ("<!doctype html><html><head><meta charset='utf-8'><title>Score card</title></head>"
            f"<body><pre>{text}</pre>{''.join(body)}</body></html>\n")
