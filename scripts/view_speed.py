"""``ftsmc view LOG --save`` beside Rerun's own MCAP importer (``rerun mcap convert``), on the
same log, alternately, in fresh processes: the wall time of each and their ratio.

    python scripts/view_speed.py                       # records a 20 s swing-up log first
    python scripts/view_speed.py --log runs/x/run.mcap --repeats 5

Both write an ``.rrd`` of the whole log (the importer's has what plain ``rerun RUN.mcap``
shows; ftsmc's adds the blueprint and the derived entities); the medians are printed as a
Markdown table row. A third column is the same importer driven from Python (``import rerun``,
then ``RecordingStream.log_file_from_path`` into an ``.rrd``): like for like with ``ftsmc
view``, which pays the import of the ``rerun`` package too. Run it on an otherwise idle
machine: the ratio holds under load, the seconds do not.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


#: Rerun's importer from a fresh Python process: what ``ftsmc view --save`` costs at the least.
PYTHON_IMPORTER = ("import sys, rerun as rr\n"
                   "rec = rr.RecordingStream('importer')\n"
                   "rec.save(sys.argv[2])\n"
                   "rec.log_file_from_path(sys.argv[1])\n"
                   "rec.flush()\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="MCAP log (default: record a 20 s swingup)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each (default 3)")
    args = parser.parse_args(argv)
    from ftsmc.io.rerun_live import rerun_binary

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        log = args.log
        if log is None:
            log = tmp / "run" / "run.mcap"
            subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "run", "swingup",
                            "--set", "task=none", "--no-progress", "--out", str(log.parent)],
                           check=True, stdout=subprocess.DEVNULL)
        importer, python_importer, view = [], [], []
        for i in range(args.repeats):
            importer.append(_timed([rerun_binary(), "mcap", "convert", str(log), "-o",
                                    str(tmp / f"importer-{i}.rrd")]))
            python_importer.append(_timed([sys.executable, "-c", PYTHON_IMPORTER, str(log),
                                           str(tmp / f"python-{i}.rrd")]))
            view.append(_timed([sys.executable, "-m", "ftsmc.cli.main", "view", str(log),
                                "--save", str(tmp / f"view-{i}.rrd")]))
        size = log.stat().st_size
    a, p, b = (statistics.median(x) for x in (importer, python_importer, view))
    print("| log | `rerun mcap convert` | importer from Python | `ftsmc view --save` | "
          "ratio to `convert` | ratio to importer from Python |")
    print("|---|---|---|---|---|---|")
    print(f"| {size / 2**20:.1f} MiB | {a:.2f} s | {p:.2f} s | {b:.2f} s | {b / a:.2f} | "
          f"{b / p:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
