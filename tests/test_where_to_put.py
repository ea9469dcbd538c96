"""docs/architecture.md's "Where to put a new ..." table: every file it names exists, and the
registries behind each row work as the row says, so the table cannot drift from the code."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import sys
import textwrap
from pathlib import Path

import pytest

import ftsmc.envs
from ftsmc.baselines import BoundaryLayerSMC, LinearStateFeedback, NonsingularTSM
from ftsmc.envs.batch_mujoco import SHARED_OPTIONS
from ftsmc.envs.gym_env import IMPERFECTION_OPTIONS
from ftsmc.envs.rig_options import GROUPS, SensorOptions
from ftsmc.excitation import ExcitationController, ExcitationSignal
from ftsmc.experiment import hardware_backend
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.experiment.scenarios import build
from ftsmc.experiment.schema import CONTROLLER, PLANT_OPTIONS, SCENARIO
from ftsmc.factory import CONTROLLERS, make_controller
from ftsmc.gains import paper_gains
from ftsmc.laws import LAWS
from ftsmc.models import ReducedPendulumModel
from ftsmc.params import params_of

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "architecture.md").read_text()
_TABLE = DOC.split("## Where to put a new ...", 1)[1]
ROWS = {m.group(1): m.group(0) for m in re.finditer(r"^\| ([a-z ]+?) \| .*$", _TABLE, re.M)
        if m.group(1) != "thing"}


def test_the_table_has_a_row_for_each_kind_of_thing():
    for kind in ("plant", "control law", "logger or viewer", "subcommand", "sensor imperfection"):
        assert kind in ROWS, sorted(ROWS)


@pytest.mark.parametrize("kind", sorted(ROWS))
def test_every_file_the_table_names_exists(kind):
    named = re.findall(r"`((?:ftsmc|envs|tests|scripts|docs|models)/[^`]*?)`", ROWS[kind])
    for path in named:
        path = path.split(" ")[0]
        where = ROOT / re.split(r"[^/]*<", path)[0]  # a placeholder: its folder must exist
        assert where.exists(), f"{kind}: {path}"


# -- plant: envs/<name>.py and its PLANTS entry are enough to run a scenario ------------------

DUMMY_PLANT = '''
from ftsmc.envs.analytic import VanDerPolPlant


class DummyPlant(VanDerPolPlant):
    """A new plant: its own module and nothing else."""
'''


def test_a_plant_registered_in_plants_runs_a_scenario_with_no_other_change(tmp_path,
                                                                             monkeypatch):
    (tmp_path / "dummy_plant.py").write_text(textwrap.dedent(DUMMY_PLANT))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(ftsmc.envs.PLANTS, "dummy", "dummy_plant:DummyPlant")
    assert "dummy" in SCENARIO["plant"].options  # the registry is the schema's list
    built = build({"plant": "dummy", "state_keys": ["x1", "x2"], "duration_s": 0.5,
                   "gains": {"preset": "vdp"}, "plant_options": {"duration_s": 0.5},
                   "reference": {"kind": "sinusoid", "amplitude": 2.0, "omega_rad_s": 5.0}})
    assert type(built.env).__name__ == "DummyPlant"
    result = run_closed_loop(built.env, built.controller, built.reference,
                             state_keys=built.state_keys, duration_s=built.duration_s)
    assert result.summary["steps"] == 500 and result.summary["stop_reason"] == \
        "duration reached"
    sys.modules.pop("dummy_plant", None)


def test_every_plant_with_a_key_table_is_registered():
    assert set(PLANT_OPTIONS) <= set(ftsmc.envs.PLANTS)
    assert tuple(SCENARIO["plant"].options) == tuple(ftsmc.envs.PLANTS)


# -- control law: a CONTROLLERS name, a make_controller branch, its keywords in the schema ------

#: Keywords the factory fills itself (the model, the gains, the plant's period and limit).
_FILLED = {"self", "cls", "model", "gains", "dt", "u_limit", "gain", "name", "signal",
           "switching"}


def _keywords(call) -> set[str]:
    return set(inspect.signature(call).parameters) - _FILLED


def test_every_controller_is_built_from_the_plant_it_drives():
    rig = ftsmc.envs.make("mujoco", control_timestep_s=2e-3, force_limit_n=13.0)
    for name in CONTROLLERS:
        options = {"kp": 1.0, "kd": 1.0} if name == "pd" else {}
        if name == "excite":
            options["u_limit"] = 10.0  # its own cap, below the plant's
        c = make_controller(name, ReducedPendulumModel(), rig, gains=paper_gains("rig"),
                            **options)
        assert c.dt == 2e-3 and c.u_limit == (10.0 if name == "excite" else 13.0)


def test_every_controller_keyword_is_a_schema_key():
    keywords = set()
    for law in LAWS.values():
        keywords |= _keywords(law.__init__)
    for call in (BoundaryLayerSMC.__init__, NonsingularTSM.__init__, LinearStateFeedback.lqr,
                 LinearStateFeedback.pd, ExcitationController.__init__):
        keywords |= _keywords(call)
    keywords |= {f.name for f in dataclasses.fields(ExcitationSignal)}
    keywords |= {"inner", "supervisor", "law"}
    assert keywords <= set(CONTROLLER), sorted(keywords - set(CONTROLLER))


# -- logger: make_sink's keyword -> RunRequest field -> ftsmc run flag ------------------------

def test_every_sink_keyword_reaches_a_run_flag():
    import ftsmc.io as io
    from ftsmc.cli import run as run_cli
    from ftsmc.experiment.session import RunRequest

    assert {"McapSink", "RerunSink"} <= set(io.__all__)
    assert all(getattr(io, name) is not None for name in io.__all__)  # the lazy ones resolve
    sink_keywords = set(inspect.signature(io.make_sink).parameters) - {"mcap"}
    # keyword -> the RunRequest fields it is built from
    renamed = {"time_base": {"log_time"}, "rerun_ports": {"rerun_grpc_port", "rerun_web_port"}}
    fields = {f.name for f in dataclasses.fields(RunRequest)}
    wanted = set().union(*(renamed.get(k, {k}) for k in sink_keywords))
    assert wanted <= fields, sorted(wanted - fields)
    tree = ast.parse(Path(inspect.getsourcefile(run_cli)).read_text())
    passed = {kw.arg for node in ast.walk(tree) if isinstance(node, ast.Call)
              and getattr(node.func, "id", "") == "RunRequest" for kw in node.keywords}
    assert wanted <= passed, sorted(wanted - passed)


# -- subcommand: registered in main, listed in docs/library.md --------------------------------

def test_every_subcommand_is_listed_in_the_library_doc():
    from ftsmc.cli.main import build_parser

    usage = build_parser().format_usage()
    names = re.search(r"\{([a-z,-]+)\}", usage).group(1).split(",")
    assert "run" in names and "rig" in names
    library = (ROOT / "docs" / "library.md").read_text().split("## Every subcommand", 1)[1]
    missing = [name for name in names if f"ftsmc {name}" not in library]
    assert not missing, missing


# -- sensor imperfection: one declared SensorOptions field feeds every list -------------------

@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(SensorOptions)])
def test_every_sensor_option_is_declared_for_the_schema_gymnasium_and_hardware(name):
    spec = params_of(SensorOptions)[name]
    assert PLANT_OPTIONS["mujoco"][name].param is spec or spec.kind == "disturbance"
    assert (name in IMPERFECTION_OPTIONS) == spec.imperfection
    assert spec.hardware in ("passed", "neutral", "refused")
    in_lists = (name in hardware_backend.PASSED, name in hardware_backend.NEUTRAL,
                name in hardware_backend.REFUSED)
    assert sum(in_lists) == 1
    assert spec.per_rig and name not in SHARED_OPTIONS  # the batch runs each rig's own chain


def test_the_batch_shares_only_what_is_declared_shared():
    shared = {n for g in GROUPS for n, s in params_of(g).items() if not s.per_rig}
    assert set(SHARED_OPTIONS) == shared == {"control_timestep_s", "physics_substeps"}
