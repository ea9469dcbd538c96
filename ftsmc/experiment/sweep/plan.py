"""The runs of a sweep, derived from the spec alone: seeds, Monte Carlo draws, grid points,
the parameter columns and the ``ftsmc run`` command that reproduces each run."""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from typing import Any

import numpy as np

from ftsmc.experiment.sweep.spec import FAMILY_AMPLITUDE, SweepSpec, toml_value


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: everything a worker needs, and nothing that depends on others."""

    index: int
    run_id: str
    sample: int
    controller: str
    seed: int
    params: tuple[tuple[str, Any], ...]
    overrides: tuple[str, ...]


def run_seed(spec_seed: int, sample: int) -> int:
    """The seed of sample ``sample``: ``SeedSequence(spec_seed, spawn_key=(sample,))``'s first
    32-bit word (a valid ``--seed``)."""
    ss = np.random.SeedSequence(spec_seed, spawn_key=(sample,))
    return int(ss.generate_state(1, np.uint32)[0])


def _draws(spec: SweepSpec, sample: int) -> dict[str, Any]:
    if spec.mode == "grid":
        axes = [p for p in spec.parameters if p.kind not in ("same_as",)]
        point = sample // spec.repeats
        values: dict[str, Any] = {}
        combo = _grid_point([p.grid() for p in axes], point)
        for p, v in zip(axes, combo, strict=True):
            values[p.key] = v
        out = {}
        for p in spec.parameters:
            out[p.key] = values[p.key] if p.kind != "same_as" else out[p.args]
        return out
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(sample, 1)))
    drawn: dict[str, Any] = {}
    for p in spec.parameters:
        drawn[p.key] = p.draw(rng, drawn)
    return drawn


def _grid_point(axes: list[list[Any]], index: int) -> tuple:
    out = []
    for values in reversed(axes):
        index, j = divmod(index, len(values))
        out.append(values[j])
    return tuple(reversed(out))


def n_samples(spec: SweepSpec) -> int:
    """Samples of the study (each is run once per controller)."""
    if spec.mode == "grid":
        points = 1
        for p in spec.parameters:
            if p.kind != "same_as":
                points *= len(p.grid())
        return points * spec.repeats
    return spec.samples


def plan_runs(spec: SweepSpec) -> list[RunSpec]:
    """Every run of the study, in order: sample by sample, each under every controller (paired:
    the same draws and seed for every controller)."""
    runs = []
    width = max(5, len(str(n_samples(spec) - 1)))
    for sample in range(n_samples(spec)):
        values = _draws(spec, sample)
        seed = run_seed(spec.seed, sample)
        param_sets = tuple(f"{k}={toml_value(v)}" for k, v in values.items())
        columns = list(values.items())
        for p in spec.parameters:
            if p.kind == "family":
                family, amplitude = _family_columns(values[p.key])
                columns += [(f"{p.key}.family", family), (f"{p.key}.amplitude", amplitude)]
        for label, ctrl_sets in spec.controllers:
            runs.append(RunSpec(len(runs), f"{sample:0{width}d}-{label}", sample, label, seed,
                                tuple(columns), ctrl_sets + param_sets))
    return runs


def _family_columns(value) -> tuple[str, float]:
    """``(family, amplitude)`` of a drawn disturbance (``"none"`` has amplitude 0)."""
    if isinstance(value, dict):
        kind = value["kind"]
        return kind, float(value.get(FAMILY_AMPLITUDE.get(kind, "amplitude"), 0.0))
    return str(value), 0.0


def parameter_columns(spec: SweepSpec) -> list[str]:
    """The table's parameter columns: each varied key, and for a disturbance family its
    ``.family`` and ``.amplitude``."""
    out = []
    for p in spec.parameters:
        out.append(p.key)
        if p.kind == "family":
            out += [f"{p.key}.family", f"{p.key}.amplitude"]
    return out


def command_line(spec: SweepSpec, run: RunSpec) -> str:
    """The ``ftsmc run`` command that reproduces ``run``."""
    args = ["ftsmc", "run", spec.scenario, "--seed", str(run.seed)]
    if spec.duration_s is not None:
        args += ["--duration", repr(spec.duration_s)]
    for item in run.overrides:
        args += ["--set", item]
    return shlex.join(args)
