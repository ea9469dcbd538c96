"""One declaration per parameter (ftsmc.params): every entry refuses the same bad value with the
same one-line message and exception type."""

from __future__ import annotations

import dataclasses
import inspect
import math
import subprocess
import sys

import pytest

import ftsmc.envs
from ftsmc.baselines import BASELINE_PARAMS
from ftsmc.cli.main import main
from ftsmc.disturbances import DISTURBANCES, make_disturbance
from ftsmc.envs import plant_params
from ftsmc.envs.analytic_options import ANALYTIC_OPTIONS
from ftsmc.envs.emulator import FLAG_HELP, EmulatorOptions
from ftsmc.envs.gym_env import IMPERFECTION_OPTIONS, CartPoleEnv
from ftsmc.envs.hardware.calibration import Calibration, load_calibration
from ftsmc.envs.rig_options import GROUPS, MujocoOptions
from ftsmc.errors import ConfigError
from ftsmc.excitation import CONTROLLER_PARAMS as EXCITE_CONTROLLER
from ftsmc.excitation import ExcitationController, ExcitationSignal
from ftsmc.experiment import hardware_backend, schema
from ftsmc.experiment.scenarios import apply_overrides, build, load_scenario
from ftsmc.experiment.schema import PLANT_OPTIONS
from ftsmc.experiment.sweep import load_spec
from ftsmc.gains import FTSMCGains, paper_gains
from ftsmc.laws import LAW_PARAMS
from ftsmc.params import Param, param, params_of, validate
from ftsmc.references import REFERENCES, make_reference
from ftsmc.swingup import SupervisorGains

DECLARED = {name: spec for group in GROUPS for name, spec in params_of(group).items()}


def _bad_value(spec: Param):
    """A value the declaration refuses, written so that TOML reads it back unchanged."""
    if spec.kind == "real":
        if spec.high < math.inf:
            return spec.high * 2 + 1.0
        return spec.low - 1.0
    if spec.kind == "integer":
        return int(spec.high) + 1 if spec.high < math.inf else int(spec.low) - 1
    if spec.kind == "boolean":
        return "yes"
    if spec.kind == "choice":
        return "no-such-choice"
    if spec.kind in ("text", "path"):
        return 5
    return "no-such-disturbance"


def _toml(value) -> str:
    return f'"{value}"' if isinstance(value, str) else repr(value)


def _error(call) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        call()
    assert type(info.value) is ConfigError
    return info.value


@pytest.mark.parametrize("name", sorted(DECLARED))
def test_every_entry_refuses_a_bad_value_with_one_message(name):
    spec = DECLARED[name]
    bad = _bad_value(spec)
    library = _error(lambda: ftsmc.envs.make("mujoco", **{name: bad}))
    options = _error(lambda: MujocoOptions.from_kwargs(**{name: bad}))
    gym = _error(lambda: CartPoleEnv(plant_options={name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("swingup"),
                                               [f"plant_options.{name}={_toml(bad)}"])))
    message = str(library)
    assert str(options) == str(gym) == message and repr(bad)[:20] in message
    if spec.kind == "disturbance":  # both name the bad key inside the spec
        assert library.parameter == "disturbance.kind"
        assert cli.parameter == "plant_options.disturbance" and cli.value == bad
    else:
        assert library.parameter == name and str(cli) == f"plant_options.{message}"
    if name in IMPERFECTION_OPTIONS:
        assert str(_error(lambda: CartPoleEnv(imperfections={name: bad}))) == message


ANALYTIC = [(plant, name) for plant, options in ANALYTIC_OPTIONS.items()
            for name in params_of(options)]


@pytest.mark.parametrize("plant, name", ANALYTIC, ids=[f"{p}.{n}" for p, n in ANALYTIC])
def test_the_analytic_plants_refuse_alike_too(plant, name):
    spec = params_of(ANALYTIC_OPTIONS[plant])[name]
    bad = _bad_value(spec)
    library = _error(lambda: ftsmc.envs.make(plant, **{name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario(plant),
                                               [f"plant_options.{name}={_toml(bad)}"])))
    if spec.kind == "disturbance":
        assert cli.parameter == "plant_options.disturbance" and cli.value == bad
    else:
        assert library.parameter == name and str(cli) == f"plant_options.{library}"


SHARED = ("control_timestep_s", "duration_s", "force_limit_n", "soft_rail_limit_m",
          "rate_limit_n_per_s", "nonfinite")


@pytest.mark.parametrize("name", SHARED)
def test_the_hardware_adapter_refuses_the_shared_options_with_the_rigs_sentence(name):
    from ftsmc.envs.hardware import HardwareCartPendulum

    bad = _bad_value(getattr(plant_params, name.upper()))
    rig = _error(lambda: ftsmc.envs.make("mujoco", **{name: bad}))
    # Refused before any port is opened (the path does not exist).
    hardware = _error(lambda: HardwareCartPendulum(port="/nonexistent/rig", **{name: bad}))
    assert str(hardware) == str(rig)


def test_the_library_and_the_cli_refuse_force_limit_5e4_alike():
    library = _error(lambda: ftsmc.envs.make("mujoco", force_limit_n=5e4))
    proc = subprocess.run([sys.executable, "-m", "ftsmc.cli", "run", "swingup", "--no-log",
                           "--set", "plant_options.force_limit_n=5e4"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"ftsmc: error: plant_options.{library}"]
    assert "0 < force_limit_n <= 10000 (inf allowed), got 50000.0" in str(library)


def test_the_schema_of_the_rig_is_its_declarations():
    schema = PLANT_OPTIONS["mujoco"]
    assert list(schema) == list(DECLARED)
    for name, spec in DECLARED.items():
        if spec.kind != "disturbance":
            assert schema[name].param is spec
    # The shared period, horizon and guard are the same objects in every plant's table.
    for plant in ("vdp", "duffing", "pendulum"):
        assert PLANT_OPTIONS[plant]["control_timestep_s"].param is plant_params.CONTROL_TIMESTEP_S
    assert PLANT_OPTIONS["pendulum"]["force_limit_n"].param is plant_params.FORCE_LIMIT_N


def test_defaults_come_from_the_declarations():
    options = MujocoOptions.from_kwargs()
    for group, built in zip(GROUPS, (options.rig, options.sensors, options.disturbances,
                                     options.episode), strict=True):
        for f in dataclasses.fields(group):
            if f.default is not None:  # None: resolved at construction (the MJCF's friction)
                assert getattr(built, f.name) == f.default == f.metadata["param"].default
    assert options.rig.control_timestep_s == plant_params.CONTROL_TIMESTEP_S.default == 1e-3


def test_hardware_policies_are_generated_from_the_declarations():
    for name, spec in DECLARED.items():
        assert (name in hardware_backend.PASSED) == (spec.hardware == "passed")
        assert hardware_backend.NEUTRAL.get(name, None) == (
            spec.hardware_value if spec.hardware == "neutral" else None)
        assert (name in hardware_backend.REFUSED) == (spec.hardware == "refused")
    assert set(IMPERFECTION_OPTIONS) == {n for n, s in DECLARED.items() if s.imperfection}


def test_a_new_options_class_is_declared_and_validated_by_its_fields():
    @dataclasses.dataclass(frozen=True)
    class Probe:
        gain: float = param(1.0, "a gain", "1/s", low=0.0, low_open=True, high=10.0)
        mode: str = param("a", "a mode", kind="choice", options=("a", "b"))

        def __post_init__(self):
            validate(self, prefix="probe.")

    assert Probe(gain=3).gain == 3.0 and isinstance(Probe(gain=3).gain, float)
    with pytest.raises(ConfigError, match=r"^probe.gain must satisfy 0 < gain <= 10, got 11$"):
        Probe(gain=11)
    with pytest.raises(ConfigError, match="probe.mode must satisfy one of 'a', 'b', got 'c'"):
        Probe(mode="c")
    assert params_of(Probe)["gain"].unit == "1/s"


@pytest.mark.parametrize("bad", [-1.0, 0.0, 2e6, "big", math.nan])
def test_a_controller_limit_is_refused_alike_by_the_library_and_the_cli(bad):
    from ftsmc.factory import make_controller
    from ftsmc.models import ReducedPendulumModel

    rig = ftsmc.envs.make("mujoco")
    library = _error(lambda: make_controller("remark3", ReducedPendulumModel(), rig,
                                             u_limit=bad))
    cli = _error(lambda: build(apply_overrides(load_scenario("balance"),
                                               [f"controller.u_limit={_toml(bad)}"])))
    assert library.parameter == "controller.u_limit" and str(cli) == str(library)


def test_an_explicit_controller_limit_is_the_one_mismatch_a_user_can_ask_for():
    # Without u_limit the controller takes the plant's limit; with one, it keeps it (a
    # controller that believes another actuator, as the robustness sweeps' "keeps 20 N").
    follows = build(apply_overrides(load_scenario("swingup"),
                                    ["plant_options.force_limit_n=16.0"]))
    keeps = build(apply_overrides(load_scenario("swingup"),
                                  ["plant_options.force_limit_n=16.0", "controller.u_limit=20.0"]))
    assert follows.controller.u_limit == follows.controller.law.u_limit == 16.0
    assert keeps.controller.u_limit == keeps.controller.law.u_limit == 20.0
    assert follows.env.guard.force_limit_n == keeps.env.guard.force_limit_n == 16.0
    assert follows.controller.dt == follows.env.control_timestep() == 1e-3
    with pytest.raises(ConfigError, match=r"^controller.u_limit must satisfy a finite force "
                       r"limit \[N\] for 'supervisor' \(default: the plant's force_limit_n\)"):
        build(apply_overrides(load_scenario("swingup"), ["plant_options.force_limit_n=inf"]))


# -- the controller's, the gains', the emulator's and the calibration's declarations -----------
GAINS = params_of(FTSMCGains)


@pytest.mark.parametrize("name", sorted(GAINS))
def test_every_gain_is_refused_alike_by_the_library_the_cli_and_a_sweep(name):
    bad = _bad_value(GAINS[name])
    library = _error(lambda: FTSMCGains(**{name: bad}))
    replaced = _error(lambda: paper_gains("pendulum").replace(**{name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("pendulum"),
                                               [f"gains.{name}={_toml(bad)}"])))
    sweep = _error(lambda: load_spec({"scenario": "vdp", "name": "s", "parameters": {
        f"gains.{name}": {"values": [bad]}}}))
    assert library.parameter == f"gains.{name}"
    assert str(replaced) == str(cli) == str(library) and str(library) in str(sweep)


SUPERVISOR = params_of(SupervisorGains)


@pytest.mark.parametrize("name", sorted(SUPERVISOR))
def test_every_supervisor_gain_is_refused_alike_by_the_library_and_the_cli(name):
    bad = _bad_value(SUPERVISOR[name])
    library = _error(lambda: SupervisorGains(**{name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("swingup"),
                                               [f"controller.supervisor.{name}={_toml(bad)}"])))
    assert library.parameter == f"supervisor.{name}" and str(cli) == f"controller.{library}"


EXCITE = {**params_of(ExcitationSignal), **EXCITE_CONTROLLER}


@pytest.mark.parametrize("name", sorted(EXCITE))
def test_every_excitation_key_is_refused_alike_by_the_library_and_the_cli(name):
    bad = _bad_value(EXCITE[name])
    if name in EXCITE_CONTROLLER:
        library = _error(lambda: ExcitationController(dt=1e-3, **{name: bad}))
    else:
        library = _error(lambda: ExcitationSignal(**{name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("excite"),
                                               [f"controller.{name}={_toml(bad)}"])))
    assert library.parameter == f"controller.{name}" and str(cli) == str(library)


def test_the_schema_keys_of_gains_supervisor_and_excite_are_their_owners_declarations():
    assert {k: f.param for k, f in schema.GAINS.items() if k != "preset"} == GAINS
    assert {k: f.param for k, f in schema.CONTROLLER["supervisor"].fields.items()} == SUPERVISOR
    assert all(schema.CONTROLLER[k].param is spec for k, spec in EXCITE.items())
    # The constructor's defaults are the declarations' (one place for each).
    signature = inspect.signature(ExcitationController).parameters
    assert all(signature[k].default == spec.default for k, spec in EXCITE_CONTROLLER.items())


EMULATOR = params_of(EmulatorOptions)


@pytest.mark.parametrize("name", sorted(EMULATOR))
def test_every_emulator_option_is_refused_alike_by_the_library_and_its_flag(name, tmp_path,
                                                                             capsys):
    spec = EMULATOR[name]
    bad = _bad_value(spec)
    library = _error(lambda: EmulatorOptions(**{name: bad}))
    assert library.parameter == f"emulator.{name}" and FLAG_HELP[name] == spec.doc
    if spec.kind not in ("real", "integer"):
        return  # argparse itself refuses a bad choice, a non-flag boolean or types a path
    flag = "--" + name.replace("_", "-")
    # Refused before the device starts: no link is made.
    assert main(["rig-emulator", "--link", str(tmp_path / "rig"), f"{flag}={bad}"]) == 2
    assert capsys.readouterr().err.strip() == f"ftsmc: error: {library}"
    assert not (tmp_path / "rig").exists()


CALIBRATION = params_of(Calibration)


@pytest.mark.parametrize("name", sorted(CALIBRATION))
def test_every_calibration_value_is_refused_alike_by_the_class_and_the_file(name):
    spec = CALIBRATION[name]
    bad = _bad_value(spec)
    tables = EmulatorOptions().calibration_dict()
    tables["cart_encoder"] = {"counts_per_m": 2048 / (2 * math.pi * 0.01)}  # a linear scale
    section, key = spec.key.split(".")
    tables[section][key] = bad
    flat = {"pole_counts_per_rev": 4096, "cart_counts_per_m": 1e4, name: bad}
    library = _error(lambda: Calibration(**flat))
    from_file = _error(lambda: load_calibration(tables))
    assert library.parameter == f"calibration.{spec.key}" and str(from_file) == str(library)


REFERENCE_KEYS = [(kind, name) for kind, cls in REFERENCES.items() for name in params_of(cls)]


@pytest.mark.parametrize("kind, name", REFERENCE_KEYS, ids=[f"{k}.{n}" for k, n in REFERENCE_KEYS])
def test_every_reference_key_is_refused_alike_by_the_library_and_the_cli(kind, name):
    bad = _bad_value(params_of(REFERENCES[kind])[name])
    library = _error(lambda: REFERENCES[kind](**{name: bad}))
    by_name = _error(lambda: make_reference(kind, **{name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("vdp"), [
        f'reference={{kind = "{kind}", {name} = {_toml(bad)}}}'])))
    assert library.parameter == f"reference.{name}" and str(by_name) == str(cli) == str(library)
    assert schema.REFERENCE[name].param is params_of(REFERENCES[kind])[name]


DISTURBANCE_KEYS = [(kind, name) for kind, cls in DISTURBANCES.items() for name in params_of(cls)]


@pytest.mark.parametrize("kind, name", DISTURBANCE_KEYS,
                         ids=[f"{k}.{n}" for k, n in DISTURBANCE_KEYS])
def test_every_disturbance_key_is_refused_alike_by_the_library_and_the_cli(kind, name):
    spec = params_of(DISTURBANCES[kind])[name]
    bad = _bad_value(spec)
    library = _error(lambda: DISTURBANCES[kind](**{name: bad}))
    by_spec = _error(lambda: make_disturbance({"kind": kind, name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("vdp"), [
        f'plant_options.disturbance={{kind = "{kind}", {name} = {_toml(bad)}}}'])))
    assert library.parameter == f"disturbance.{name}" and str(by_spec) == str(library)
    assert str(cli) == f"plant_options.{library}"
    assert schema.DISTURBANCE_OPTIONS[kind][name].param is spec


# The laws and baselines take their keywords from one declaration each (ftsmc.laws,
# ftsmc.baselines): the library names the law ("smc.lam"), the scenario the key
# ("controller.lam"); the constraint and the value are the same sentence.
CONTROLLER_KEYS = [("remark3", name) for name in LAW_PARAMS] + \
    [("smc", n) for n in ("lam", "k_s", "K", "Phi", "b_min")] + \
    [("ntsm", n) for n in ("beta", "p")] + [("lqr", "r_weight"), ("pd", "kp"), ("pd", "kd")]


@pytest.mark.parametrize("law, name", CONTROLLER_KEYS, ids=[f"{k}.{n}" for k, n in CONTROLLER_KEYS])
def test_every_law_keyword_is_refused_alike_by_the_library_and_the_cli(law, name):
    from ftsmc.factory import make_controller
    from ftsmc.models import VanDerPolModel

    spec = LAW_PARAMS.get(name) if law == "remark3" else BASELINE_PARAMS[name]
    bad = _bad_value(spec)
    others = {"pd": {"kp": 1.0, "kd": 1.0}}.get(law, {})
    library = _error(lambda: make_controller(law, VanDerPolModel(), ftsmc.envs.make("vdp"),
                                             **{**others, name: bad}))
    cli = _error(lambda: build(apply_overrides(load_scenario("vdp"), [
        f'controller.law="{law}"', *(f"controller.{k}={v}" for k, v in others.items()),
        f"controller.{name}={_toml(bad)}"])))
    assert cli.parameter == f"controller.{name}" and schema.CONTROLLER[name].param is spec
    assert library.parameter.endswith(f".{name}")
    assert str(cli).split(" ", 1)[1] == str(library).split(" ", 1)[1]
