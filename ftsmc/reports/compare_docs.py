"""The comparison's figures in the project's documents, generated from one ``compare.json``.

Each document holds a block between ``<!-- compare:NAME begin -->`` and
``<!-- compare:NAME end -->`` lines; :func:`blocks` renders every block from the data and
:func:`update` writes them in place (``scripts/compare_docs.py``). The data the documents quote
is kept as ``docs/compare/compare.json`` (the run's ``compare.json`` without the per-row rerun
commands), so a test renders the blocks again and checks each document holds them verbatim.
"""

from __future__ import annotations

from pathlib import Path

from ftsmc.reports import compare_report as report
from ftsmc.reports import doc_blocks
from ftsmc.reports.checks_report import fmt
from ftsmc.reports.compare import SETTINGS

__all__ = ["DATA", "DOCUMENTS", "blocks", "held", "slim", "update"]

#: block name -> the document (relative to the repository root) that holds it.
DOCUMENTS = {"readme": "README.md", "compare": "docs/compare.md",
             "reproduction": "docs/reproduction.md", "adaptation": "docs/paper-notes.md",
             "baselines": "docs/paper-notes.md"}
DATA = "docs/compare/compare.json"


#: The row fields the documents quote (the run's compare.json has every score and the rerun
#: command of each row).
ROW_FIELDS = ("case", "law", "setting", "switching_gain", "iae_e1", "tv_per_s", "ss_error",
              "max_abs_u", "rate_per_s", "diverged")


def slim(data: dict) -> dict:
    """``data`` with only the row fields the documents quote and no rerun commands, so the
    copy in docs/ stays small."""
    out = dict(data)
    out["rows"] = [{k: r[k] for k in ROW_FIELDS} for r in data["rows"]]
    if data.get("adaptation"):
        study = dict(data["adaptation"])
        for key in ("grid", "frozen", "thm3"):
            study[key] = [{k: v for k, v in r.items() if k != "rerun"} for r in study[key]]
        out["adaptation"] = study
    return out


def _pendulum_table(data: dict) -> list[str]:
    rows = [r for r in data["rows"] if r["case"] == "pendulum-paper"]
    lines = ["| law | setting | IAE e1 | TV of u [N/s] | ss error [rad] | max abs u [N] | "
             "rate 1/t63 [1/s] |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['law']} | {r['setting']} | {fmt(r['iae_e1'], 3)} | "
                     f"{fmt(r['tv_per_s'], 3)} | {fmt(r['ss_error'], 2)} | "
                     f"{fmt(r['max_abs_u'], 3)} | {fmt(r['rate_per_s'], 3)} |")
    return lines


def _compare_block(data: dict) -> list[str]:
    budget = data["budget"]
    lines = [f"`ftsmc compare --out DIR`: {len(data['laws'])} laws, "
             f"{budget['evaluations_per_search']} evaluations of {budget['train_samples']} runs "
             f"per search, at most {budget['rounds']} searches per law; "
             f"{data['wall_s'] / 60:.0f} min on this machine, {budget['tuning_wall_s'] / 60:.0f} "
             f"of them tuning. Pendulum, paper disturbance, {data['duration_s']:g} s:", "",
             *_pendulum_table(data), ""]
    lines += ["Tuned gains (a value on a bound of its last box is marked):", "",
              *report.tuning_table(data["tuned"]), "",
              *([report.limited_sentence(data), "", *report.tuning_table(
                  data["tuned_limited"]), ""] if data.get("tuned_limited") else []),
              f"The tuned gains on the {budget['held_out_samples']} held-out draws:", "",
              *report.held_out_table(data["tuned"]), "", *report.matching_tables(data),
              *[f"- {c}" for c in report.claims(data)]]
    study = data.get("adaptation")
    if study:
        lines += ["", *report.adaptation_tables(study)]
    return lines


def blocks(data: dict) -> dict[str, str]:
    """Every block's markdown, from ``data`` (a ``compare.json``)."""
    claims = report.claims(data)
    bound = next(c for c in claims if c.startswith("Tuned optima"))
    study = data.get("adaptation")
    adaptation = report.adaptation_claims(study) if study else []
    settings = [c for c in claims if c.split(":")[0] in SETTINGS]
    return {
        "readme": "\n".join(f"- {c}" for c in [*settings, bound]),
        "compare": "\n".join(_compare_block(data)),
        "reproduction": "\n".join(f"- {c}" for c in claims),
        "adaptation": " ".join(adaptation),
        "baselines": "Per setting of `ftsmc compare`: " + " ".join(settings),
    }


def held(text: str, name: str) -> str | None:
    """The block ``compare:name`` as ``text`` holds it (``None`` if it has none)."""
    return doc_blocks.held(text, f"compare:{name}")


def update(root: Path, data: dict) -> list[str]:
    """Rewrite every block of every document under ``root``; returns the documents changed."""
    return [DOCUMENTS[name] for name, text in blocks(data).items()
            if doc_blocks.replace_block(root / DOCUMENTS[name], f"compare:{name}", text)]
