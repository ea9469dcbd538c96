"""The rules of docs/architecture.md: imports point one way, no module or function is a god
module or function, no module reads another object's private attributes, and only ``ftsmc/cli``
parses a command line.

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


# -- function size, private attributes, the CLI as the only face -----------------------------

MAX_FUNCTION_LINES = 80


def _where(path: Path, node: ast.AST) -> str:
    return f"{path.relative_to(ROOT)}:{node.lineno}"


def _long_functions(source: str) -> list[tuple[ast.AST, str]]:
    """Every function or method (nested ones too) over :data:`MAX_FUNCTION_LINES`, counted from
    its ``def`` line to its last line, docstring and comments included (decorators not)."""
    return [(node, f"{node.name} ({node.end_lineno - node.lineno + 1} lines)")
            for node in ast.walk(ast.parse(source))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]


#: Underscored names that are public API: the namedtuple methods (the underscore only keeps
#: them apart from field names).
PUBLIC_DESPITE_UNDERSCORE = frozenset({"_replace", "_asdict", "_fields", "_field_defaults",
                                       "_make",
                                       # MuJoCo's bindings: the struct's address, for C
                                       "_address"})


def _private_reads(source: str) -> list[tuple[ast.AST, str]]:
    """Every ``value._name`` (read, write or call) where ``value`` is not the object itself.

    The object itself is the name ``self`` or ``cls``, or ``super()`` (a class's own parents'
    internals are its own). Anything else is another object: ``other._x``, ``self.law._fn``
    (an attribute of ``self``'s attribute) and ``module._x`` alike. A module's underscored
    names are its internals just as an object's are, so reaching them through the module is
    the same breach; the owner gives the caller a public name instead. Dunders (``__x__``) are
    the language's protocol, not private, and :data:`PUBLIC_DESPITE_UNDERSCORE` are public.
    """
    out = []
    for node in ast.walk(ast.parse(source)):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")):
            continue
        dunder = node.attr.startswith("__") and node.attr.endswith("__")
        if dunder or node.attr in PUBLIC_DESPITE_UNDERSCORE:
            continue
        value = node.value
        if isinstance(value, ast.Name) and value.id in ("self", "cls"):
            continue
        if isinstance(value, ast.Call) and isinstance(value.func, ast.Name) \
                and value.func.id == "super":
            continue
        out.append((node, ast.unparse(node)))
    return out


#: The calls that build or run a command line: only ``ftsmc/cli`` makes them (a module can build
#: a parser without importing argparse, by being handed one).
PARSER_CALLS = frozenset({"add_parser", "add_subparsers", "add_argument", "add_argument_group",
                          "add_mutually_exclusive_group", "parse_args", "parse_known_args"})


def _command_line_code(source: str) -> list[tuple[ast.AST, str]]:
    """``import argparse`` / ``from argparse import ...`` and every call of a parser method."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "argparse"
                                                for a in node.names):
            out.append((node, "import argparse"))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "argparse":
            out.append((node, f"from argparse import {', '.join(a.name for a in node.names)}"))
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr in PARSER_CALLS:
            out.append((node, f".{node.func.attr}(...)"))
    return out


def _offenders(check, paths) -> list[str]:
    return [f"{_where(path, node)} {what}" for path in paths
            for node, what in sorted(check(path.read_text()), key=lambda hit: hit[0].lineno)]


def test_no_function_is_over_80_lines():
    # One job per function: past a screen, a function is doing several (docs/architecture.md).
    long = _offenders(_long_functions, _modules())
    assert not long, f"{len(long)} functions over {MAX_FUNCTION_LINES} lines; split them:\n" \
        + "\n".join(long)


def test_no_module_reads_another_objects_private_attributes():
    private = _offenders(_private_reads, _modules())
    assert not private, f"{len(private)} reads of another object's private attributes; give " \
        "the owner a public name:\n" + "\n".join(private)


def test_only_the_cli_parses_command_lines():
    # ftsmc/cli is the only face: every other layer is a library its subcommands call.
    # scripts/ is exempt: each script is a user-facing program with its own command line.
    outside = [p for p in _modules() if not p.relative_to(ROOT).parts[:2] == ("ftsmc", "cli")]
    found = _offenders(_command_line_code, outside)
    assert not found, "command-line code outside ftsmc/cli (move it to ftsmc/cli/<name>.py):\n" \
        + "\n".join(found)


def test_every_subcommand_module_is_registered_in_main():
    # A subcommand module is one static import and one SUBCOMMANDS entry in ftsmc/cli/main.py.
    from ftsmc.cli.main import SUBCOMMANDS

    registered = {m.__name__.rsplit(".", 1)[-1] for m in SUBCOMMANDS}
    defined = {p.stem for p in (ROOT / "ftsmc" / "cli").glob("*.py")
               if any(isinstance(n, ast.FunctionDef) and n.name == "register"
                      for n in ast.parse(p.read_text()).body)}
    assert defined == registered, (sorted(defined - registered), sorted(registered - defined))


def test_the_checks_see_what_they_forbid():
    # The checks themselves, on source they must flag and source they must let through.
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES - 1))
    assert [what for _, what in _long_functions(f"def f():\n{body}\n")] == []
    assert [what for _, what in _long_functions(f"def f():\n{body}\n    y = 0\n")] == \
        [f"f ({MAX_FUNCTION_LINES + 1} lines)"]
    flagged = [what for _, what in _private_reads(
        "self._a\ncls._b\nsuper()._c()\nx.__len__\nt._replace(a=1)\n"
        "other._d\nself.law._e\nmodule._f\nobj._g = 1\nf()._h\nobj.__i\n")]
    assert flagged == ["other._d", "self.law._e", "module._f", "obj._g", "f()._h", "obj.__i"]
    found = [what for _, what in _command_line_code(
        "import argparse\nfrom argparse import Namespace\np.add_argument('--x')\n"
        "sub.add_parser('y')\nparser.parse_args()\nd.add(1)\n")]
    assert found == ["import argparse", "from argparse import Namespace", ".add_argument(...)",
                     ".add_parser(...)", ".parse_args(...)"]


@pytest.mark.parametrize("argv", [[], ["--version"], ["--help"]])
def test_starting_the_cli_imports_no_heavy_package(argv):
    # Every `ftsmc` command and every emulator child starts through ftsmc.cli.main, which imports
    # each subcommand module: a top-level scipy import there cost ~1 s of each start (and ~2 min
    # of the test suite's emulator starts). Such packages, numpy included, are imported where
    # they are used, so `ftsmc --version` and `ftsmc --help` load none of them.
    import subprocess
    import sys

    heavy = ("numpy", "scipy", "mujoco", "rerun", "matplotlib", "dm_control", "ray", "gymnasium",
             "mcap", "tqdm")
    code = ("import contextlib, io, sys, ftsmc.cli.main\n"
            f"with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
            f"    if {argv!r}: ftsmc.cli.main.main({argv!r})\n"
            f"print(' '.join(m for m in {heavy!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=True)
    assert proc.stdout.split() == [], f"imported by ftsmc {argv}: {proc.stdout.split()}"


# -- each parameter once, one client per protocol, one signal module --------------------------

def test_every_option_field_is_declared_once():
    # Each option is a field whose Param carries its unit, bounds, default and doc: the schema,
    # the docs, Gymnasium and hardware read it from there.
    import dataclasses

    from ftsmc.envs.analytic_options import ANALYTIC_OPTIONS
    from ftsmc.envs.rig_options import GROUPS
    from ftsmc.models import CartPoleParameters, DuffingModel, VanDerPolModel
    from ftsmc.params import params_of

    owners = (*GROUPS, *ANALYTIC_OPTIONS.values(), CartPoleParameters, VanDerPolModel,
              DuffingModel)
    undeclared = [f"{owner.__name__}.{f.name}" for owner in owners
                  for f in dataclasses.fields(owner) if f.name not in params_of(owner)]
    assert not undeclared, undeclared
    for owner in owners:  # the field's default is the declaration's (or the owner's override)
        for f in dataclasses.fields(owner):
            assert f.default is not dataclasses.MISSING, f"{owner.__name__}.{f.name}"


_PERIOD_NAMES = ("dt", "timestep", "period")


def _period_defaults(source: str) -> list[tuple[ast.AST, str]]:
    """Defaults of 1e-3 given to a parameter or field whose name says it is a period."""
    out = []
    for node in ast.walk(ast.parse(source)):
        pairs = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            positional = a.posonlyargs + a.args
            pairs += list(zip(positional[len(positional) - len(a.defaults):], a.defaults,
                              strict=True))
            pairs += [(arg, d) for arg, d in zip(a.kwonlyargs, a.kw_defaults, strict=True)
                      if d is not None]
            pairs = [(arg.arg, d) for arg, d in pairs]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) \
                and node.value is not None:
            pairs = [(node.target.id, node.value)]
        for name, default in pairs:
            if any(p in name for p in _PERIOD_NAMES) and isinstance(default, ast.Constant) \
                    and default.value == 1e-3:
                out.append((default, name))
    return out


def test_the_control_period_default_is_written_once():
    # Controllers ask the plant; the plants share envs/plant_params.py's declaration.
    found = _offenders(_period_defaults, _modules())
    assert not found, "a 1e-3 period default outside envs/plant_params.py:\n" + "\n".join(found)
    source = (ROOT / "envs" / "plant_params.py").read_text()
    assert "default=1e-3)" in source
    assert [w for _, w in _period_defaults("def f(dt=1e-3, *, period_s=0.001): pass\n")] == \
        ["dt", "period_s"]


def _signal_handlers(source: str) -> list[tuple[ast.AST, str]]:
    return [(node, "signal.signal(...)") for node in ast.walk(ast.parse(source))
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == "signal" and getattr(node.func.value, "id", "") == "signal"]


def test_only_the_signal_module_installs_signal_handlers():
    others = [p for p in _modules() if p != ROOT / "envs" / "signals.py"]
    found = _offenders(_signal_handlers, others)
    assert not found, "install handlers through ftsmc.envs.signals:\n" + "\n".join(found)
    terminated = [str(p.relative_to(ROOT)) for p in _modules()
                  if any(isinstance(n, ast.ClassDef) and n.name == "Terminated"
                         for n in ast.walk(ast.parse(p.read_text())))]
    assert terminated == ["ftsmc/errors.py"]


def test_the_cli_holds_no_protocol_client():
    # ftsmc rig talks to the device through the hardware session, like every other host path.
    from ftsmc.envs.hardware import protocol

    wire = set(protocol.__all__) | {"SerialTransport", "PtyPair", "FrameDecoder"}
    found = []
    for path in sorted((ROOT / "ftsmc" / "cli").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "ftsmc.envs.hardware"):
                names = {a.name for a in node.names} & wire
                if names or node.module.rsplit(".", 1)[-1] in ("protocol", "transport",
                                                               "codec", "messages"):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno} {sorted(names)}")
    assert not found, found


def test_the_hardware_package_reexports_the_protocol_list_instead_of_copying_it():
    import ftsmc.envs.hardware as hardware
    from ftsmc.envs.hardware import protocol

    assert set(protocol.__all__) <= set(hardware.__all__)
    tree = ast.parse((ROOT / "envs" / "hardware" / "__init__.py").read_text())
    (listed,) = [n.value for n in tree.body if isinstance(n, ast.Assign)
                 and getattr(n.targets[0], "id", "") == "__all__"]
    written = {e.value for e in listed.elts if isinstance(e, ast.Constant)}
    assert not written & set(protocol.__all__), sorted(written & set(protocol.__all__))


# -- one validation: option classes check their values through their declarations -----------

#: The option classes whose ``__post_init__`` still checks by hand, and why. Everything else
#: validates with ftsmc.params.validate (Options), its coupled checks in ``check()``.
HAND_CHECKED = {
    "Param": "the declaration itself: a bad kind or policy is a programming error (ValueError)",
    "MujocoOptions": "coupled across its groups: x0 inside the rig's soft rail limit",
    "HardwareOptions": "coupled with the period and the calibration (the tick, the rated force, "
                       "the end stops, arming needs a calibration with a device id)",
}
_HAND_CHECKS = frozenset({"ConfigError", "constraint_error", "real", "positive", "nonnegative",
                          "integer", "boolean", "choice", "text", "vector"})


def _hand_validation(source: str) -> list[tuple[ast.AST, str]]:
    """Every ``raise`` and every call of a validation checker (or a ``_check...`` helper) inside
    a class's ``__post_init__``, for the classes not in :data:`HAND_CHECKED`."""
    out = []
    for cls in ast.walk(ast.parse(source)):
        if not isinstance(cls, ast.ClassDef) or cls.name in HAND_CHECKED:
            continue
        for method in cls.body:
            if not (isinstance(method, ast.FunctionDef) and method.name == "__post_init__"):
                continue
            for node in ast.walk(method):
                called = node.func if isinstance(node, ast.Call) else None
                name = (called.id if isinstance(called, ast.Name) else
                        called.attr if isinstance(called, ast.Attribute) else "")
                if isinstance(node, ast.Raise) or name in _HAND_CHECKS or \
                        name.startswith("_check"):
                    out.append((node, f"{cls.name}.__post_init__ checks by hand"))
    return out


def test_no_option_class_validates_by_hand_outside_its_declarations():
    assert [what for _, what in _hand_validation(
        "class A:\n    def __post_init__(self):\n        raise ValueError\n"
        "class B:\n    def __post_init__(self):\n        v.real('x', 1)\n"
        "class C:\n    def __post_init__(self):\n        validate(self)\n        self._set(1)\n"
        "class D:\n    def check(self):\n        raise ConfigError('a', 'b', 1)\n")] == \
        ["A.__post_init__ checks by hand", "B.__post_init__ checks by hand"]
    found = _offenders(_hand_validation, _modules())
    assert not found, "declare the fields (ftsmc.params.param) and put coupled checks in " \
        "check():\n" + "\n".join(found)


def test_the_converted_option_classes_declare_every_field():
    import dataclasses

    from ftsmc.disturbances import DISTURBANCES
    from ftsmc.envs.emulator import EmulatorOptions
    from ftsmc.envs.hardware.calibration import Calibration
    from ftsmc.excitation import ExcitationSignal
    from ftsmc.gains import FTSMCGains
    from ftsmc.params import Options, params_of
    from ftsmc.references import REFERENCES
    from ftsmc.swingup import SupervisorGains

    # Objects, not values: a nominal model, a derived cache, the terms of a sum.
    objects = {"Calibration.model", "WhiteNoise._cache", "Sum.terms"}
    owners = (EmulatorOptions, SupervisorGains, FTSMCGains, ExcitationSignal, Calibration,
              *REFERENCES.values(), *DISTURBANCES.values())
    assert all(issubclass(owner, Options) for owner in owners)
    undeclared = [f"{owner.__name__}.{f.name}" for owner in owners
                  for f in dataclasses.fields(owner) if f.name not in params_of(owner)]
    assert sorted(undeclared) == sorted(objects - {"Sum.terms"})  # Sum is no DISTURBANCES kind
