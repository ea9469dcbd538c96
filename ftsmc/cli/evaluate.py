"""``ftsmc evaluate CONTROLLER... --out DIR``: the score card of any controller against the
built-ins (nominal metrics, one-factor robustness curves, the Monte Carlo box).

The library behind it is :func:`ftsmc.reports.scorecard.scorecard`; docs/evaluate.md explains
every criterion. Exit codes: 0 done, 2 a bad controller or flag; see :mod:`ftsmc.cli.main`.
"""

from __future__ import annotations

from pathlib import Path

from ftsmc.cli.sweep import add_executor_arguments, check_executor_extra

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``ftsmc evaluate`` to the CLI (listed in ``SUBCOMMANDS`` of :mod:`ftsmc.cli.main`)."""
    p = subparsers.add_parser("evaluate", help="score card of controllers against the "
                              "built-ins", description=__doc__.splitlines()[0])
    p.add_argument("controllers", nargs="+", metavar="CONTROLLER",
                   help="a built-in (remark3, thm4, lqr, smc, ntsm, pd) or your class, "
                   "package.module:Class or path/to/file.py:Class")
    p.add_argument("--out", required=True, help="output folder of the card")
    p.add_argument("--quick", action="store_true", help="a small card: 3 levels per factor, "
                   "1 run per level, 8 box runs, Remark 3 and LQR only (smoke tests, CI)")
    p.add_argument("--scenario", default="swingup", help="the task (default swingup)")
    p.add_argument("--seed", type=int, default=0, help="seed of the runs (default 0)")
    add_executor_arguments(p)
    p.set_defaults(func=_evaluate_command)


def _evaluate_command(args) -> int:
    from ftsmc.reports.scorecard import markdown, scorecard

    check_executor_extra(args)
    out = Path(args.out)
    card = scorecard(args.controllers, out, quick=args.quick, scenario=args.scenario,
                     executor=args.executor, workers=args.workers, seed=args.seed)
    print(markdown(card))
    print(f"card: {out / 'scorecard.md'}, {out / 'scorecard.json'}, {out / 'scorecard.html'}")
    return 0
