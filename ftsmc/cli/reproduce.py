"""``ftsmc reproduce``: regenerate the paper's tables and figures
(see :mod:`ftsmc.reports.reproduce`)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["register"]


def _reproduce(args) -> int:
    from ftsmc.reports.reproduce import reproduce

    report = reproduce(Path(args.out), duration_s=args.duration, progress=not args.no_progress)
    print(f"report: {report}")
    return 0


def register(sub) -> None:
    """Add ``ftsmc reproduce`` to the parser."""
    rep = sub.add_parser("reproduce", help="regenerate Tables 1-2 and Figs. 2-7, 9-14")
    rep.add_argument("--out", required=True, help="output folder")
    rep.add_argument("--duration", type=float, default=20.0, help="horizon [s] (default 20)")
    rep.add_argument("--no-progress", action="store_true")
    rep.set_defaults(func=_reproduce)
