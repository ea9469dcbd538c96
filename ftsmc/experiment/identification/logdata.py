"""A recorded run, read back from its MCAP log for identification.

Depends only on the log's public layout (``docs/logging.md``): ``/joint_states``
(``sensor_msgs/JointState`` with joints ``slider`` and ``hinge``: position ``x``, ``theta``,
velocity, effort ``force_n`` on the slider), the ``run`` metadata (``control_period_s``,
``scenario``) and the ``config`` metadata (the scenario as JSON).

``mcap_ros2``'s decoder is pure Python and takes seconds for the 20 000 messages of a 20 s log,
so the JointState CDR (``sensor_msgs/msg/JointState``, plain little-endian CDR) is read by
:func:`_joint_state`, and every log's first message is checked against ``mcap_ros2``'s decoding
of it: a log whose layout differs fails loudly instead of being misread.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ftsmc.errors import ConfigError

__all__ = ["RunLog", "read_log"]

#: Fewest samples a log must have to be fitted.
MIN_SAMPLES = 200


@dataclass(frozen=True)
class RunLog:
    """One run on a uniform time grid.

    t_s : times [s] (``k * dt_s``, from 0); x_m, theta_rad : measured positions;
    x_dot_m_s, theta_dot_rad_s : measured velocities (as logged: on hardware, estimates);
    force_n : the force command applied over ``[t_k, t_k + dt_s)`` [N];
    dt_s : control period [s]; path : the log; scenario : its scenario name;
    config : the scenario configuration recorded in the log (empty if absent);
    resampled : True when the log's own times were not uniform (missed cycles on hardware)
    and were interpolated onto the grid.
    """

    t_s: np.ndarray
    x_m: np.ndarray
    theta_rad: np.ndarray
    x_dot_m_s: np.ndarray
    theta_dot_rad_s: np.ndarray
    force_n: np.ndarray
    dt_s: float
    path: str
    scenario: str
    config: dict
    resampled: bool

    @property
    def duration_s(self) -> float:
        """Time covered [s]."""
        return float(self.t_s[-1] - self.t_s[0])

    def window(self, start_s: float, stop_s: float) -> RunLog:
        """The samples with ``start_s <= t < stop_s`` (times kept)."""
        keep = (self.t_s >= start_s) & (self.t_s < stop_s)
        return RunLog(self.t_s[keep], self.x_m[keep], self.theta_rad[keep],
                      self.x_dot_m_s[keep], self.theta_dot_rad_s[keep], self.force_n[keep],
                      self.dt_s, self.path, self.scenario, self.config, self.resampled)


def read_log(path: str | PathLike) -> RunLog:
    """Read ``/joint_states`` and the run metadata of the MCAP log at ``path``.

    Raises :class:`~ftsmc.errors.ConfigError` naming the log when it is missing, not a
    complete MCAP log, unreadable, has no cart-pendulum joint states, or is too short to fit;
    warns (one line) when it is not an excitation run.
    """
    path = Path(path)
    _check_complete(path)
    try:
        run_meta, config, times, pos, vel, eff = _read_joint_states(path)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - any reader failure is this log's damage
        raise ConfigError("LOG", "a readable ftsmc run log (ftsmc log info LOG says more)",
                          f"{path}: {type(exc).__name__}: {exc}") from None
    if len(times) < MIN_SAMPLES:
        raise ConfigError(f"{path}: /joint_states", f"at least {MIN_SAMPLES} samples",
                          len(times))
    _warn_unless_excitation(path, config)
    t = np.asarray(times)
    order = np.argsort(t, kind="stable")
    t = t[order]
    pos, vel, eff = np.asarray(pos)[order], np.asarray(vel)[order], np.asarray(eff)[order]
    dt = _control_period(run_meta, t)
    grid = np.arange(round((t[-1] - t[0]) / dt) + 1) * dt + t[0]
    resampled = not (len(grid) == len(t) and np.allclose(grid, t, atol=1e-3 * dt))
    if resampled:
        pos = np.column_stack([np.interp(grid, t, pos[:, k]) for k in range(2)])
        vel = np.column_stack([np.interp(grid, t, vel[:, k]) for k in range(2)])
        # The command is held between samples: zero-order hold, not interpolation.
        idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
        eff = eff[idx]
    data = np.column_stack([pos, vel, eff])
    if not np.all(np.isfinite(data)):
        raise ConfigError(f"{path}: /joint_states", "finite positions, velocities and effort",
                          "non-finite samples")
    return RunLog(t_s=grid - grid[0], x_m=data[:, 0], theta_rad=data[:, 1],
                  x_dot_m_s=data[:, 2], theta_dot_rad_s=data[:, 3], force_n=data[:, 4],
                  dt_s=dt, path=str(path), scenario=run_meta.get("scenario", ""),
                  config=config, resampled=bool(resampled))



def _check_complete(path: Path) -> None:
    """A regular file that is a complete MCAP log (a cut or damaged one is refused with the
    command that mends it, as ``ftsmc view`` does)."""
    from ftsmc.io.mcap_info import info
    from ftsmc.io.output_paths import check_input_file

    check_input_file(path, "LOG", "MCAP file")
    checked = info(path)
    if not checked["complete"]:
        raise ConfigError("LOG", "a complete MCAP log (ftsmc log recover LOG FIXED.mcap makes "
                          "one of a cut or damaged log)",
                          f"{path} ({checked['status']}: {checked['stopped_at']})")


def _warn_unless_excitation(path: Path, config: dict) -> None:
    """One line when the log records a run that was not the excitation: a swing-up or a
    balance excites too little of the rig for every parameter to be seen (the fit still runs).
    A log without a recorded scenario says nothing either way."""
    import warnings

    if not isinstance(config, dict) or not config:
        return
    law = (config.get("controller") or {}).get("law", "remark3")
    if law != "excite":
        warnings.warn(f"{path} was recorded with controller law {law!r}, not the excitation "
                      "(ftsmc run excite): parameters it does not excite are poorly fitted",
                      stacklevel=3)


def _read_joint_states(path: Path):
    """The run metadata, the config and the ``/joint_states`` samples of the log."""
    run_meta: dict[str, str] = {}
    config: dict = {}
    times, pos, vel, eff = [], [], [], []
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for record in reader.iter_metadata():
            if record.name == "run":
                run_meta = dict(record.metadata)
            elif record.name == "config":
                config = json.loads(record.metadata.get("json", "{}"))
        checked = False
        for schema, channel, message in reader.iter_messages(topics=["/joint_states"]):
            names, p, v, e = _joint_state(message.data)
            if not checked:
                _check_decoding(path, schema, channel, message, (names, p, v, e))
                checked = True
                if "slider" not in names or "hinge" not in names:
                    raise ConfigError(f"{path}: /joint_states", "joints 'slider' and 'hinge'",
                                      names)
                i, j = names.index("slider"), names.index("hinge")
            times.append(message.log_time * 1e-9)
            pos.append((p[i], p[j]))
            vel.append((v[i], v[j]))
            eff.append(e[i])
    return run_meta, config, times, pos, vel, eff

def _joint_state(data: bytes) -> tuple[list[str], tuple, tuple, tuple]:
    """Names, positions, velocities and efforts of a CDR ``sensor_msgs/msg/JointState``."""
    if data[:2] != b"\x00\x01":
        raise ConfigError("/joint_states", "little-endian plain CDR", data[:4].hex())
    body = memoryview(data)[4:]
    at = 8  # builtin_interfaces/Time: int32 sec, uint32 nanosec

    def count() -> int:
        nonlocal at
        at += -at % 4
        (n,) = struct.unpack_from("<I", body, at)
        at += 4
        return n

    def string() -> str:
        nonlocal at
        n = count()
        text = bytes(body[at:at + n - 1]).decode()
        at += n
        return text

    def doubles() -> tuple:
        nonlocal at
        n = count()
        if n:
            at += -at % 8
        values = struct.unpack_from(f"<{n}d", body, at)
        at += 8 * n
        return values

    string()  # header.frame_id
    names = [string() for _ in range(count())]
    return names, doubles(), doubles(), doubles()


def _check_decoding(path, schema, channel, message, ours) -> None:
    decoded = DecoderFactory().decoder_for(channel.message_encoding, schema)(message.data)
    theirs = (list(decoded.name), tuple(decoded.position), tuple(decoded.velocity),
              tuple(decoded.effort))
    if theirs != tuple(ours):
        raise ConfigError(f"{path}: /joint_states", "the sensor_msgs/msg/JointState layout",
                          "a message the CDR reader decodes differently from mcap_ros2")


def _control_period(run_meta: dict[str, str], t: np.ndarray) -> float:
    """The recorded control period, else the median sample spacing [s]."""
    raw = run_meta.get("control_period_s")
    try:
        dt = float(raw) if raw is not None else math.nan
    except ValueError:
        dt = math.nan
    if not (math.isfinite(dt) and dt > 0):
        dt = float(np.median(np.diff(t)))
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError("control_period_s", "a positive control period in the log", raw)
    return dt
