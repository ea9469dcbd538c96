"""Packaging: the MJCF files are found from an editable install and from a built wheel, and the
controller core never imports the simulator, the hardware or the loggers."""

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MJCF = ("cart_pendulum.xml", "scene.xml")


def pip(*args: str) -> None:
    """Run pip in this interpreter; a failure shows pip's own message, not a bare exit status."""
    proc = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, f"pip {' '.join(args)} failed:\n{proc.stderr[-3000:]}"


def test_editable_install_finds_the_models():
    from ftsmc import mjcf_models as models

    for name in MJCF:
        path = models.model_path(name)
        assert path.is_file() and "<mujoco" in path.read_text()
    with pytest.raises(FileNotFoundError, match="available: "):
        models.model_path("nope.xml")


def test_built_wheel_ships_the_models_and_finds_them(tmp_path, built_wheel):
    wheel = built_wheel
    names = zipfile.ZipFile(wheel).namelist()
    for name in MJCF:
        assert f"ftsmc/mjcf_models/{name}" in names
    assert "ftsmc/laws.py" in names and "ftsmc/envs/analytic.py" in names
    assert not [n for n in names if n.startswith(("envs/", "models/"))]  # nothing top-level
    target = tmp_path / "site"
    pip("install", "--no-deps", "-q", "--target", str(target), str(wheel))
    code = ("from ftsmc import mjcf_models as models; import sys; "
            "p = models.model_path('scene.xml'); "
            "print(p); assert str(p).startswith(sys.argv[1]); "
            "import mujoco; m = mujoco.MjModel.from_xml_path(str(p)); print(m.nq)")
    proc = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True,
                          text=True, cwd=tmp_path, env={"PYTHONPATH": str(target),
                                                        "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[1] == "2"  # slider + hinge


CORE_ALLOWED = {"numpy", "scipy", "math", "abc", "dataclasses", "typing", "collections",
                "__future__", "functools", "itertools", "enum", "numbers",
                "warnings",  # the core may warn (a controller limit above the plant's)
                # ftsmc/scalar_form.py compiles the laws' float copies from their source
                "ast", "copy", "pathlib", "types",
                # ftsmc/dct.py loads scipy's compiled pocketfft module alone (find_spec, a loader)
                "importlib"}


def _core_modules():
    return sorted(p for p in (ROOT / "ftsmc").glob("*.py"))


@pytest.mark.parametrize("path", _core_modules(), ids=lambda p: p.name)
def test_controller_core_imports_only_numpy_scipy_and_the_standard_library(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots = {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level > 0:
                upper = ("experiment", "cli", "bench", "reports", "io")
                assert node.level == 1 and (node.module or "").split(".")[0] not in upper, (
                    f"{path.name} imports ftsmc.{node.module}")
                continue
            roots = {(node.module or "").split(".")[0]}
        else:
            continue
        assert roots <= CORE_ALLOWED, f"{path.name} imports {roots - CORE_ALLOWED}"


def test_importing_the_core_loads_no_simulator_hardware_or_logger():
    code = ("import sys, ftsmc.laws, ftsmc.baselines, ftsmc.metrics, ftsmc.factory, "
            "ftsmc.disturbances, ftsmc.references, ftsmc.models\n"
            "bad = [m for m in ('mujoco', 'dm_control', 'dm_env', 'mcap', 'rerun', 'serial', "
            "'envs', 'ftsmc.io', 'ftsmc.experiment', 'ftsmc.cli', 'ftsmc.bench', 'ftsmc.reports') "
            "if m in sys.modules]\n"
            "print(bad)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.stdout.strip() == "[]", proc.stdout + proc.stderr


def test_the_package_list_names_every_package_folder():
    # pyproject lists its packages by hand (two folders install under another name), so a new
    # package folder that is not added there would be missing from the wheel.
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {name: ROOT / path for name, path in config["package-dir"].items()}
    listed = set(config["packages"])
    found = {"ftsmc.examples"}
    for top, folder in {"ftsmc": ROOT / "ftsmc", **folders}.items():
        for init in folder.rglob("__init__.py"):
            rel = init.parent.relative_to(folder).parts
            found.add(".".join((top, *rel)))
    assert listed == found, f"missing: {sorted(found - listed)}, extra: {sorted(listed - found)}"
