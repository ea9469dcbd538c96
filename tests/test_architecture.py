"""The layering of docs/architecture.md: imports point one way, and no module is a god module.

Layers, bottom up: the controller core (``ftsmc/*.py``) and ``models/``; ``envs/``; ``ftsmc/io``;
``ftsmc/experiment``; ``ftsmc/bench`` and ``ftsmc/reports``; ``ftsmc/cli``. A module may import
its own layer and the ones below, never one above.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RANK = {"core": 0, "mjcf_models": 0, "envs": 1, "io": 2, "experiment": 3, "bench": 4, "reports": 4,
        "cli": 5}
UPPER = ("io", "experiment", "bench", "reports", "cli")
MAX_MODULE_LINES = 700


#: Source folders that install under another name (pyproject's package-dir).
INSTALLED_AS = {"envs": ("ftsmc", "envs"), "models": ("ftsmc", "mjcf_models")}


def _layer(parts: tuple[str, ...]) -> str | None:
    if parts[0] in INSTALLED_AS:
        parts = INSTALLED_AS[parts[0]] + parts[1:]
    if parts[0] == "ftsmc" and len(parts) > 2 and parts[1] in ("envs", "mjcf_models"):
        return parts[1]
    if parts[0] == "ftsmc":
        return parts[1] if len(parts) > 2 and parts[1] in UPPER else "core"
    return None


def _modules() -> list[Path]:
    return sorted(p for top in ("ftsmc", "envs", "models") for p in (ROOT / top).rglob("*.py"))


def _imports(path: Path):
    package = path.relative_to(ROOT).with_suffix("").parts[:-1]
    if package and package[0] in INSTALLED_AS:
        package = INSTALLED_AS[package[0]] + package[1:]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                yield node.lineno, ".".join((*base, *([node.module] if node.module else [])))
            else:
                yield node.lineno, node.module or ""


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_never_run_up_a_layer(path):
    mine = _layer(path.relative_to(ROOT).parts)
    upward = []
    for line, name in _imports(path):
        theirs = _layer(tuple(name.split(".")) + ("x",))
        if theirs is not None and RANK[theirs] > RANK[mine]:
            upward.append(f"line {line}: {name} ({theirs} is above {mine})")
    assert not upward, upward


def test_the_layer_check_sees_an_upward_import(tmp_path):
    # The check itself: a core module importing the CLI is caught.
    assert _layer(("ftsmc", "cli", "x")) == "cli" and _layer(("ftsmc", "laws.py")) == "core"
    assert RANK[_layer(("ftsmc", "cli", "x"))] > RANK[_layer(("ftsmc", "laws.py"))]


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_is_over_700_lines(path):
    assert len(path.read_text().splitlines()) <= MAX_MODULE_LINES


@pytest.mark.parametrize("path", _modules() + sorted((ROOT / "tests").glob("*.py"))
                         + sorted((ROOT / "scripts").glob("*.py")),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_imports_the_shadowable_top_level_names(path):
    # envs/ and models/ install as ftsmc.envs and ftsmc.mjcf_models: a bare `import envs` would
    # pick up whatever envs/ folder sits in the user's working directory.
    bare = [f"line {line}: {name}" for line, name in _imports(path)
            if name.split(".")[0] in INSTALLED_AS]
    assert not bare, bare
