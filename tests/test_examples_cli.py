"""``ftsmc examples DIR``: the example specs and calibration reach a user of the installed wheel,
byte for byte, and the Gymnasium task is importable from it."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ftsmc.cli.main import main
from ftsmc.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted(p.relative_to(ROOT / "examples") for p in (ROOT / "examples").rglob("*.toml"))


def test_examples_lists_every_file_of_the_examples_folder():
    from ftsmc.cli.examples import example_files

    assert example_files() == EXAMPLES
    assert Path("calibration.toml") in EXAMPLES and Path("sweeps/quick.toml") in EXAMPLES


def test_examples_copies_byte_for_byte_and_never_overwrites(tmp_path, capsys):
    dest = tmp_path / "mine"
    assert main(["examples", str(dest)]) == 0
    for rel in EXAMPLES:
        assert (dest / rel).read_bytes() == (ROOT / "examples" / rel).read_bytes()
    assert f"next: ftsmc sweep {dest / 'sweeps' / 'quick.toml'}" in capsys.readouterr().out
    (dest / "sweeps" / "quick.toml").write_text("# mine\n")
    assert main(["examples", str(dest)]) == 2  # ConfigError: exit code 2, file kept
    assert "--force to overwrite" in capsys.readouterr().err
    assert (dest / "sweeps" / "quick.toml").read_text() == "# mine\n"
    assert main(["examples", str(dest), "--force"]) == 0
    assert (dest / "sweeps" / "quick.toml").read_bytes() == (
        ROOT / "examples" / "sweeps" / "quick.toml").read_bytes()


def test_a_file_as_destination_is_refused(tmp_path):
    from ftsmc.cli.examples import copy_examples

    (tmp_path / "f").write_text("")
    with pytest.raises(ConfigError, match="DIR must satisfy a folder"):
        copy_examples(tmp_path / "f")


@pytest.mark.slow
def test_built_wheel_ships_the_examples_and_the_cli_copies_them(tmp_path, built_wheel):
    wheel = built_wheel
    names = zipfile.ZipFile(wheel).namelist()
    for rel in EXAMPLES:
        assert f"ftsmc/examples/{rel.as_posix()}" in names
    assert "ftsmc/envs/gym_env.py" in names
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q",
                           "--target", str(target), str(wheel)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # The installed copy (first on the path, away from the checkout) copies its own files and
    # loads the copied sweep spec; the Gymnasium id registers from the wheel's ftsmc.envs.gym_env.
    code = ("import sys, ftsmc, gymnasium\n"
            "assert ftsmc.__file__.startswith(sys.argv[1]), ftsmc.__file__\n"
            "from ftsmc.cli.main import main\n"
            "assert main(['examples', 'out']) == 0\n"
            "from ftsmc.experiment.sweep import load_spec\n"
            "print('spec', load_spec('out/sweeps/quick.toml').samples)\n"
            "env = gymnasium.make('ftsmc.envs.gym_env:ftsmc/CartPole-v0')\n"
            "print('gym', env.spec.id, env.reset(seed=0)[0][0])\n")
    proc = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True,
                          text=True, cwd=tmp_path, env={"PYTHONPATH": str(target),
                                                        "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "spec 8" in proc.stdout
    assert "gym ftsmc/CartPole-v0 3.14159" in proc.stdout
    for rel in EXAMPLES:
        assert (tmp_path / "out" / rel).read_bytes() == (ROOT / "examples" / rel).read_bytes()
