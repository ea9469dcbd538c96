"""The figures of ``ftsmc compare``: per gain setting, grouped bars of every law on every case."""

from __future__ import annotations

from pathlib import Path

__all__ = ["figures"]

_METRICS = (("iae_e1", "IAE e1"), ("tv_per_s", "total variation of u [u/s]"),
            ("ss_error", "steady-state error"), ("max_abs_u", "max abs u"))


def figures(out: Path, rows: list[dict]) -> list[tuple[str, str]]:
    """Write ``compare_<setting>.png`` per setting; returns ``(file, caption)`` pairs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for setting in dict.fromkeys(r["setting"] for r in rows):
        sub = [r for r in rows if r["setting"] == setting]
        fig = _figure(plt, sub, setting)
        name = f"compare_{setting.replace(' ', '_')}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append((name, f"Every law on every case, {setting}"))
    return written


def _figure(plt, sub: list[dict], setting: str):
    import numpy as np

    cases = list(dict.fromkeys(r["case"] for r in sub))
    laws = list(dict.fromkeys(r["law"] for r in sub))
    fig, axes = plt.subplots(len(_METRICS), 1, figsize=(9, 2.4 * len(_METRICS)), sharex=True)
    width = 0.8 / len(laws)
    for ax, (key, label) in zip(axes, _METRICS, strict=True):
        for i, law in enumerate(laws):
            vals = []
            for c in cases:
                r = next((r for r in sub if r["case"] == c and r["law"] == law), None)
                v = None if r is None else r[key]
                vals.append(np.nan if v is None or r["diverged"] else max(float(v), 1e-9))
            ax.bar(np.arange(len(cases)) + i * width, vals, width, label=law)
        ax.set_yscale("log")
        ax.set_ylabel(label, fontsize=8)
    axes[0].legend(fontsize=6, ncol=4)
    axes[-1].set_xticks(np.arange(len(cases)) + 0.4 - width / 2, cases, fontsize=7,
                        rotation=15)
    fig.suptitle(f"{setting} (missing bar: diverged or not defined)", fontsize=9)
    fig.tight_layout()
    return fig
