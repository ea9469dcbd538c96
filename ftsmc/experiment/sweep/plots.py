"""Sweep plots: metric distributions, success rate over each parameter, and the success map
on the two parameters that best separate success from failure."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ftsmc.experiment.sweep.spec import SweepSpec
from ftsmc.experiment.sweep.tables import MAIN_METRICS, _num, numeric_metrics
from ftsmc.io.output_paths import atomic_output


def plot_results(out: Path, spec: SweepSpec, rows: Sequence[dict], columns: Sequence[str]
                 ) -> list[Path]:
    """``distributions.png`` (histograms of the main metrics per controller), ``success.png``
    (success rate over each varied numeric parameter, per controller, each panel titled with
    the parameter's separation score) and, with two or more numeric parameters,
    ``success_map.png``: runs scattered on the two parameters that best separate success from
    failure (:func:`separating_parameters`), coloured by success."""
    import matplotlib

    matplotlib.use("Agg")
    paths = []
    labels = [c for c, _ in spec.controllers]
    metrics = list(spec.plots) or [m for m in MAIN_METRICS
                                   if m in numeric_metrics(rows, columns, spec)]
    if metrics:
        paths.append(_distributions(out, spec, rows, labels, metrics[:6]))
    numeric = numeric_parameters(spec, rows)
    if numeric:
        scores = dict(separating_parameters(rows, numeric))
        paths.append(_success_rates(out, spec, rows, labels, numeric, scores))
    if len(numeric) >= 2:
        ranked = [k for k, _ in separating_parameters(rows, numeric)]
        paths.append(_success_map(out, rows, labels, ranked[0], ranked[1]))
    return paths


def numeric_parameters(spec: SweepSpec, rows: Sequence[dict]) -> list[str]:
    """The varied parameter columns that hold a number in every row (disturbance families
    contribute their amplitude)."""
    keys = [p.key for p in spec.parameters if p.kind != "same_as"]
    keys += [f"{p.key}.amplitude" for p in spec.parameters if p.kind == "family"]
    return [k for k in keys if all(isinstance(r.get(k), (int, float))
                                   and not isinstance(r.get(k), bool) for r in rows)]


def separating_parameters(rows: Sequence[dict], keys: Sequence[str]
                          ) -> list[tuple[str, float]]:
    """``(key, score)`` for each numeric parameter, best separator first.

    The score is ``|2 AUC - 1|`` in [0, 1], with AUC the probability that a failed run's value
    exceeds a successful run's (the Mann-Whitney statistic, ties counted half): 0 when the
    parameter says nothing about failure, 1 when a threshold on it splits failures from
    successes exactly. With no failures (or no successes) every score is 0 and the spec's
    order is kept.
    """
    from scipy.stats import rankdata

    ok = np.array([bool(r["success"]) for r in rows])
    n_ok, n_bad = int(ok.sum()), int((~ok).sum())
    scores = []
    for key in keys:
        if n_ok == 0 or n_bad == 0:
            scores.append((key, 0.0))
            continue
        ranks = rankdata(np.array([float(r[key]) for r in rows]))
        auc = (ranks[~ok].sum() - n_bad * (n_bad + 1) / 2.0) / (n_bad * n_ok)
        scores.append((key, float(abs(2.0 * auc - 1.0))))
    return sorted(scores, key=lambda kv: -kv[1])  # stable: ties keep the spec's order


def _distributions(out: Path, spec: SweepSpec, rows, labels, metrics) -> Path:
    import matplotlib.pyplot as plt

    ncols = min(3, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
    for ax, m in zip(axes.flat, metrics, strict=False):
        for label in labels:
            v = np.array([_num(r.get(m)) for r in rows if r["controller"] == label])
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=min(30, max(5, v.size // 3)), alpha=0.5, label=label)
        ax.set_title(m, fontsize=9)
        ax.set_ylabel("runs")
    return _finish_grid(fig, axes, len(metrics),
                        f"{spec.name}: metric distributions (finite values)",
                        out / "distributions.png")


def _success_rates(out: Path, spec: SweepSpec, rows, labels, numeric, scores) -> Path:
    import matplotlib.pyplot as plt

    ncols = min(3, len(numeric))
    nrows = math.ceil(len(numeric) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.0 * nrows), squeeze=False)
    for ax, key in zip(axes.flat, numeric, strict=False):
        for label in labels:
            mine = [r for r in rows if r["controller"] == label]
            x = np.array([float(r[key]) for r in mine])
            ok = np.array([bool(r["success"]) for r in mine], dtype=float)
            centres, rates = _binned_rate(x, ok)
            ax.plot(centres, rates, marker="o", label=label)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(key, fontsize=8)
        ax.set_ylabel("success rate")
        ax.set_title(f"separation {scores[key]:.2f}", fontsize=8)
    return _finish_grid(fig, axes, len(numeric),
                        f"{spec.name}: success over the parameter space", out / "success.png")


def _success_map(out: Path, rows, labels, kx: str, ky: str) -> Path:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(labels), figsize=(4.2 * len(labels), 3.6), squeeze=False)
    for ax, label in zip(axes.flat, labels, strict=True):
        mine = [r for r in rows if r["controller"] == label]
        ok = np.array([bool(r["success"]) for r in mine])
        x = np.array([float(r[kx]) for r in mine])
        y = np.array([float(r[ky]) for r in mine])
        ax.scatter(x[ok], y[ok], s=14, c="tab:green", label="success")
        ax.scatter(x[~ok], y[~ok], s=14, c="tab:red", marker="x", label="failure")
        ax.set_xlabel(kx, fontsize=8)
        ax.set_ylabel(ky, fontsize=8)
        ax.set_title(f"{label}: {int(ok.sum())}/{len(ok)} succeed", fontsize=9)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("success map on the parameters that best separate failures", fontsize=10)
    fig.tight_layout()
    path = out / "success_map.png"
    with atomic_output(path, "plot") as f:  # whole or not at all, never through a link
        fig.savefig(f, dpi=110, format="png")
    plt.close(fig)
    return path


def _finish_grid(fig, axes, used: int, title: str, path: Path) -> Path:
    """Hide the unused panels of a figure grid, add the legend and title, save and close it."""
    import matplotlib.pyplot as plt

    for ax in list(axes.flat)[used:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_output(path, "plot") as f:  # whole or not at all, never through a link
        fig.savefig(f, dpi=110, format="png")
    plt.close(fig)
    return path


def _binned_rate(x: np.ndarray, ok: np.ndarray, bins: int = 8):
    values = np.unique(x)
    if values.size <= bins:
        return values, np.array([ok[x == v].mean() for v in values])
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    edges = np.unique(edges)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres, rates = [], []
    for j in range(len(edges) - 1):
        sel = idx == j
        if sel.any():
            centres.append(float(x[sel].mean()))
            rates.append(float(ok[sel].mean()))
    return np.array(centres), np.array(rates)
