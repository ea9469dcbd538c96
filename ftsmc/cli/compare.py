"""``ftsmc compare``: every law on the same cases, gain-matched and tuned (see
:mod:`ftsmc.reports.compare`). Bad options exit with code 2 and one line naming them."""

from __future__ import annotations

from pathlib import Path

__all__ = ["register"]


def _compare(args) -> int:
    from ftsmc.reports.compare import CASES, compare

    cases = tuple(args.cases.split(",")) if args.cases else tuple(CASES)
    report = compare(Path(args.out), cases=cases, duration_s=args.duration,
                     tune=not args.no_tune, train_samples=args.train_samples,
                     held_out_samples=args.held_out_samples, tune_duration_s=args.tune_duration,
                     maxiter=args.maxiter, popsize=args.popsize, progress=not args.no_progress)
    print(f"report: {report}")
    return 0


def _positive_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {v}")
    return v


def register(subparsers) -> None:
    """Add ``ftsmc compare`` to the CLI."""
    p = subparsers.add_parser("compare", help="every law on the same cases, gain-matched and "
                              "tuned on one shared cost", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--cases", help="comma-separated case names (default: all; vdp-paper, "
                   "pendulum-paper, pendulum-mismatch, pendulum-noise, pendulum-step, rig)")
    p.add_argument("--duration", type=float, default=10.0, help="horizon [s] (default 10)")
    p.add_argument("--no-tune", action="store_true", help="matched gains only")
    p.add_argument("--train-samples", type=_positive_int, default=2,
                   help="tuning runs per evaluation (default 2)")
    p.add_argument("--held-out-samples", type=_positive_int, default=6,
                   help="held-out runs (default 6)")
    p.add_argument("--tune-duration", type=float, default=5.0,
                   help="horizon of the tuning runs [s] (default 5)")
    p.add_argument("--maxiter", type=_positive_int, default=2,
                   help="differential-evolution generations (default 2)")
    p.add_argument("--popsize", type=_positive_int, default=3,
                   help="differential-evolution population factor (default 3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_compare)
