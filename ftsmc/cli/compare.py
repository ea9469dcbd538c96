"""``ftsmc compare``: every law on the same cases, gain-matched and tuned (see
:mod:`ftsmc.reports.compare`). Bad options exit with code 2 and one line naming them."""

from __future__ import annotations

from pathlib import Path

__all__ = ["register"]


def _compare(args) -> int:
    from ftsmc.reports.compare import CASES, LAWS, compare

    cases = tuple(args.cases.split(",")) if args.cases else tuple(CASES)
    laws = tuple(args.laws.split(",")) if args.laws else LAWS
    report = compare(Path(args.out), cases=cases, duration_s=args.duration,
                     tune=not args.no_tune, train_samples=args.train_samples,
                     held_out_samples=args.held_out_samples, tune_duration_s=args.tune_duration,
                     maxiter=args.maxiter, rounds=args.rounds, population=args.population,
                     laws=laws, adaptation=not args.no_adaptation,
                     progress=not args.no_progress)
    print(f"report: {report}")
    return 0


def _int_at_least(low: int):
    def parse(text: str) -> int:
        import argparse

        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"an integer >= {low}, got {v}")
        return v
    return parse


_positive_int = _int_at_least(1)


def register(subparsers) -> None:
    """Add ``ftsmc compare`` to the CLI."""
    p = subparsers.add_parser("compare", help="every law on the same cases, gain-matched and "
                              "tuned on one shared cost", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--cases", help="comma-separated case names (default: all; vdp-paper, "
                   "pendulum-paper, pendulum-mismatch, pendulum-noise, pendulum-step, rig)")
    p.add_argument("--duration", type=float, default=10.0, help="horizon [s] (default 10)")
    p.add_argument("--laws", help="comma-separated laws (default: all; remark3, thm4, thm3, "
                   "thm2, smc, ntsm, ntsm-sat, lqr; remark3 is the reference of the matching)")
    p.add_argument("--no-tune", action="store_true", help="matched settings only")
    p.add_argument("--no-adaptation", action="store_true", help="skip the (alpha, beta) study")
    p.add_argument("--train-samples", type=_positive_int, default=3,
                   help="tuning runs per evaluation (default 3)")
    p.add_argument("--held-out-samples", type=_positive_int, default=8,
                   help="held-out runs (default 8)")
    p.add_argument("--tune-duration", type=float, default=5.0,
                   help="horizon of the tuning runs [s] (default 5)")
    p.add_argument("--maxiter", type=_positive_int, default=6,
                   help="differential-evolution generations, the same for every law "
                   "(default 6)")
    p.add_argument("--population", type=_int_at_least(5), default=16,
                   help="differential-evolution population, the same for every law "
                   "(default 16)")
    p.add_argument("--rounds", type=_positive_int, default=3,
                   help="searches per law at most, the box widened 4x at a bound between "
                   "them (default 3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_compare)
