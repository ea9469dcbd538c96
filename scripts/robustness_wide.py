"""The wide box's part of docs/robustness.md (imported by ``scripts/robustness_report.py``).

Three measurements, each generated from runs:

* the estimator: the balance at 1024 counts per revolution with velocities from the counts,
  no delay and no lag, with the low-pass and with the observer (the true pole angle after the
  swing-up, from the rig's own diagnostics);
* the wide box (``examples/sweeps/robustness_wide.toml``) and its corners
  (``examples/sweeps/robustness_wide_corners.toml``);
* one-factor stress limits with the wide box's sensing and supervisor
  (``examples/sweeps/stress_wide/*.toml``).
"""

from __future__ import annotations

import math
import textwrap

import numpy as np

#: One-factor stress specs of the wide box: file, column, label, unit, the grid value the range
#: of >= 90 % success is grown from, and the wide box's own range of the factor.
STRESS_WIDE = (
    ("cart_mass", "plant_options.cart_mass_scale", "cart mass", "x nominal", 1.0, (0.6, 1.6)),
    ("pole_mass", "plant_options.pole_mass_scale", "pole mass", "x nominal", 1.0, (0.6, 1.8)),
    ("pole_length", "plant_options.pole_length_scale", "pole length", "x nominal", 1.0,
     (0.85, 1.15)),
    ("coulomb", "plant_options.cart_friction_n", "cart Coulomb friction", "N", 0.0, (0.0, 2.0)),
    ("force_limit", "plant_options.force_limit_n", "motor force limit", "N", 20.0, (12.0, 24.0)),
    ("lag", "plant_options.actuator_time_constant_s", "actuator lag", "s", 0.0, (0.0, 0.008)),
    ("delay", "plant_options.measurement_delay_steps", "measurement delay", "ms", 0, (0, 15)),
    ("encoder", "plant_options.pole_counts_per_rev", "pole encoder", "counts/rev", 4096,
     (1024, 4096)),
)

#: The estimator study: 1024 counts/rev on the pole and on the cart's 1 cm pulley, velocities
#: from the counts, no delay, no lag (the case the low-pass limit-cycles in).
COARSE = {"pole_counts_per_rev": 1024, "cart_counts_per_m": 1024 / (2 * math.pi * 0.01),
          "velocity_from_counts": True, "measurement_delay_steps": 0,
          "actuator_time_constant_s": 0.0}
ESTIMATOR_STARTS = (math.pi, 2.5, 3.8)
LIMIT_CYCLE_TEST = ("tests/test_swingup.py::"
                    "test_observer_keeps_a_1024_count_balance_out_of_the_low_pass_limit_cycle")
#: After this time [s] the balance is judged (every observer run is up by then).
SETTLED_AFTER_S = 6.0


class TrueAngle:
    """A sink keeping the rig's true pole angle per row (the logged angle is the measured one)."""

    def __init__(self, env):
        self.env, self.theta = env, []

    def start(self, fields, run_info):
        pass

    def log_row(self, row):
        self.theta.append(self.env.diagnostics()["theta_true"])

    def log_event(self, t, kind, detail):
        pass

    def finish(self, metrics):
        pass


def estimator_runs() -> list[dict]:
    """Each estimator from each start: the late amplitude of the true angle [rad] and of the
    force [N], and the swing-up time [s]."""
    from ftsmc.experiment import runner, scenarios
    from ftsmc.swingup import wrap_angle

    out = []
    for estimator in ("lowpass", "observer"):
        for theta0 in ESTIMATOR_STARTS:
            built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=12.0, seed=0,
                                    plant_overrides={**COARSE, "velocity_estimator": estimator,
                                                     "theta0": theta0})
            sink = TrueAngle(built.env)
            r = runner.run_closed_loop(built.env, built.controller, built.reference,
                                       state_keys=built.state_keys, duration_s=12.0,
                                       sinks=[sink])
            late = r["t"] > SETTLED_AFTER_S
            theta = np.array([wrap_angle(a) for a in sink.theta])
            out.append({"estimator": estimator, "theta0": theta0,
                        "theta_amplitude_rad": float(np.max(np.abs(theta[late]))),
                        "force_amplitude_n": float(np.max(np.abs(r["force_n"][late]))),
                        "swingup_time_s": float(r.summary["swingup_time_s"])})
    return out


def estimator_section(runs: list[dict]) -> str:
    lines = ["| velocity estimator (50 Hz) | start angle [rad] | true \\|theta\\| max after 6 s |"
             " \\|force\\| max after 6 s | swing-up time |", "|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['estimator']} | {r['theta0']:.2f} | {r['theta_amplitude_rad']:.4f}"
                     f" rad | {r['force_amplitude_n']:.1f} N | {r['swingup_time_s']:.2f} s |")
    return f"""## Velocity from coarse encoders

The rig estimates the rates from the counts (`velocity_from_counts`) with one of two estimators
(`velocity_estimator`, `envs/sensors.py`, the same code on the MuJoCo rig, the batch engine and
the hardware host): `lowpass`, the backward difference through a first-order low-pass (the
default), or `observer`, a critically damped alpha-beta observer of the constant-velocity model
(both poles of its error dynamics at `exp(-2 pi f_c dt)`; continuous-time the high-gain observer
`w^2 / (s + w)^2`). Both use `velocity_cutoff_hz` (50 Hz). The low-pass passes quantisation
noise above its cut-off at the gain `2 pi f_c`; the observer attenuates it by 40 dB per decade.
At 1024 counts per revolution (pole, and the cart on a 1 cm pulley), no delay and no lag, the
swing-up scenario from three starts (12 s runs):

{chr(10).join(lines)}

One count is {2 * math.pi / 1024:.4f} rad. `{LIMIT_CYCLE_TEST}` pins the bound (observer
below 0.01 rad, low-pass above 0.05 rad).

"""


def failure_counts(rows: list[dict], failure_mode) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in rows:
        if not r["success"]:
            counts[failure_mode(r)] = counts.get(failure_mode(r), 0) + 1
    return counts


def static_lean_lines(rows: list[dict]) -> str:
    """For each failing draw with a square or step disturbance of the pole channel: the lean
    that holds the pole still against it on a cart at rest, ``theta* = 2 l d / (3 g)`` (``l``
    the true pole length [m], ``d`` [rad/s^2]), against the 0.05 rad band of success."""
    out = []
    for r in rows:
        d = r.get("plant_options.disturbance")
        if r["success"] or not isinstance(d, dict) or d.get("kind") not in ("square", "step"):
            continue
        length = 0.5 * r["plant_options.pole_length_scale"]
        lean = 2.0 * length * d["amplitude"] / (3.0 * 9.81)
        out.append(f"| `{r['run_id']}` | {d['kind']} | {d['amplitude']:.2f} | {lean:.3f} rad |")
    if not out:
        return ""
    return ("The failing draws with a square or step disturbance of the pole channel, and the "
            "lean that\nholds the pole still against it, `2 l d / (3 g)` (a square wave flips "
            "it: the pole swings\nthrough twice that, and the band of success is 0.05 rad):"
            "\n\n| draw | disturbance | amplitude [rad/s^2] | static lean |\n|---|---|---|---|\n"
            + "\n".join(out) + "\n\n")


def corner_table(rows: list[dict]) -> str:
    """Successes at each extreme of each factor of the corner draws."""
    lines = ["| factor | low extreme: successes | high extreme: successes |", "|---|---|---|"]
    for key in rows[0] if rows else ():
        if not key.startswith("plant_options.") or key.count(".") != 1:
            continue
        values = sorted({r[key] for r in rows if isinstance(r[key], (int, float))
                         and not isinstance(r[key], bool)})
        if len(values) != 2:
            continue
        cells = []
        for v in values:
            mine = [r for r in rows if r[key] == v]
            cells.append(f"{v:g}: {sum(r['success'] for r in mine)}/{len(mine)}")
        lines.append(f"| `{key.split('.', 1)[1]}` | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


#: Why each supervisor gain of the wide box (``[controllers] wide`` of its spec) differs from
#: the default; the table of values is generated from the spec and from ``SupervisorGains``.
GAIN_REASONS = {
    "cart_friction_n": "the middle of the box's 0-2 N of Coulomb friction",
    "max_swing_accel_m_s2": "a cart 0.6 x nominal gets 1.67 x the acceleration the nominal model "
                            "plans; at 6 m/s^2 a light cart under a long pole met the rail brake "
                            "every swing",
    "swing_center_kx": "a pole 1.15 x as long swings slower, and the stiffer centring spring "
                       "cancelled the pump near the rail: the pole swung to horizontal and no "
                       "further, swing after swing",
    "energy_margin_step": "a long, heavy pole needs more energy than the nominal one",
    "lean_lag_s": "a light cart with a long pole leans later than the nominal model says",
    "reference_filter_rad_s": "a square disturbance flips the lean every second; through the "
                              "slower filter the flip overshot the 0.05 rad band of success",
    "center_kx_rad_m": "softer centring: against a square disturbance the cart moves a few cm "
                       "instead of the pole leaning through twice its static lean",
    "center_kv_rad_s_m": "with the softer centring, keeps the outer loop (x'' = -g lean) at a "
                         "damping ratio g kv / (2 sqrt(g kx)) of 0.99 (1.01 with the defaults)",
}


def gains_table(controllers: tuple) -> str:
    """The wide box's supervisor gains against the defaults, from the spec's ``[controllers]``
    (``((label, ("controller.supervisor.name=value", ...)), ...)``)."""
    import dataclasses

    from ftsmc.swingup import SupervisorGains

    fields = {f.name: f for f in dataclasses.fields(SupervisorGains)}
    lines = ["| supervisor gain | default | wide box | why |", "|---|---|---|---|"]
    for _label, overrides in controllers:
        for item in overrides:
            key, value = item.split("=", 1)
            name = key.removeprefix("controller.supervisor.")
            meta = fields[name].metadata["param"]
            unit = f" {meta.unit}" if meta.unit else ""
            lines.append(f"| `{name}` | {fields[name].default:g}{unit} | {float(value):g}{unit} "
                         f"| {GAIN_REASONS.get(name, '-')} |")
    return "\n".join(lines) + "\n"


#: Seeds of the two other sets of draws of the wide box its supervisor gains were chosen on
#: (the spec's own seed took no part in choosing them).
TUNING_SEEDS = (101, 2741)


def tuning_specs(spec_path) -> list:
    """The wide box's spec on each of :data:`TUNING_SEEDS` (same draws count and gains)."""
    import tomllib

    from ftsmc.experiment.sweep import load_spec

    with open(spec_path, "rb") as f:
        data = tomllib.load(f)
    return [load_spec({**data, "seed": seed, "name": f"robustness_wide_seed{seed}"})
            for seed in TUNING_SEEDS]


def tuning_line(tuning: list[tuple[int, list[dict]]]) -> str:
    """One sentence: success on each tuning seed's draws."""
    cells = [f"seed {seed}: {sum(r['success'] for r in rows)}/{len(rows)}"
             for seed, rows in tuning]
    return ("They were chosen on two other sets of draws of the same box, where they succeed on "
            + " and ".join(cells) + "; the spec's own seed, below, took no part in choosing "
            "them.")


def corner_budget() -> str:
    """Force and travel budget of the wide box's hardest corners (nominal rig: cart 1 kg, pole
    0.1 kg and 0.5 m, models/cart_pendulum.xml), the reason no corner is excluded."""
    cart, pole, half, g = 1.6, 0.1 * 1.8, 0.25 * 1.15, 9.81
    accel = 12.0 / (cart + pole)  # the weakest motor on the heaviest cart and pole [m/s^2]
    energy = 2.0 * pole * g * half  # hanging to upright [J]
    d, period = 1.0, 2.0  # the square disturbance at the box's full amplitude [rad/s^2], [s]
    # Holds theta = 0 against it: theta'' = 3/(4L) (g theta + x'') + d = 0 at theta = 0.
    cart_accel = 4.0 * half / 3.0 * d
    travel = cart_accel * period ** 2 / 32.0  # amplitude of the cart's motion doing so [m]
    lean = 4.0 * half * d / (3.0 * g)
    return textwrap.fill(
        f"No corner is excluded: none is physically out of reach. The weakest motor on the "
        f"heaviest cart and pole (12 N on {cart:g} + {pole:g} kg) accelerates the cart by "
        f"{accel:.1f} m/s^2, more than the pump's bound; the swing from hanging to upright of "
        f"the heaviest, longest pole needs {energy:.2f} J. Against the full-amplitude square "
        f"disturbance ({d:g} rad/s^2, {period:g} s period) of the longest pole, holding it "
        f"upright takes a cart acceleration of +-{cart_accel:.2f} m/s^2 and +-"
        f"{1000 * travel:.0f} mm of travel, while leaning against it at rest takes "
        f"{lean:.3f} rad each way, so that a square wave swings the pole through "
        f"{2 * lean:.3f} rad, more than the 0.05 rad band: a corner that fails there is "
        f"the balance's centring, not physics.", width=96,
        break_on_hyphens=False) + "\n"


def wide_section(box_text: str, numbers: dict, modes: dict[str, int], corner_ok: int,
                 corner_n: int, stress_text: str, limit_lines: str, corners: str,
                 leans: str, gains: str, tuning: str) -> str:
    b = numbers
    lo, hi = b["ci95"]
    mode_lines = "\n".join(f"- {n} x {mode}" for mode, n in sorted(modes.items(),
                                                                    key=lambda kv: -kv[1]))
    return f"""## The wide box

`examples/sweeps/robustness_wide.toml`: the box above widened to what real rigs plausibly
are. Cart mass x0.6-1.6, pole mass x0.6-1.8, pole length x0.85-1.15, cart Coulomb friction
0-2 N, viscous damping x0.5-5, measurement delay 0-15 ms, actuator lag 0-8 ms, a 12-24 N motor
whose rating the controller knows (`controller.u_limit` = the plant's `force_limit_n`), pole
encoders of 1024-4096 counts per revolution and cart encoders of 16000-65000 counts per metre
(1024-4096 counts per revolution on a 1 cm pulley) with velocities from the counts through the
observer, the box's sensor noise and disturbances, a start anywhere below horizontal (theta0
uniform in pi/2 .. 3 pi/2) and up to 0.1 m off centre. The success criterion is the box's. The
supervisor's gains for it (`[controllers] wide` of the spec; the law and every other gain as
in the box):

{gains}
{tuning}

{box_text}
Success rate {100 * b["success"] / b["runs"]:.1f} % with the 95 % Wilson interval
{100 * lo:.1f}-{100 * hi:.1f} % ({b["runs"]} draws).

Failure modes:

{mode_lines or "- none"}

{leans}### The corners of the wide box

`examples/sweeps/robustness_wide_corners.toml`: 32 draws, every factor of the wide box at one of
its two extremes, disturbances at full amplitude. {corner_ok} of {corner_n} succeed. `make test`
runs the same 32 draws
(`tests/test_swingup.py::test_swingup_survives_the_corners_of_the_wide_box`) and requires the
count in `WIDE_CORNER_SUCCESSES` there (the measured count less a margin of two draws).
Successes at each extreme of each factor:

{corners}
{corner_budget()}
### One-factor stress limits, wide box settings

`examples/sweeps/stress_wide/*.toml`: one factor on a grid, everything else nominal with the
wide box's sensing (4096-count pole and 2048-count cart encoders, velocities through the
observer) and supervisor, five start angles from horizontal through hanging to horizontal
(pi/2 .. 3 pi/2), 1 mrad angle and 0.5 mm position noise.

{stress_text}
{limit_lines}
![stress tests of the wide box](robustness/stress_wide.png)

"""


def wide_limit_lines(limits: dict) -> str:
    out = ["| factor | range with >= 90 % success (measured grid) | the wide box's range | "
           "covered |", "|---|---|---|---|"]
    for name, _key, label, unit, _nominal, box in STRESS_WIDE:
        lim = limits.get(name)
        shown = "none" if lim is None else f"{lim[0]:g} to {lim[1]:g} {unit}"
        met = "yes" if lim is not None and lim[0] <= box[0] and lim[1] >= box[1] else "no"
        out.append(f"| {label} | {shown} | {box[0]:g} to {box[1]:g} {unit} | {met} |")
    return "\n".join(out) + "\n"
