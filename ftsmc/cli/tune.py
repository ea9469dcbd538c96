"""``ftsmc tune SPEC.toml``: search FTSMC gains for a weighted objective over a robustness set.

The subcommand's arguments and its report; the library behind it is
:func:`ftsmc.experiment.tune.tune` (the spec's keys are documented there and in
``docs/sweeps.md``). Exit codes: 0 done, 2 a bad spec or flag (one line naming the key), 1 a
run stopped on the way; see :mod:`ftsmc.cli.main`.
"""

from __future__ import annotations

from pathlib import Path

from ftsmc.cli.sweep import add_executor_arguments, check_executor_extra

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``ftsmc tune`` to the CLI (listed in ``SUBCOMMANDS`` of :mod:`ftsmc.cli.main`)."""
    p = subparsers.add_parser("tune", help="search FTSMC gains over a robustness set",
                              description=__doc__.splitlines()[0])
    p.add_argument("spec", help="tuning spec (TOML), see docs/sweeps.md")
    p.add_argument("--out", help="output folder (default tunes/<spec name>)")
    add_executor_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_tune_command)


def _tune_command(args) -> int:
    from ftsmc.experiment.tune import load_tune_spec, tune

    check_executor_extra(args)
    spec = load_tune_spec(args.spec)
    out = Path(args.out or f"tunes/{spec.name}")
    result = tune(spec, out, executor=args.executor, workers=args.workers, address=args.address,
                  progress=not args.no_progress)
    print(result.report.read_text())
    print(f"tuned scenario: {result.scenario_file}")
    return 0
