"""A subcommand whose extra is missing says in one line what to install and exits 2, before it
runs anything. ``sys.modules[name] = None`` makes ``import name`` raise ImportError, as on an
install without the extra; the real CLI does the rest."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _cli_without(module: str, *argv: str) -> subprocess.CompletedProcess:
    code = (f"import sys; sys.modules[{module!r}] = None\n"
            "from ftsmc.cli.main import main\n"
            "sys.exit(main(sys.argv[1:]))")
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


@pytest.mark.parametrize(("module", "argv", "line"), [
    ("plotly", ["identify", "runs/x.mcap", "--out", "{out}"],
     "ftsmc: identify needs the 'identify' extra: pip install 'ftsmc[identify]'"),
    ("rerun", ["view", "runs/x.mcap", "--save", "{out}/x.rrd"],
     "ftsmc: view needs the 'viewer' extra: pip install 'ftsmc[viewer]'"),
    ("rerun", ["run", "pendulum", "--rerun-save", "{out}/x.rrd", "--out", "{out}"],
     "ftsmc: run --rerun-save needs the 'viewer' extra: pip install 'ftsmc[viewer]'"),
    ("ray", ["tune", "examples/sweeps/tune_paper_track.toml", "--executor", "ray", "--out",
             "{out}"],
     "ftsmc: --executor ray needs the 'distributed' extra: pip install 'ftsmc[distributed]'"),
])
def test_a_missing_extra_is_one_line_exit_2_and_nothing_run(tmp_path, module, argv, line):
    out = tmp_path / "out"
    proc = _cli_without(module, *(a.format(out=out) for a in argv))
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [line]
    assert proc.stdout == "" and not out.exists()
