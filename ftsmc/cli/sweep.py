"""``ftsmc sweep SPEC.toml``: the subcommand's arguments and its one-screen report (the
library behind it is :func:`ftsmc.experiment.sweep.run_sweep`).

Exit codes: 0 done, 2 a bad spec or flag (one line naming the key), 1 a run stopped on the
way; see :mod:`ftsmc.cli.main`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ftsmc.cli.extras import require_extra
from ftsmc.errors import EXIT_OK, EXIT_RUN_STOPPED
from ftsmc.experiment.executors import EXECUTORS

__all__ = ["add_executor_arguments", "check_executor_extra", "register"]


def add_executor_arguments(parser, chosen: bool = False) -> None:
    """``--executor``, ``--workers``, ``--address`` (shared by sweep, evaluate and tune).
    ``chosen``: without ``--executor`` the sweep picks one for its size (``None``)."""
    parser.add_argument("--executor", choices=EXECUTORS, default=None if chosen else "process",
                        help="where runs go (default: the fastest for the sweep's size on this "
                        "machine, docs/sweeps.md)" if chosen else
                        "where runs go (default: a local process pool)")
    parser.add_argument("--workers", type=int, help="worker processes / local Ray CPUs "
                        "(default: one per CPU)")
    parser.add_argument("--address", help="Ray cluster address (with --executor ray), e.g. "
                        "auto or ray://host:10001")


def check_executor_extra(args) -> None:
    """``--executor ray`` needs the distributed extra: say so before anything runs."""
    if args.executor == "ray":
        require_extra("--executor ray", "distributed")


def register(subparsers) -> None:
    """Add ``ftsmc sweep`` to the CLI (listed in ``SUBCOMMANDS`` of :mod:`ftsmc.cli.main`)."""
    p = subparsers.add_parser("sweep", help="Monte Carlo / grid study of a scenario from a spec",
                              description="Monte Carlo and grid studies of any scenario.")
    p.add_argument("spec", help="sweep spec (TOML), see docs/sweeps.md")
    p.add_argument("--out", help="output folder (default sweeps/<spec name>); a sweep resumes "
                   "there")
    add_executor_arguments(p, chosen=True)
    p.add_argument("--fresh", action="store_true", help="discard finished runs in --out")
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_sweep_command)


def _sweep_command(args) -> int:
    from ftsmc.experiment.sweep import batch_form_notes, format_summary, load_spec, run_sweep

    check_executor_extra(args)
    spec = load_spec(args.spec)
    for note in batch_form_notes(spec):
        print(note)
    out = Path(args.out or f"sweeps/{spec.name}")
    t0 = time.perf_counter()
    result = run_sweep(spec, out, executor=args.executor, workers=args.workers,
                       address=args.address, progress=not args.no_progress, fresh=args.fresh,
                       plots=not args.no_plots)
    print(format_summary(result.summary))
    if args.executor is None:
        print(f"executor: {result.executor} (chosen: {result.executor_reason})")
    if result.tasks:
        print(f"tasks: {result.tasks} of at most {result.task_runs} runs (batch_size "
              f"{spec.batch_size})")
    print(f"ran {result.executed} runs, skipped {result.skipped} already done, "
          f"{time.perf_counter() - t0:.1f} s")
    print(f"results: {out / 'results.csv'}")
    print(f"summary: {out / 'summary.csv'}")
    for p in result.plots:
        print(f"plot:    {p}")
    failed = [r for r in result.rows if r.get("error")]
    if result.rows and len(failed) == len(result.rows):
        # Nothing was measured: a script must not read this as a finished study.
        print(f"ftsmc: every run of the sweep failed ({len(failed)} runs); the first: "
              f"{' '.join(str(failed[0]['error']).split())}", file=sys.stderr)
        return EXIT_RUN_STOPPED
    return EXIT_OK
