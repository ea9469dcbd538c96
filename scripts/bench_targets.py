"""The targets of one ``ftsmc bench --json`` run as a Markdown table (the README's).

    ftsmc bench --json > bench.json && python scripts/bench_targets.py bench.json

Every ``*targets`` block of the run: the figure, its target, the measured value and whether
it was met, so that the README quotes a run instead of numbers typed by hand.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def target_rows(bench: dict) -> list[tuple[str, float, float, bool]]:
    """``(block.figure, target, measured, met)`` of every target block, in the run's order."""
    rows = []
    for block, targets in bench.items():
        if not block.endswith("targets") or not isinstance(targets, dict):
            continue
        prefix = block.removesuffix("targets").rstrip("_") or "controller"
        for name, t in targets.items():
            rows.append((f"{prefix}.{name}", float(t["target"]), float(t["measured"]),
                         bool(t["met"])))
    return rows


def number(value: float) -> str:
    """Thousands separated above 1000, three significant digits below."""
    return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3g}"


def markdown(rows: list[tuple[str, float, float, bool]]) -> str:
    lines = ["| figure | target | measured | met |", "|---|---:|---:|---|"]
    for name, target, measured, met in rows:
        lines.append(f"| `{name}` | {number(target)} | {number(measured)} | "
                     f"{'yes' if met else 'no'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bench", type=Path, help="the JSON `ftsmc bench --json` printed")
    args = parser.parse_args(argv)
    print(markdown(target_rows(json.loads(args.bench.read_text()))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
