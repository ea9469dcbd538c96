"""Measure what installing ftsmc costs and how fast the command starts: the tables of
docs/install.md.

    python scripts/measure_install.py [--skip-pip] [--repeat 9] > install-tables.md

* The base wheel with pip in a fresh venv, the way a user installs it (``pip install
  ftsmc-*.whl``, no cache, so every dependency is downloaded): wall time and size on disk.
* The locked tree of the base and of each extra (``uv export --extra X`` into a fresh venv, from
  uv's cache): size on disk per extra and the packages it adds, largest first.
* Start-up: ``ftsmc --version``, ``ftsmc --help`` and ``python -c "import numpy"``, run
  alternately ``--repeat`` times in the interpreter running this script; medians and ratios.

Needs uv (``make sync-dev`` bootstraps one into .tools/) and, for the pip part, the package index.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXTRAS = ("identify", "viewer", "distributed", "parquet")


def _uv() -> str:
    found = shutil.which("uv") or str(ROOT / ".tools" / "bin" / "uv")
    if not Path(found).exists():
        sys.exit("measure_install: no uv (run make sync-dev first)")
    return found


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)


def _site_packages(venv: Path) -> Path:
    return next((venv / "lib").glob("python*/site-packages"))


def _tree_bytes(path: Path) -> int:
    total = 0
    for dirpath, _, files in os.walk(path):
        for name in files:
            p = Path(dirpath, name)
            if not p.is_symlink():
                total += p.stat().st_size
    return total


def _dist_sizes(site: Path) -> dict[str, int]:
    """Bytes of each installed distribution (the files of its RECORD)."""
    sizes = {}
    for dist in md.distributions(path=[str(site)]):
        total = 0
        for f in dist.files or []:
            p = site / f
            if p.is_file() and not p.is_symlink():
                total += p.stat().st_size
        sizes[dist.metadata["Name"].lower()] = total
    return sizes


def _mb(n: int) -> str:
    return f"{n / 1e6:,.0f} MB"


def build_wheel(tmp: Path) -> Path:
    _run([_uv(), "build", "--wheel", "--out-dir", str(tmp / "dist"), str(ROOT)])
    return next((tmp / "dist").glob("ftsmc-*.whl"))


def pip_base(tmp: Path, wheel: Path) -> str:
    """The base wheel through pip in a fresh venv, no cache: time, size, resolved versions."""
    venv = tmp / "pip-base"
    _run([sys.executable, "-m", "venv", str(venv)])
    t0 = time.perf_counter()
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-cache-dir",
          str(wheel)])
    wall = time.perf_counter() - t0
    site = _site_packages(venv)
    sizes = _dist_sizes(site)
    versions = {d.metadata["Name"].lower(): d.version for d in md.distributions(path=[str(site)])}
    picked = ", ".join(f"{n} {versions[n]}" for n in ("mujoco", "numpy", "scipy") if n in versions)
    return (f"| `pip install {wheel.name}` into a fresh venv, no cache | {wall:.0f} s | "
            f"{_mb(_tree_bytes(venv))} (site-packages {_mb(_tree_bytes(site))}, "
            f"{len(sizes)} distributions; pip picked {picked}) |")


def locked_tree(tmp: Path, extra: str | None) -> dict[str, int]:
    """Sizes per distribution of the locked base (+ one extra) in a fresh venv."""
    req = tmp / f"req-{extra or 'base'}.txt"
    cmd = [_uv(), "export", "--locked", "--no-hashes", "--no-emit-project", "--no-header",
           "--format", "requirements-txt", "--project", str(ROOT)]
    if extra:
        cmd += ["--extra", extra]
    req.write_text(_run(cmd).stdout)
    venv = tmp / f"uv-{extra or 'base'}"
    _run([_uv(), "venv", "-q", "--python", sys.executable, str(venv)])
    _run([_uv(), "pip", "install", "-q", "--python", str(venv / "bin" / "python"), "-r",
          str(req)])
    return _dist_sizes(_site_packages(venv))


def extras_table(tmp: Path) -> list[str]:
    base = locked_tree(tmp, None)
    top = sorted(base.items(), key=lambda kv: -kv[1])[:6]
    lines = ["| install | size of its packages | adds (largest first) |", "|---|---:|---|",
             f"| base (`ftsmc`) | {_mb(sum(base.values()))} | "
             + ", ".join(f"{n} {_mb(s)}" for n, s in top) + " |"]
    for extra in EXTRAS:
        tree = locked_tree(tmp, extra)
        added = sorted(((n, s) for n, s in tree.items() if n not in base), key=lambda kv: -kv[1])
        extra_bytes = sum(s for _, s in added)
        listed = ", ".join(f"{n} {_mb(s)}" for n, s in added[:5])
        more = f" and {len(added) - 5} more" if len(added) > 5 else ""
        lines.append(f"| `ftsmc[{extra}]` | +{_mb(extra_bytes)} | {listed}{more} |")
    return lines


def startup(repeat: int) -> list[str]:
    script = Path(sys.executable).parent / "ftsmc"  # the console script a user runs
    ftsmc = [str(script)] if script.exists() else [sys.executable, "-m", "ftsmc.cli"]
    cases = {"ftsmc --version": ftsmc + ["--version"], "ftsmc --help": ftsmc + ["--help"],
             'python -c "import numpy"': [sys.executable, "-c", "import numpy"]}
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeat):
        for name, cmd in cases.items():
            t0 = time.perf_counter()
            _run(cmd)
            times[name].append(time.perf_counter() - t0)
    numpy_s = statistics.median(times['python -c "import numpy"'])
    lines = ["| command | median wall time | against `import numpy` |", "|---|---:|---:|"]
    for name, ts in times.items():
        med = statistics.median(ts)
        lines.append(f"| `{name}` | {med * 1e3:.0f} ms | {med / numpy_s:.2f} |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-pip", action="store_true", help="no pip install of the wheel")
    parser.add_argument("--repeat", type=int, default=9, help="start-up runs of each command")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        print("## Start-up\n")
        print("\n".join(startup(args.repeat)), "\n", flush=True)
        print("## Install size per extra (the locked tree)\n")
        print("\n".join(extras_table(tmp)), "\n", flush=True)
        if not args.skip_pip:
            wheel = build_wheel(tmp)
            print("## The base wheel with pip\n")
            print("| what | time | size on disk |\n|---|---:|---|")
            print(pip_base(tmp, wheel), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
