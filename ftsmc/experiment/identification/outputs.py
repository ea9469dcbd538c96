"""What ``ftsmc identify`` writes: the calibrated MJCF, the hardware calibration, the scenario
fragments, the JSON record and the HTML report.

* ``rig.xml``: ``models/cart_pendulum.xml`` with the identified masses, pole length (rod),
  friction and damping; the MuJoCo backend takes it as ``plant_options.model_xml``.
* ``calibration.toml``: the hardware adapter's file (``envs/hardware/calibration.py``): the log's
  calibration (or the reference rig's) with the motor's full scale and dead band corrected by the
  fitted motor map, and the identified ``[model]`` (the adapter's nominal parameters).
* ``nominal.toml``: a scenario file (``base = "swingup"``) whose ``[nominal]`` table sets the
  controller's nominal model (Eq. 42 and the swing-up's energy) from the fit, and whose
  ``[controller.supervisor]`` table sets the swing-up's friction compensation to the identified
  Coulomb friction (any base with the ``supervisor`` controller: swingup, balance, track).
* ``twin.toml``: the same plus the calibrated MuJoCo rig and the identified delay: the
  simulated twin of the identified rig.
* ``identified.json``: every value with its unit and 95 % interval, the fit statistics, the
  replay errors on training and held-out data.
* ``report.html``: ``mujoco.sysid.default_report`` (parameters, signals per training chunk,
  intervals, covariance, optimisation trace) with a held-out replay section added.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mujoco import sysid

from ftsmc.experiment.fileio import jsonable

from .fit import FitResult, Problem
from .parameters import BY_NAME, apply_physical, derived_quantities

__all__ = ["calibration_tables", "motor_map_to_calibration", "replay_metrics", "rig_xml",
           "write_outputs"]

_NOMINAL_KEYS = ("cart_mass_kg", "pole_mass_kg", "pole_length_m")


def rig_xml(values: dict[str, float], rail_half_travel_m: float | None) -> str:
    """The calibrated MJCF (finite rail, the stock file's everything else)."""
    from ftsmc.envs.mujoco_rig import rig_spec

    spec = apply_physical(rig_spec(rail="finite", rail_half_travel_m=rail_half_travel_m), values)
    fromto = {g.name: [float(x) for x in g.fromto] for g in spec.geoms
              if g.name and np.all(np.isfinite(g.fromto))}
    return _restore_fromto(spec.to_xml(), fromto)


def _restore_fromto(xml: str, fromto: dict[str, list[float]]) -> str:
    """``MjSpec.to_xml`` writes capsules and cylinders as ``pos``/``quat``/``size``; put their
    ``fromto`` back, so the file edits like ``cart_pendulum.xml`` (the rig rescales the pole by
    its ``fromto``)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    for geom in root.iter("geom"):
        name = geom.get("name")
        if name in fromto:
            for key in ("pos", "quat"):
                geom.attrib.pop(key, None)
            if "size" in geom.attrib:
                geom.set("size", geom.get("size").split()[0])
            geom.set("fromto", " ".join(f"{x:.12g}" for x in fromto[name]))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def motor_map_to_calibration(gain: float, deadband_n: float, newtons_per_full_scale: float,
                             deadband_fraction: float) -> tuple[float, float]:
    """New ``(newtons_per_full_scale, deadband_fraction)`` from the fitted motor map.

    The log's commands ``F`` were sent through the old map ``f = sign(F) (d0 + (1 - d0) |F| /
    F0)``; the fit says the rig applied ``g sign(F) max(|F| - delta, 0)``. In terms of ``f`` the
    force is zero up to ``d = d0 + delta (1 - d0) / F0`` and grows with slope ``g F0 / (1 - d0)``
    beyond, which the new map states as ``F_fs = g F0 (1 - d) / (1 - d0)`` with dead band ``d``.
    """
    d0, f0 = deadband_fraction, newtons_per_full_scale
    d = d0 + deadband_n * (1.0 - d0) / f0
    return gain * f0 * (1.0 - d) / (1.0 - d0), d


def calibration_tables(calibration, values: dict[str, float]) -> dict[str, dict]:
    """The tables of the calibration file for the identified rig, from the log's calibration."""
    fs, d = motor_map_to_calibration(values["force_gain"], values["force_deadband_n"],
                                     calibration.newtons_per_full_scale,
                                     calibration.deadband_fraction)
    tables: dict[str, dict] = {}
    if calibration.device_id is not None:
        tables["device"] = {"id": calibration.device_id}
    tables["pole_encoder"] = {"counts_per_rev": calibration.pole_counts_per_rev,
                              "reference_counts": calibration.pole_reference_counts,
                              "reference_rad": calibration.pole_reference_rad}
    cart = {"counts_per_m": calibration.cart_counts_per_m,
            "reference_counts": calibration.cart_reference_counts,
            "reference_m": calibration.cart_reference_m}
    if calibration.cart_counts_per_rev:
        cart["counts_per_rev"] = calibration.cart_counts_per_rev
    tables["cart_encoder"] = cart
    tables["motor"] = {"newtons_per_full_scale": fs, "deadband_fraction": d,
                       "max_force_n": min(calibration.max_force_n, fs * (1.0 - d))}
    tables["limits"] = {"end_stop_m": calibration.end_stop_m,
                        "soft_rail_limit_m": calibration.soft_rail_limit_m}
    tables["model"] = {k: values[k] for k in _NOMINAL_KEYS} | {"gravity_m_s2": 9.8}
    return tables


def _toml(tables: dict[str, dict], header: list[str], top: dict | None = None) -> str:
    lines = [f"# {line}" if line else "#" for line in header]
    for key, value in (top or {}).items():
        lines.append(f"{key} = {_toml_value(value)}")
    for name, table in tables.items():
        lines += ["", f"[{name}]"]
        lines += [f"{key} = {_toml_value(value)}" for key, value in table.items()]
    return "\n".join(lines) + "\n"


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(float(value)) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    return json.dumps(str(value))


def _interval_lines(result: FitResult) -> list[str]:
    out = []
    for name in result.free:
        p = BY_NAME[name]
        out.append(f"  {name} = {result.values[name]:.6g} +- {result.intervals[name]:.3g} "
                   f"{p.unit} (95 %)")
    return out


def _write(path: Path, text: str) -> None:
    """``path.write_text(text)``, but whole (a temporary file renamed) and never through a
    link."""
    from ftsmc.io.output_paths import write_text_atomic

    write_text_atomic(path, text, path.name)


#: The files of :func:`write_outputs`, by kind.
OUTPUT_NAMES = {"rig": "rig.xml", "calibration": "calibration.toml", "nominal": "nominal.toml",
                "twin": "twin.toml", "json": "identified.json", "report": "report.html"}


def check_outputs(out: Path, inputs: list) -> dict[str, Path]:
    """The output paths in ``out``, each checked before the fit starts: not a link, a folder
    or a device, and not one of the ``inputs`` (the logs, the calibration)."""
    from ftsmc.io.output_paths import check_output_file

    if out.exists() and not out.is_dir():
        from ftsmc.errors import ConfigError

        raise ConfigError("--out", "a folder (this path is a file)", str(out))
    others = [("an input", p) for p in inputs]
    return {kind: check_output_file(out / name, f"--out: {name}", others)
            for kind, name in OUTPUT_NAMES.items()}


def write_outputs(out: Path, result: FitResult, *, logs: list, calibration,
                  rail_half_travel_m: float | None, validation: dict | None,
                  validation_problem: Problem | None, command: str) -> dict[str, Path]:
    """Write every output file into ``out`` (each whole, through a temporary file, never
    through a link); returns their paths by kind."""
    out.mkdir(parents=True, exist_ok=True)
    v = result.values
    paths = check_outputs(out, [log.path for log in logs])
    header = [f"Written by `{command}`.", "Identified values (95 % intervals):",
              *_interval_lines(result)]
    comment = "\n".join(["<!--", *[line.replace("--", "- -") for line in header], "-->", ""])
    _write(paths["rig"], comment + rig_xml(v, rail_half_travel_m))
    tables = calibration_tables(calibration, v)
    _write(paths["calibration"], _toml(tables, header + [
        f"Motor: force offset {v['force_offset_n']:.4g} N (no calibration key: keep the driver "
        "zeroed)."]))
    nominal = {"nominal": {k: v[k] for k in _NOMINAL_KEYS} | {"gravity_m_s2": 9.8},
               "controller.supervisor": {"cart_friction_n": v["cart_friction_n"]}}
    _write(paths["nominal"], _toml(nominal, header + [
        "The controller's nominal model (Eq. 42, swing-up energy) and the swing-up's friction",
        "compensation from the fit; `base` may be any scenario with the supervisor controller."],
        top={"base": "swingup"}))
    dt = logs[0].dt_s
    twin = nominal | {"plant_options": {
        "model_xml": str(paths["rig"].resolve()),
        "measurement_delay_steps": int(round(v["delay_s"] / dt))}}
    _write(paths["twin"], _toml(twin, header + [
        "The simulated twin of the identified rig: calibrated MJCF, identified delay, nominal "
        "model from the fit."], top={"base": "swingup"}))
    record = {
        "command": command,
        "logs": [log.path for log in logs],
        "control_period_s": dt,
        "parameters": {name: {"value": v[name], "unit": BY_NAME[name].unit,
                              "fitted": name in result.free,
                              "interval_95": result.intervals.get(name),
                              "start": result.start[name], "meaning": BY_NAME[name].meaning}
                       for name in BY_NAME},
        "derived": derived_quantities(v),
        "delay_steps": v["delay_s"] / dt,
        "calibration": tables,
        "fit": {"iterations": result.iterations, "elapsed_s": result.elapsed_s,
                "stopped": result.stopped, "cost_start": result.cost_start,
                "cost": result.cost, "replay_rms_start": result.rms_start,
                "replay_rms": result.rms, "chunks": len(result.problem.chunks),
                "delay_grid": result.delay_grid,
                "start_velocities": result.problem.start_velocities},
        "validation": validation,
    }
    _write(paths["json"], json.dumps(jsonable(record), indent=2) + "\n")
    _report(paths["report"], result, validation_problem)
    return paths


#: Training chunks shown one by one in the report (each is a plot).
REPORT_CHUNKS = 6


def _report(path: Path, result: FitResult, validation_problem: Problem | None) -> None:
    problem = result.problem
    sequences, residual_fn = problem.subset(REPORT_CHUNKS)
    rb = sysid.default_report(
        models_sequences=[sequences], initial_params=result.initial_params,
        opt_params=result.opt_params, residual_fn=residual_fn,
        opt_result=result.opt_result, title="ftsmc identify", save_path=None,
        build_model=problem.build_model, generate_videos=False)
    from mujoco.sysid.report.sections.signals import SignalReport

    model = problem.build_model(result.opt_params, problem.spec)
    residuals = {"training": _residual(_replays(problem, result))}
    if validation_problem is not None:
        series = _replays(validation_problem, result)
        rb.add_section(SignalReport("Held-out data: replay of the start and the identified "
                                    "models", model, ts_dict=series, anchor="held_out",
                                    max_datapoints=2000, collapsible=False))
        residuals["held-out"] = _residual(series)
    rb.add_section(SignalReport("Residuals: measured minus identified replay (every chunk)",
                                model, ts_dict=residuals, anchor="residuals",
                                max_datapoints=2000, collapsible=False))
    rb.save(str(path))


def _residual(series: dict[str, sysid.TimeSeries]) -> sysid.TimeSeries:
    measured, fitted = series["measured"], series["identified"]
    return sysid.TimeSeries(measured.times, measured.data - fitted.data, measured.signal_mapping)


def _replays(problem: Problem, result: FitResult) -> dict[str, sysid.TimeSeries]:
    """Measured and replayed held-out signals, chunks joined in time."""
    out = {}
    for label, params in (("start model", result.initial_params),
                          ("identified", result.opt_params)):
        _, preds, records = problem.residual_fn(params.as_vector(), params,
                                                return_pred_all=True)
        if "measured" not in out:
            out["measured"] = _join(records)
        out[label] = _join(preds)
    return out


def _join(series: list) -> sysid.TimeSeries:
    # One entry per chunk, each a list with one series per model evaluated.
    series = [s[0] if isinstance(s, list) else s for s in series]
    return sysid.TimeSeries(np.concatenate([s.times for s in series]),
                            np.concatenate([s.data for s in series]), series[0].signal_mapping)


def replay_metrics(problem: Problem, result: FitResult) -> dict:
    """Replay errors of the start and the identified models on ``problem``'s data."""
    return {"replay_rms_start": problem.rms(result.initial_params),
            "replay_rms": problem.rms(result.opt_params), "chunks": len(problem.chunks)}
