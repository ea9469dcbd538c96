"""Sweep results as tables: success of a row, ``results.csv`` / ``results.parquet``, the
per-controller summary (success rate with its Wilson interval, median and p95 of each metric)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc.experiment.fileio import jsonable
from ftsmc.experiment.sweep.plan import parameter_columns
from ftsmc.experiment.sweep.spec import SweepSpec, toml_value
from ftsmc.io.output_paths import atomic_output, write_text_atomic

#: Columns every row starts with, then the parameters, the metrics and these last ones.
HEAD = ("run_id", "sample", "controller", "seed", "engine", "success", "error")
TAIL = ("overrides", "command")


def evaluate_success(spec: SweepSpec, row: dict) -> bool:
    """All of the spec's success conditions hold (a run with an error never succeeds)."""
    if row.get("error"):
        return False
    return all(c.holds(row) for c in spec.success)


def _columns(spec: SweepSpec, rows: Sequence[dict]) -> list[str]:
    params = parameter_columns(spec)
    seen = set(HEAD) | set(params) | set(TAIL)
    metrics = []
    for row in rows:
        for k in row:
            if k not in seen:
                seen.add(k)
                metrics.append(k)
    return [*HEAD, *params, *metrics, *TAIL]


def _cell(v) -> str:
    kind = type(v)  # exact types first: a 400-run table has some 30,000 cells
    if kind is float and math.isfinite(v):
        return repr(v)  # what toml_value writes for a finite float
    if kind is str:
        return v
    if kind is int:
        return str(v)
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return toml_value(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v) if isinstance(v, list) else toml_value(v)
    return str(v)


def write_table(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> None:
    """CSV, one row per run; floats as ``repr`` (they read back exactly), inf/nan as TOML.
    Written whole through a temporary file (never through a link planted at ``path``)."""
    import csv
    import io

    fh = io.StringIO(newline="")
    writer = csv.writer(fh)
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    write_text_atomic(path, fh.getvalue(), Path(path).name)


def read_table(path: Path) -> list[dict[str, str]]:
    """``results.csv`` back as dicts of strings (see :func:`column` for numbers)."""
    import csv

    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def column(rows: Sequence[dict], name: str) -> np.ndarray:
    """A numeric column of a table read by :func:`read_table` (empty cells -> nan)."""
    out = []
    for row in rows:
        v = row.get(name, "")
        try:
            out.append(float(v) if v != "" else math.nan)
        except ValueError:
            out.append(math.nan)
    return np.array(out, dtype=float)


def numeric_metrics(rows: Sequence[dict], columns: Sequence[str], spec: SweepSpec) -> list[str]:
    """Metric columns that hold numbers (not parameters, ids or text)."""
    skip = set(HEAD) | set(TAIL) | set(parameter_columns(spec))
    out = []
    for c in columns:
        if c in skip:
            continue
        values = [r.get(c) for r in rows if r.get(c) not in (None, "")]
        if values and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                          for v in values):
            out.append(c)
    return out


def summarise_rows(spec: SweepSpec, rows: Sequence[dict], columns: Sequence[str]
                   ) -> dict[str, Any]:
    """Per controller: runs, successes, success rate and its 95 % Wilson interval
    (``success_ci95``, :func:`wilson_interval`), errors, and for every numeric metric
    ``median = np.nanmedian`` and ``p95 = np.nanpercentile(.., 95, method="higher")`` over its
    rows (inf kept,
    nan -- a metric a run did not produce -- left out), with ``n`` the finite-or-inf count.
    ``method="higher"`` makes p95 a value some run had, never an interpolation between a finite
    value and inf (or two infs, which would give nan)."""
    metrics = numeric_metrics(rows, columns, spec)
    out: dict[str, Any] = {"spec": spec.name, "scenario": spec.scenario, "runs": len(rows),
                           "controllers": {}}
    for label, _ in spec.controllers:
        mine = [r for r in rows if r["controller"] == label]
        if not mine:
            continue
        ok = sum(bool(r["success"]) for r in mine)
        block: dict[str, Any] = {"runs": len(mine), "successes": ok,
                                 "success_rate": ok / len(mine),
                                 "success_ci95": list(wilson_interval(ok, len(mine))),
                                 "errors": sum(bool(r.get("error")) for r in mine),
                                 "metrics": {}}
        for m in metrics:
            values = np.array([_num(r.get(m)) for r in mine], dtype=float)
            present = ~np.isnan(values)
            if not present.any():
                continue
            with np.errstate(invalid="ignore"):
                block["metrics"][m] = {"median": float(np.nanmedian(values)),
                                       "p95": float(np.nanpercentile(values, 95,
                                                                     method="higher")),
                                       "n": int(present.sum())}
        out["controllers"][label] = block
    return out


def wilson_interval(successes: int, runs: int, z: float = 1.959963984540054
                    ) -> tuple[float, float]:
    """Wilson score interval of a success probability from ``successes`` of ``runs``
    (``z = 1.96``: 95 %). Unlike the normal approximation it stays inside [0, 1] and is not
    empty at 0 or ``runs`` successes (e.g. 400 of 400 gives [0.9905, 1])."""
    if runs <= 0:
        return (0.0, 1.0)
    p = successes / runs
    z2 = z * z
    centre = (p + z2 / (2 * runs)) / (1 + z2 / runs)
    half = z / (1 + z2 / runs) * math.sqrt(p * (1 - p) / runs + z2 / (4 * runs * runs))
    # At 0 or all successes the bound is exactly 0 or 1 (the formula gives it to an ulp).
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == runs else min(1.0, centre + half)
    return (lo, hi)


def _num(v) -> float:
    if v is None or v == "" or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def format_summary(summary: dict) -> str:
    """The summary as a text table (success rate, then median/p95 of the main metrics)."""
    lines = [f"sweep {summary['spec']} on {summary['scenario']}: {summary['runs']} runs"]
    for label, block in summary["controllers"].items():
        lo, hi = block.get("success_ci95", (math.nan, math.nan))
        lines.append(f"  {label}: success {block['successes']}/{block['runs']} "
                     f"({100 * block['success_rate']:.1f} %, 95 % CI {100 * lo:.1f}-"
                     f"{100 * hi:.1f} %), errors {block['errors']}")
        for m, st in block["metrics"].items():
            if m in MAIN_METRICS:
                lines.append(f"    {m:<28} median {st['median']:<12.6g} p95 {st['p95']:.6g}")
    return "\n".join(lines)


MAIN_METRICS = ("iae_e1", "itae_e1", "isv", "max_abs_u", "chattering_tv_per_s",
                 "swingup_time_s", "settling_time", "max_abs_x_m", "rail_margin_m")


def write_summary(out: Path, summary: dict) -> None:
    import csv
    import io

    write_text_atomic(out / "summary.json", json.dumps(jsonable(summary), indent=2) + "\n",
                      "summary.json")
    fh = io.StringIO(newline="")
    w = csv.writer(fh)
    w.writerow(["controller", "runs", "success_rate", "metric", "median", "p95", "n"])
    for label, block in summary["controllers"].items():
        for m, st in block["metrics"].items():
            w.writerow([label, block["runs"], toml_value(block["success_rate"]), m,
                        toml_value(st["median"]), toml_value(st["p95"]), st["n"]])
    write_text_atomic(out / "summary.csv", fh.getvalue(), "summary.csv")


def _has_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def _write_parquet(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> None:
    """The table as Parquet (numbers typed, everything else as text)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        if all(isinstance(v, bool) for v in values if v is not None):
            data[c] = pa.array(values, type=pa.bool_())
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values
                 if v is not None) and any(v is not None for v in values):
            data[c] = pa.array([math.nan if v is None else float(v) for v in values],
                               type=pa.float64())
        else:
            data[c] = pa.array([_cell(v) for v in values], type=pa.string())
    with atomic_output(path, "results.parquet") as f:  # whole, never through a link
        pq.write_table(pa.table(data), f)
