"""The models of a batch's rigs: :func:`run_each_on_its_model` gives each simulation of a
:class:`mujoco.batch.Batch` its own compiled model's numbers, from the fields in which the
models differ (:func:`differing_fields`)."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco import batch as mj_batch

from ftsmc.errors import ConfigError
from ftsmc.params import names_where

from .rig_options import GROUPS

__all__ = ["SHARED_OPTIONS", "check_compatible", "differing_fields", "model_field",
           "run_each_on_its_model"]

#: The rig options every rig of a batch shares (declared ``per_rig=False``); every other
#: option may differ from rig to rig.
SHARED_OPTIONS = names_where(GROUPS, lambda p: not p.per_rig)


def model_field(model: mujoco.MjModel, name: str):
    return np.asarray(getattr(model.opt, name[4:])) if name.startswith("opt.") else \
        getattr(model, name)


def differing_fields(models: Sequence[mujoco.MjModel]) -> list[str]:
    """The MjModel arrays and MjOption fields in which any model's bytes differ from the
    first's (bytes, so that a different nan or a signed zero counts as different too)."""
    first = models[0]
    names = [a for a in dir(first) if not a.startswith("_")
             and isinstance(getattr(first, a), np.ndarray)]
    names += [f"opt.{a}" for a in dir(first.opt) if not a.startswith("_")
              and not callable(getattr(first.opt, a))]
    differing = []
    for name in names:
        ref = model_field(first, name).tobytes()
        if any(model_field(m, name).tobytes() != ref for m in models[1:]):
            differing.append(name)
    return differing


def run_each_on_its_model(batch: mj_batch.Batch, models: Sequence[mujoco.MjModel]
                          ) -> tuple[str, ...]:
    """Make simulation ``i`` of ``batch`` (built on ``models[0]``) run on ``models[i]``.

    The fields in which the models differ (a cart-mass sweep: the masses, inertias and the
    constants MuJoCo derives from them, 7 fields) become per-simulation values of the batch's one
    model (``Batch.expand``), copied from each compiled model, so every simulation reads exactly
    its own model's numbers and the states are bit for bit those of ``Batch.set_models``. Why
    not ``set_models``: 256 whole models are 256 copies of everything else that each step reads
    in turn, and with the smaller working set the closed loop at N = 256 was faster in 8 of 9
    alternating pairs (two probes, ``paper-track``; median 216,629 -> 251,874 env-steps/s in
    the second). If a differing field cannot be given per simulation
    (meshes, textures), the simulations run on the models themselves. Returns the expanded
    field names (empty when the models are used as they are)."""
    models = list(models)
    differing = differing_fields(models)
    if not set(differing) <= mj_batch.MODEL_FIELDS:
        batch.set_models(models)
        return ()
    for name in differing:
        values = batch.expand(name)
        for i, model in enumerate(models):
            values[i] = model_field(model, name)
    return tuple(differing)


def _layout(env) -> tuple[int, ...]:
    m = env.mj_model
    return (mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION), m.nq, m.nv, m.na,
            m.nu)


def check_compatible(envs: list) -> None:
    """Every rig shares the first one's :data:`SHARED_OPTIONS` (control period, substeps),
    layout and addresses."""
    first = envs[0]
    mine = first.options.as_kwargs()
    for e in envs:
        theirs = e.options.as_kwargs()
        for what, a, b in (
                *((name, theirs[name], mine[name]) for name in SHARED_OPTIONS),
                ("model layout (state size, nq, nv, na, nu)", _layout(e), _layout(first)),
                ("joint addresses", e.rig_physics.addresses, first.rig_physics.addresses)):
            if a != b:
                raise ConfigError(f"batch.envs {what}", f"the same for every rig ({b})", a)
