"""Options of the rig emulator: the emulated rig, its device limits and the faults it injects.

One frozen dataclass, :class:`EmulatorOptions`; every field is also a command-line flag of
``ftsmc rig-emulator`` (``pole_counts_per_rev`` -> ``--pole-counts-per-rev``, help text in
:data:`FLAG_HELP`; the parser is built in :mod:`ftsmc.cli.rig_emulator`), so the CLI, the test
fixtures and :class:`~ftsmc.envs.emulator.process.EmulatorProcess` (:meth:`EmulatorOptions.to_args`)
cannot disagree. Pure Python: the CLI can build its parser without importing MuJoCo.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError

__all__ = ["DEVICES", "FIRMWARE_REFUSED", "FLAG_HELP", "STUCK_SENSORS", "EmulatorOptions"]

#: Values of ``stuck_sensor``.
STUCK_SENSORS = ("none", "pole", "cart")
#: Values of ``device``: the Python emulator, or the C firmware (``firmware/``) built for this
#: machine or for a Cortex-M4 in QEMU, both on the same MuJoCo rig (:mod:`.bridge`).
DEVICES = ("python", "firmware-host", "firmware-qemu")
#: Injections the firmware cannot do: it sends every report intact and reads every host byte
#: (the encoder injections and the rig are the physics bridge's, so those work on every device).
FIRMWARE_REFUSED = ("drop_rate", "drop_rx_rate", "delay_rate", "corrupt_rate", "truncate_rate",
                    "extend_rate", "late_host_every", "overrun_fault")


@dataclass(frozen=True)
class EmulatorOptions:
    """The emulated rig (defaults: the reference rig of ``ftsmc.envs.hardware.calibration``).

    Rates are probabilities per state report (or per host frame for ``drop_rx_rate``) drawn from
    a generator seeded with ``seed``; the frame injections act on STATE_REPORTs only, so that
    the handshake stays deterministic, and every injection is written to the ``record`` file.
    """

    # -- the rig
    pole_counts_per_rev: int = 4096
    cart_counts_per_rev: int = 2048
    pulley_radius_m: float = 0.01
    newtons_per_full_scale: float = 25.0
    deadband_fraction: float = 0.0
    max_command: int = 26214  # 20 N of the 25 N full scale: the motor's rating
    theta0_rad: float = math.pi
    x0_m: float = 0.0
    rail_half_travel_m: float = 0.5
    end_stop_m: float = 0.47
    cart_friction_n: float = 0.1
    cart_damping_ns_m: float = 0.1
    pivot_damping_nms_rad: float = 1e-4
    cart_mass_kg: float = 1.0
    pole_mass_kg: float = 0.1
    pole_length_m: float = 0.5
    sensor_delay_ticks: int = 0
    physics_dt_s: float = 2.5e-4
    device_id: int = 0x5EED0001
    # -- fault injection
    seed: int = 0
    drop_rate: float = 0.0
    drop_rx_rate: float = 0.0
    delay_rate: float = 0.0
    delay_s: float = 0.0
    corrupt_rate: float = 0.0
    truncate_rate: float = 0.0
    extend_rate: float = 0.0
    encoder_glitch_rate: float = 0.0
    encoder_glitch_counts: int = 256
    stuck_sensor: str = "none"
    stuck_after_s: float = 0.0
    late_host_every: int = 0
    late_host_s: float = 0.0
    overrun_fault: bool = False
    # -- process
    device: str = "python"
    realtime_priority: int = 10
    lockstep: bool = False
    # -- output
    record: str | None = None
    stats: str | None = None

    def __post_init__(self):
        for name in ("pole_counts_per_rev", "cart_counts_per_rev"):
            _int(name, getattr(self, name), 4)
        _int("max_command", self.max_command, 1, 32767)
        _int("device_id", self.device_id, 0, 2**32 - 1)
        _int("seed", self.seed, 0)
        _int("encoder_glitch_counts", self.encoder_glitch_counts, 1, 2**30)
        _int("late_host_every", self.late_host_every, 0)
        _int("sensor_delay_ticks", self.sensor_delay_ticks, 0, 1000)
        _int("realtime_priority", self.realtime_priority, 0, 99)
        for name in ("pulley_radius_m", "newtons_per_full_scale", "rail_half_travel_m",
                     "end_stop_m", "physics_dt_s", "cart_mass_kg", "pole_mass_kg",
                     "pole_length_m"):
            v = getattr(self, name)
            if not (_number(v) and math.isfinite(v) and v > 0):
                raise ConfigError(f"emulator.{name}", f"0 < {name} < inf", v)
        for name in ("cart_friction_n", "cart_damping_ns_m", "pivot_damping_nms_rad", "delay_s",
                     "stuck_after_s", "late_host_s"):
            v = getattr(self, name)
            if not (_number(v) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"emulator.{name}", f"0 <= {name} < inf", v)
        for name in ("drop_rate", "drop_rx_rate", "delay_rate", "corrupt_rate", "truncate_rate",
                     "extend_rate", "encoder_glitch_rate"):
            v = getattr(self, name)
            if not (_number(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"emulator.{name}", f"0 <= {name} <= 1", v)
        if not 0.0 <= self.deadband_fraction < 0.5:
            raise ConfigError("emulator.deadband_fraction", "0 <= deadband_fraction < 0.5",
                              self.deadband_fraction)
        if not self.end_stop_m < self.rail_half_travel_m:
            raise ConfigError("emulator.end_stop_m",
                              f"end_stop_m < rail_half_travel_m = {self.rail_half_travel_m:g}",
                              self.end_stop_m)
        if not (_number(self.x0_m) and abs(self.x0_m) < self.end_stop_m):
            raise ConfigError("emulator.x0_m", f"|x0_m| < end_stop_m = {self.end_stop_m:g}",
                              self.x0_m)
        if not (_number(self.theta0_rad) and math.isfinite(self.theta0_rad)):
            raise ConfigError("emulator.theta0_rad", "a finite angle [rad]", self.theta0_rad)
        if not isinstance(self.lockstep, bool) or not isinstance(self.overrun_fault, bool):
            name = "lockstep" if not isinstance(self.lockstep, bool) else "overrun_fault"
            raise ConfigError(f"emulator.{name}", "true or false", getattr(self, name))
        if self.stuck_sensor not in STUCK_SENSORS:
            raise ConfigError("emulator.stuck_sensor", f"one of {STUCK_SENSORS}",
                              self.stuck_sensor)
        self._check_device()
        if self.physics_dt_s > 5e-4:
            raise ConfigError("emulator.physics_dt_s",
                              "physics_dt_s <= 0.0005 (the shortest control period)",
                              self.physics_dt_s)

    def _check_device(self) -> None:
        if self.device not in DEVICES:
            raise ConfigError("emulator.device", f"one of {DEVICES}", self.device)
        if self.device == "python":
            return
        for name in FIRMWARE_REFUSED:
            value = getattr(self, name)
            if value:
                raise ConfigError(f"emulator.{name}", f"0 or off with device {self.device} "
                                  "(the firmware sends every report intact; report and host-"
                                  "frame injections are the Python emulator's)", value)

    @property
    def cart_counts_per_m(self) -> float:
        """Cart encoder counts per metre of travel [counts/m]."""
        return self.cart_counts_per_rev / (2.0 * math.pi * self.pulley_radius_m)

    def calibration_dict(self, **overrides: Any) -> dict[str, dict[str, Any]]:
        """The host calibration (``ftsmc.envs.hardware.calibration`` tables) that matches this rig:
        encoders, references at the boot state, force map and limits."""
        max_force = self.max_command / 32767 * self.newtons_per_full_scale
        cal = {
            "device": {"id": self.device_id},
            "pole_encoder": {"counts_per_rev": self.pole_counts_per_rev, "reference_counts": 0,
                             "reference_rad": self.theta0_rad},
            "cart_encoder": {"counts_per_rev": self.cart_counts_per_rev,
                             "pulley_radius_m": self.pulley_radius_m, "reference_counts": 0,
                             "reference_m": self.x0_m},
            "motor": {"newtons_per_full_scale": self.newtons_per_full_scale,
                      "deadband_fraction": self.deadband_fraction,
                      "max_force_n": math.floor(max_force * 1e6) / 1e6},
            "limits": {"end_stop_m": self.end_stop_m,
                       "soft_rail_limit_m": round(self.end_stop_m - 0.02, 6)},
        }
        for dotted, value in overrides.items():
            section, key = dotted.split("__", 1) if "__" in dotted else dotted.split(".", 1)
            cal.setdefault(section, {})[key] = value
        return cal

    def write_calibration(self, path: str | os.PathLike[str], **overrides: Any) -> str:
        """Write :meth:`calibration_dict` as a TOML file (what ``--calibration`` takes), with
        this rig's device id; returns the path."""
        lines = []
        for table, values in self.calibration_dict(**overrides).items():
            lines.append(f"[{table}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in values.items()]
        Path(path).write_text("\n".join(lines) + "\n")
        return str(path)

    def to_args(self) -> list[str]:
        """The command-line flags that reproduce these options (defaults left out)."""
        out: list[str] = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value == f.default:
                continue
            flag = "--" + f.name.replace("_", "-")
            if isinstance(value, bool):
                out.append(flag if value else f"--no-{f.name.replace('_', '-')}")
            else:
                out += [flag, repr(value) if isinstance(value, float) else str(value)]
        return out


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _int(name: str, v: object, low: int, high: int | None = None) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < low or (high is not None
                                                                      and v > high):
        bound = f"{low} <= {name}" + (f" <= {high}" if high is not None else "")
        raise ConfigError(f"emulator.{name}", f"an integer with {bound}", v)


#: The help text of each field's flag (``ftsmc rig-emulator -h``).
FLAG_HELP = {
    "pole_counts_per_rev": "pole encoder counts per revolution after x4 decoding",
    "cart_counts_per_rev": "cart (belt pulley) encoder counts per revolution",
    "pulley_radius_m": "belt pulley radius [m]",
    "newtons_per_full_scale": "cart force at motor command +32767 [N]",
    "deadband_fraction": "fraction of full scale that gives no force",
    "max_command": "largest command_limit the device accepts (the motor's rating)",
    "theta0_rad": "pole angle at power-up [rad] (pi = hanging)",
    "x0_m": "cart position at power-up [m]",
    "rail_half_travel_m": "hard end stops at +-this [m]",
    "end_stop_m": "end-stop switches close at |x| >= this [m]",
    "cart_friction_n": "cart Coulomb friction [N]",
    "cart_damping_ns_m": "cart viscous damping [N s/m]",
    "pivot_damping_nms_rad": "pivot viscous damping [N m s/rad]",
    "cart_mass_kg": "cart mass [kg] (a rig that differs from the nominal one)",
    "pole_mass_kg": "pole mass [kg] (uniform rod)",
    "pole_length_m": "FULL pole length [m] (uniform rod)",
    "sensor_delay_ticks": "the encoders report the state this many ticks late (a slow "
                          "measurement chain; the end-stop switches are not delayed)",
    "physics_dt_s": "MuJoCo time step [s]; commands act from the next step",
    "device_id": "device_id reported in DEVICE_INFO",
    "seed": "seed of every random injection",
    "drop_rate": "probability that a state report is not sent",
    "drop_rx_rate": "probability that a host frame is lost before the device reads it",
    "delay_rate": "probability that a state report is held back by --delay-s (FIFO)",
    "delay_s": "hold-back of a delayed report [s]",
    "corrupt_rate": "probability that a state report has one bit flipped (CRC error)",
    "truncate_rate": "probability that a state report loses its last byte",
    "extend_rate": "probability that a state report gets one extra byte",
    "encoder_glitch_rate": "probability per tick of a one-sample pole encoder glitch",
    "encoder_glitch_counts": "size of a glitch [counts]",
    "stuck_sensor": "encoder that freezes --stuck-after-s after the first ARM",
    "stuck_after_s": "time from the first ARM to the stuck sensor [s]",
    "late_host_every": "late-host injection: hold back every N-th report while armed",
    "late_host_s": "late-host injection: hold-back [s], so the host answers that late",
    "overrun_fault": "latch INTERNAL when the emulator misses a tick (off: count only)",
    "device": "the device implementation: python (the emulator), firmware-host (the C "
              "firmware built for this machine) or firmware-qemu (its Cortex-M4 image in "
              "qemu-system-arm); both firmware builds need `make firmware`",
    "realtime_priority": "run the device loop under SCHED_FIFO at this priority (0 = normal "
                         "scheduling); where the process may not (no root or CAP_SYS_NICE) it "
                         "prints one line and runs under normal scheduling",
    "lockstep": "while armed, advance the device clock one tick per host command instead of "
                "with the wall clock (scheduling-independent tests)",
    "record": "write every host frame, fault and injection as JSON lines to this file",
    "stats": "write the final counters as JSON to this file on exit",
}
