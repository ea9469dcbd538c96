"""``identify``: logs in, calibrated rig out (the library entry point of ``ftsmc identify``)."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from ftsmc.errors import ConfigError

from .fit import FitOptions, FitResult, Problem, fit
from .logdata import RunLog, read_log
from .outputs import check_outputs, replay_metrics, write_outputs

__all__ = ["Identification", "identify"]


@dataclass
class Identification:
    """The fit, the held-out replay errors (or ``None``) and the files written."""

    result: FitResult
    validation: dict | None
    paths: dict[str, Path]


def identify(logs: list[str | PathLike], out: str | PathLike, *,
             validate: list[str | PathLike] | None = None, options: FitOptions | None = None,
             calibration: str | PathLike | None = None, command: str = "ftsmc identify",
             on_phase: Callable[[str], None] | None = None) -> Identification:
    """Fit the rig to ``logs``, replay ``validate`` logs, write the outputs into ``out``.

    ``calibration`` is the calibration the logs were recorded with (default: the one a
    hardware log names, else the reference rig's); the written ``calibration.toml`` corrects it.
    ``on_phase`` is told each phase as it begins (default: one line on stderr when
    ``options.progress`` and stderr is a terminal, nothing otherwise): reading the logs, the
    fit (its own bar counts the iterations), the held-out replay, the outputs.
    """
    if not logs:
        raise ConfigError("LOG", "at least one MCAP log", logs)
    options = options or FitOptions()
    # The outputs first: a link, a device or an input among them is refused before the fit.
    check_outputs(Path(out), [*logs, *(validate or []),
                              *([] if calibration is None else [calibration])])
    phase = on_phase or _phase_printer(options.progress)
    phase(f"reading {len(logs)} log{'s' if len(logs) != 1 else ''}")
    runs = [read_log(p) for p in logs]
    dts = {round(r.dt_s, 12) for r in runs}
    if len(dts) != 1:
        raise ConfigError("LOG", "logs with one control period", sorted(dts))
    spec = _fit_spec(runs[0].dt_s)
    phase("fitting: the equation-error start, then the iterations")
    result = fit(runs, spec, options)
    validation, vproblem = None, None
    if validate:
        phase(f"replaying {len(validate)} held-out log{'s' if len(validate) != 1 else ''}")
        held_out = [read_log(p) for p in validate]
        vproblem = Problem("held-out", _fit_spec(runs[0].dt_s), held_out, options.chunk_s,
                           options.skip_s, result.problem.scales, result.problem.fixed)
        validation = {"logs": [r.path for r in held_out], **replay_metrics(vproblem, result)}
    phase(f"writing the outputs into {out}")
    paths = write_outputs(Path(out), result, logs=runs, calibration=_calibration(calibration,
                                                                                   runs[0]),
                          rail_half_travel_m=_rail(runs[0]), validation=validation,
                          validation_problem=vproblem, command=command)
    return Identification(result, validation, paths)


def _phase_printer(progress: bool) -> Callable[[str], None]:
    """One ``identify: PHASE`` line on stderr per phase, on a terminal only (scripts and
    ``--no-progress`` get clean output)."""
    if not (progress and sys.stderr.isatty()):
        return lambda _text: None
    return lambda text: print(f"identify: {text}", file=sys.stderr, flush=True)


def _fit_spec(dt_s: float):
    from ftsmc.envs.mujoco_rig import rig_spec

    # No rail limits and no force limit in the fit: the logged force is what was applied, and
    # the excitation keeps the cart off the stops.
    return rig_spec(rail="unlimited", timestep_s=dt_s, force_limit_n=math.inf,
                    integrator="Euler")


def _calibration(path, run: RunLog):
    from ftsmc.envs.hardware.calibration import load_calibration

    if path is None:
        path = run.config.get("plant_options", {}).get("calibration")
        if path is not None and not Path(path).is_file():
            raise ConfigError("--calibration", f"the calibration the log {run.path} names "
                              "(not found: pass it)", path)
    return load_calibration(path)


def _rail(run: RunLog) -> float | None:
    options = run.config.get("plant_options", {})
    value = options.get("rail_half_travel_m")
    return float(value) if isinstance(value, (int, float)) else None
