"""``ftsmc bench``: controller step time and closed-loop throughput (see :mod:`ftsmc.bench`)."""

from __future__ import annotations

import json

__all__ = ["register"]


def _bench(args) -> int:
    from ftsmc.bench.suite import format_bench, run_bench
    from ftsmc.experiment.fileio import jsonable

    results = run_bench(quick=args.quick)
    print(json.dumps(jsonable(results), indent=2) if args.json else format_bench(results))
    return 0


def register(sub) -> None:
    """Add ``ftsmc bench`` to the parser."""
    bench = sub.add_parser("bench", help="controller step time and closed-loop throughput")
    bench.add_argument("--json", action="store_true", help="print JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    bench.set_defaults(func=_bench)
