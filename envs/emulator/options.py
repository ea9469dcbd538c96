"""Options of the rig emulator: the emulated rig, its device limits and the faults it injects.

One frozen dataclass, :class:`EmulatorOptions`, one declared field per option
(:mod:`ftsmc.params`: default, unit, bounds, doc); every field is also a command-line flag of
``ftsmc rig-emulator`` (``pole_counts_per_rev`` -> ``--pole-counts-per-rev``, help text in
:data:`FLAG_HELP`, the declarations' docs; the parser is built in
:mod:`ftsmc.cli.rig_emulator`), so the CLI, the test fixtures and
:class:`~ftsmc.envs.emulator.process.EmulatorProcess` (:meth:`EmulatorOptions.to_args`) cannot
disagree. Pure Python: the CLI can build its parser without importing MuJoCo.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError
from ftsmc.params import Options, param, params_of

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


_POSITIVE = {"low": 0.0, "low_open": True}
_RATE = {"low": 0.0, "high": 1.0}


@dataclass(frozen=True)
class EmulatorOptions(Options):
    """The emulated rig (defaults: the reference rig of ``ftsmc.envs.hardware.calibration``).

    Rates are probabilities per state report (or per host frame for ``drop_rx_rate``) drawn from
    a generator seeded with ``seed``; the frame injections act on STATE_REPORTs only, so that
    the handshake stays deterministic, and every injection is written to the ``record`` file.
    """

    PARAM_PREFIX = "emulator."

    # -- the rig
    pole_counts_per_rev: int = param(4096, "pole encoder counts per revolution after x4 decoding",
                                     kind="integer", low=4)
    cart_counts_per_rev: int = param(2048, "cart (belt pulley) encoder counts per revolution",
                                     kind="integer", low=4)
    pulley_radius_m: float = param(0.01, 'belt pulley radius [m]', unit="m", **_POSITIVE)
    newtons_per_full_scale: float = param(25.0, "cart force at motor command +32767 [N]",
                                          unit="N", **_POSITIVE)
    deadband_fraction: float = param(0.0, "fraction of full scale that gives no force",
                                     low=0.0, high=0.5, high_open=True)
    max_command: int = param(26214, "largest command_limit the device accepts (the motor's rating)",
                             kind="integer", low=1, high=32767)
    theta0_rad: float = param(math.pi, 'pole angle at power-up [rad] (pi = hanging)', unit="rad")
    x0_m: float = param(0.0, 'cart position at power-up [m]', unit="m")
    rail_half_travel_m: float = param(0.5, 'hard end stops at +-this [m]', unit="m", **_POSITIVE)
    end_stop_m: float = param(0.47, "end-stop switches close at |x| >= this [m]",
                              unit="m", **_POSITIVE)
    cart_friction_n: float = param(0.1, 'cart Coulomb friction [N]', unit="N", low=0.0)
    cart_damping_ns_m: float = param(0.1, 'cart viscous damping [N s/m]', unit="N s/m", low=0.0)
    pivot_damping_nms_rad: float = param(1e-4, "pivot viscous damping [N m s/rad]",
                                         unit="N m s/rad", low=0.0)
    cart_mass_kg: float = param(1.0, "cart mass [kg] (a rig that differs from the nominal one)",
                                unit="kg", **_POSITIVE)
    pole_mass_kg: float = param(0.1, 'pole mass [kg] (uniform rod)', unit="kg", **_POSITIVE)
    pole_length_m: float = param(0.5, 'FULL pole length [m] (uniform rod)', unit="m", **_POSITIVE)
    sensor_delay_ticks: int = param(0, "the encoders report the state this many ticks late (a "
                                    "slow measurement chain; the end-stop switches are not "
                                    "delayed)", kind="integer", low=0, high=1000)
    physics_dt_s: float = param(2.5e-4, "MuJoCo time step [s]; commands act from the next step",
                                unit="s", low=0.0, low_open=True, high=5e-4)
    device_id: int = param(0x5EED0001, "device_id reported in DEVICE_INFO",
                           kind="integer", low=0, high=2**32 - 1)
    # -- fault injection
    seed: int = param(0, 'seed of every random injection', kind="integer", low=0)
    drop_rate: float = param(0.0, 'probability that a state report is not sent', **_RATE)
    drop_rx_rate: float = param(0.0, "probability that a host frame is lost before the device "
                                "reads it", **_RATE)
    delay_rate: float = param(0.0, "probability that a state report is held back by --delay-s "
                              "(FIFO)", **_RATE)
    delay_s: float = param(0.0, 'hold-back of a delayed report [s]', unit="s", low=0.0)
    corrupt_rate: float = param(0.0, "probability that a state report has one bit flipped (CRC "
                                "error)", **_RATE)
    truncate_rate: float = param(0.0, "probability that a state report loses its last byte",
                                 **_RATE)
    extend_rate: float = param(0.0, 'probability that a state report gets one extra byte', **_RATE)
    encoder_glitch_rate: float = param(0.0, "probability per tick of a one-sample pole encoder "
                                       "glitch", **_RATE)
    encoder_glitch_counts: int = param(256, "size of a glitch [counts]",
                                       kind="integer", low=1, high=2**30)
    stuck_sensor: str = param("none", "encoder that freezes --stuck-after-s after the first ARM",
                              kind="choice", options=STUCK_SENSORS)
    stuck_after_s: float = param(0.0, "time from the first ARM to the stuck sensor [s]",
                                 unit="s", low=0.0)
    late_host_every: int = param(0, "late-host injection: hold back every N-th report while armed",
                                 kind="integer", low=0)
    late_host_s: float = param(0.0, "late-host injection: hold-back [s], so the host answers that "
                               "late", unit="s", low=0.0)
    overrun_fault: bool = param(False, "latch INTERNAL when the emulator misses a tick (off: "
                                "count only)", kind="boolean")
    # -- process
    device: str = param("python", "the device implementation: python (the emulator), "
                        "firmware-host (the C firmware built for this machine) or firmware-qemu "
                        "(its Cortex-M4 image in qemu-system-arm); both firmware builds need "
                        "`make firmware`", kind="choice", options=DEVICES)
    realtime_priority: int = param(10, "run the device loop under SCHED_FIFO at this priority (0 "
                                   "= normal scheduling); where the process may not (no root or "
                                   "CAP_SYS_NICE) it prints one line and runs under normal "
                                   "scheduling", kind="integer", low=0, high=99)
    lockstep: bool = param(False, "while armed, advance the device clock one tick per host "
                           "command instead of with the wall clock (scheduling-independent tests)",
                           kind="boolean")
    # -- output
    record: str | None = param(None, "write every host frame, fault and injection as JSON lines "
                               "to this file", kind="path", optional=True)
    stats: str | None = param(None, "write the final counters as JSON to this file on exit",
                              kind="path", optional=True)

    def check(self) -> None:
        """The coupled checks (each bound depends on another field), after the declarations'."""
        if not self.end_stop_m < self.rail_half_travel_m:
            raise ConfigError("emulator.end_stop_m",
                              f"end_stop_m < rail_half_travel_m = {self.rail_half_travel_m:g}",
                              self.end_stop_m)
        if not abs(self.x0_m) < self.end_stop_m:
            raise ConfigError("emulator.x0_m", f"|x0_m| < end_stop_m = {self.end_stop_m:g}",
                              self.x0_m)
        self._check_device()

    def _check_device(self) -> None:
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


#: The help text of each field's flag (``ftsmc rig-emulator -h``): its declaration's doc.
FLAG_HELP = {name: spec.doc for name, spec in params_of(EmulatorOptions).items()}
