"""What a run records about itself: the :class:`~ftsmc.io.RunInfo` of a built scenario (config,
gains, seed, model, scene geometry) and the ``ftsmc run`` command line that reruns it."""

from __future__ import annotations

import dataclasses
import shlex

from ftsmc.io import CartPoleGeometry, RunInfo

__all__ = ["rerun_command", "run_info"]


def _gains_record(controller) -> dict:
    law = getattr(controller, "law", controller)
    record = {}
    gains = getattr(law, "gains", None)
    if gains is not None and hasattr(gains, "to_dict"):
        record["ftsmc"] = gains.to_dict()
    sup = getattr(controller, "gains", None)
    if law is not controller and dataclasses.is_dataclass(sup):
        record["supervisor"] = dataclasses.asdict(sup)
    if not record:  # baselines: their constructor constants
        record["baseline"] = {k: v for k, v in vars(controller).items()
                              if isinstance(v, (int, float)) and not isinstance(v, bool)}
    return record


def rerun_command(scenario: str, overrides: list[str], duration_s: float, seed: int,
                  backend_args: list[str] = ()) -> str:
    """The ``ftsmc run`` command line that reproduces a run (resolved duration and seed)."""
    parts = ["ftsmc", "run", scenario]
    for item in overrides:
        parts += ["--set", item]
    # The short form where it reads back exactly, else repr (which always does).
    duration = f"{duration_s:g}" if float(f"{duration_s:g}") == duration_s else repr(
        float(duration_s))
    parts += ["--duration", duration, "--seed", str(seed), *backend_args]
    return shlex.join(parts)


def _geometry(env, params, model_xml: str | None) -> CartPoleGeometry:
    """Geometry of the 3D scene, from the model the run simulated.

    A MuJoCo run: everything from the compiled MJCF (:func:`ftsmc.io.urdf.geometry_from_mjcf`).
    Any other cart-pendulum (the analytic plant, a rig): the stock MJCF's drawing sizes with the
    plant's own pole length and masses.
    """
    from ftsmc.io.urdf import geometry_from_mjcf

    if model_xml is not None:
        return geometry_from_mjcf(model_xml)
    from ftsmc import mjcf_models as models

    stock = geometry_from_mjcf(models.model_path().read_text())
    if params is None:
        return stock
    return dataclasses.replace(stock, pole_length_m=params.pole_length_m,
                               cart_mass_kg=params.cart_mass_kg, pole_mass_kg=params.pole_mass_kg)


def _model_xml(env) -> str | None:
    """The plant's MJCF: its own kept copy (``model_xml()``), else its spec's, else None."""
    kept = getattr(env, "model_xml", None)
    if callable(kept):
        return kept()
    spec = getattr(env, "spec", None)
    return spec.to_xml() if spec is not None and hasattr(spec, "to_xml") else None


def run_info(built, config: dict, command: str | None = None) -> RunInfo:
    """The :class:`~ftsmc.io.RunInfo` of a built scenario: config, gains, seed, model, geometry,
    and the command line that reruns it."""
    from ftsmc.swingup import MODES

    env = built.env
    model_xml = _model_xml(env)
    geometry = None
    if "theta" in env.observation_spec():
        params = getattr(env, "params", None) or getattr(built.nominal_model, "params", None)
        geometry = _geometry(env, params, model_xml)
    return RunInfo.from_environment(
        built.name, config=config, gains=_gains_record(built.controller), seed=built.seed,
        model_xml=model_xml, geometry=geometry,
        mode_names=dict(MODES) if "mode" in built.controller.internal_fields else {},
        command=command, control_period_s=env.control_timestep())
