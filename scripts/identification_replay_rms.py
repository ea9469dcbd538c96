"""Why the replay RMS of the pole on the noise-free perturbed rig rose (docs/identification.md).

The study's rig (``scripts/identification_study.py``: pole x1.3 mass, x0.92 length, 0.8 N Coulomb
friction, 3 ms delay, no noise, exact positions) is identified three ways from the same 20 s
excitation log:

* ``before``: the start velocities from 31 ms cubic Savitzky-Golay windows, the cart's replay
  error fitted as it is (the fit before the coarse-encoder changes);
* ``windows``: the present windows (cart 61 ms, pole 101 ms, order 5), the start state as read;
* ``now``: the present windows and each chunk's start state projected out of the objective
  (``fit.without_start_state_error``), the fit ``ftsmc identify`` runs.

For each it prints the replay RMS as replayed (the start state's errors included, the figure the
page quotes) and with each chunk's part along its start-state sensitivities taken out, and the
errors of the identified values.

    python scripts/identification_replay_rms.py --out runs/identification_rms

Writes ``OUT/replay_rms.json`` and ``OUT/replay_rms.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

import identification_study as study  # this folder's perturbed-rig study

from ftsmc.experiment.fileio import jsonable
from ftsmc.experiment.identification import fit as fit_module
from ftsmc.experiment.identification.fit import FitOptions
from ftsmc.experiment.identification.identify import _fit_spec
from ftsmc.experiment.identification.logdata import read_log

#: (label, cart window, pole window, start state projected out)
VARIANTS = (("before", (0.031, 3), (0.031, 3), False),
            ("windows", fit_module.CART_VELOCITY_WINDOW, fit_module.POLE_VELOCITY_WINDOW, False),
            ("now", fit_module.CART_VELOCITY_WINDOW, fit_module.POLE_VELOCITY_WINDOW, True))


@contextlib.contextmanager
def variant(cart_window, pole_window, project: bool):
    """The fit module with these start-velocity windows, with or without the start-state
    projection (restored on exit)."""
    saved = (fit_module.CART_VELOCITY_WINDOW, fit_module.POLE_VELOCITY_WINDOW,
             fit_module.without_start_state_error)
    fit_module.CART_VELOCITY_WINDOW, fit_module.POLE_VELOCITY_WINDOW = cart_window, pole_window
    if not project:
        fit_module.without_start_state_error = lambda residual, basis: residual
    try:
        yield
    finally:
        (fit_module.CART_VELOCITY_WINDOW, fit_module.POLE_VELOCITY_WINDOW,
         fit_module.without_start_state_error) = saved


def one_fit(log, cart_window, pole_window, project: bool) -> dict:
    """Fit ``log`` in one variant; the replay RMS as replayed and with the start state's part
    taken out."""
    with variant(cart_window, pole_window, project):
        result = fit_module.fit([log], _fit_spec(log.dt_s), FitOptions(progress=False))
    errors = {k: 100.0 * (result.values[k] / v - 1.0) for k, v in study.TRUTH.items()}
    # After the variant: the start state's part is taken out in every variant alike.
    removed = result.problem.rms(result.opt_params, start_state_removed=True)
    return {"rms": result.rms, "rms_start_state_removed": removed,
            "error_pct": errors, "iterations": result.iterations, "stopped": result.stopped}


def markdown(report: dict) -> str:
    lines = ["| start velocities | start state | replay x / theta RMS | the same, start state's "
             "part removed "
             "| pole mass / length / friction / delay error |", "|---|---|---|---|---|"]
    for label, cart, pole, project in VARIANTS:
        r = report[label]
        e = r["error_pct"]
        lines.append(
            f"| cart {1000 * cart[0]:.0f} ms order {cart[1]}, pole {1000 * pole[0]:.0f} ms "
            f"order {pole[1]} | {'projected out' if project else 'as read'} | "
            f"{1000 * r['rms']['x_rms_m']:.3f} mm / {1000 * r['rms']['theta_rms_rad']:.2f} mrad | "
            f"{1000 * r['rms_start_state_removed']['x_rms_m']:.3f} mm / "
            f"{1000 * r['rms_start_state_removed']['theta_rms_rad']:.2f} mrad | "
            f"{e['pole_mass_kg']:+.2f} / {e['pole_length_m']:+.2f} / {e['cart_friction_n']:+.2f} / "
            f"{e['delay_s']:+.2f} % |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/identification_rms", help="output folder")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    study.record(out / "excite.mcap", seed=0, controller_seed=0)
    log = read_log(out / "excite.mcap")
    report = {label: one_fit(log, cart, pole, project)
              for label, cart, pole, project in VARIANTS}
    (out / "replay_rms.json").write_text(json.dumps(jsonable(report), indent=2) + "\n")
    text = markdown(report)
    (out / "replay_rms.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
