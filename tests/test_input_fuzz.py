"""Fuzzers of what a careless user hands the command line: sweep and tune specs of any shape,
and output paths that are inputs, other outputs, FIFOs, folders, devices or links. Whatever
comes in, the answer is a spec or one ConfigError line (exit 2), never a traceback, a hang or a
changed input."""

import os
import stat
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ftsmc.cli.main import main
from ftsmc.errors import ConfigError
from ftsmc.experiment.sweep import load_spec
from ftsmc.experiment.tune import load_tune_spec

#: TOML values: what tomllib can hand a spec reader (no None in TOML).
SCALARS = st.one_of(st.booleans(), st.integers(-10**12, 10**12),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12)
#: Keys a spec's parameters table may name, valid and not.
PARAMETER_KEYS = st.sampled_from(["gains.kappa", "gains.c1", "gains.chi0",
                                  "plant_options.x0", "plant_options.disturbance",
                                  "controller.law", "nominal.cart_mass_kg", "bogus.key", "gains"])
DISTRIBUTION = st.fixed_dictionaries({}, optional={
    "uniform": VALUES, "loguniform": VALUES, "normal": VALUES, "integers": VALUES,
    "values": VALUES, "choice": VALUES, "same_as": VALUES, "family": VALUES, "clip": VALUES,
    "amplitude": VALUES})
PARAMETERS = st.dictionaries(PARAMETER_KEYS, st.one_of(VALUES, DISTRIBUTION), max_size=3)
COMMON = {"name": VALUES,
          "seed": VALUES, "duration_s": VALUES, "parameters": st.one_of(PARAMETERS, VALUES),
          "success": VALUES, "description": VALUES}
SWEEP = st.fixed_dictionaries({"scenario": st.sampled_from(["vdp", "duffing"])}, optional={
    **COMMON, "mode": st.sampled_from(["grid", "monte-carlo", "random"]), "samples": VALUES,
    "repeats": VALUES, "batch_size": VALUES, "engine": VALUES, "plots": VALUES,
    "controllers": st.one_of(VALUES, st.dictionaries(st.text(max_size=6), st.dictionaries(
        PARAMETER_KEYS, VALUES, max_size=2), max_size=2)), "bogus": VALUES})
TUNE = st.fixed_dictionaries({"scenario": st.just("vdp"), "search": st.one_of(
    VALUES, st.dictionaries(st.sampled_from(["kappa", "c1", "gamma1", "bogus"]), VALUES,
                            max_size=2))}, optional={
    **COMMON, "held_out_seed": VALUES, "train_samples": VALUES, "held_out_samples": VALUES,
    "objective": st.one_of(VALUES, st.dictionaries(st.sampled_from(
        ["itae_e1", "isv", "failure", "bogus"]), VALUES, max_size=2)),
    "optimizer": st.one_of(VALUES, st.dictionaries(st.sampled_from(
        ["maxiter", "popsize", "tol", "atol", "mutation", "recombination", "init", "x"]),
        VALUES, max_size=3))})


def _spec_or_one_line(load, data):
    try:
        load(data)
    except ConfigError as exc:
        text = str(exc)
        assert "\n" not in text and " must satisfy " in text, text


@given(SWEEP)
def test_any_sweep_spec_is_a_spec_or_one_config_error(data):
    _spec_or_one_line(load_spec, data)


@given(TUNE)
# a search key with a newline: the message named it raw and took two lines
@example({"scenario": "vdp", "search": {"\n": False}})
def test_any_tune_spec_is_a_spec_or_one_config_error(data):
    _spec_or_one_line(load_tune_spec, data)


# -- paths --------------------------------------------------------------------------------

#: The kinds of path a careless user gives as an output.
KINDS = ("the input", "a FIFO", "a folder", "a device", "a link to the input",
         "a dangling link", "new, deep", "a file in a file")


@pytest.fixture(scope="module")
def a_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("log") / "run"
    assert main(["run", "vdp", "--duration", "0.2", "--no-progress", "--out", str(out)]) == 0
    return out / "run.mcap"


def _make(kind: str, where: Path, log: Path) -> Path:
    where.mkdir(parents=True, exist_ok=True)
    path = where / "target"
    if kind == "the input":
        return log
    if kind == "a FIFO":
        os.mkfifo(path)
    elif kind == "a folder":
        path.mkdir()
    elif kind == "a device":
        return Path(os.devnull)
    elif kind == "a link to the input":
        path.symlink_to(log)
    elif kind == "a dangling link":
        path.symlink_to(where / "nowhere")
    elif kind == "new, deep":
        return where / "a" / "b" / "out.x"
    elif kind == "a file in a file":
        path.write_text("x")
        return path / "inside"
    return path


def _snapshot(path: Path):
    try:
        st_ = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    body = path.read_bytes() if stat.S_ISREG(st_.st_mode) else None
    return stat.S_IFMT(st_.st_mode), body


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(KINDS), command=st.sampled_from(["recover", "view", "rerun-save",
                                                            "run --out", "sweep --out"]))
def test_any_output_path_is_written_whole_or_refused_in_one_line(a_log, tmp_path_factory,
                                                                 capsys, kind, command):
    where = tmp_path_factory.mktemp("fuzz")
    target = _make(kind, where, a_log)
    run_out = where / "run"
    if command == "rerun-save" and kind == "the input":
        target = run_out / "run.mcap"  # the run's own log is the input of its recording
    log_before = a_log.read_bytes()
    before = _snapshot(target)
    spec = where / "spec.toml"
    spec.write_text('scenario = "vdp"\nsamples = 1\nduration_s = 0.1\n')
    argv = {"recover": ["log", "recover", str(a_log), str(target)],
            "view": ["view", str(a_log), "--save", str(target)],
            "rerun-save": ["run", "vdp", "--duration", "0.1", "--no-progress", "--out",
                           str(run_out), "--rerun-save", str(target)],
            "run --out": ["run", "vdp", "--duration", "0.1", "--no-progress", "--out",
                          str(target)],
            "sweep --out": ["sweep", str(spec), "--out", str(target), "--executor", "serial",
                            "--no-progress", "--no-plots"]}[command]
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert a_log.read_bytes() == log_before  # the input never changes
    if code == 2:
        assert len(err) == 1 and " must satisfy " in err[0], err
        assert _snapshot(target) == before  # a refused output is left as it was
    else:
        # Written only where a plain path was given: a new one, or a folder for a run's or a
        # sweep's files; never through a link, onto a device, a FIFO or an input.
        assert code == 0, err
        assert kind == "new, deep" or (kind == "a folder" and command in (
            "run --out", "sweep --out")), (kind, command)
        assert target.is_dir() if command in ("run --out", "sweep --out") else \
            target.is_file()
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)
