"""Host-side calibration of a cart-pendulum rig: encoder counts <-> SI units, newtons <-> motor
command, zero references and limits.

The device reports raw counts and takes a signed motor command (``docs/protocol.md`` section 5);
everything that turns those into radians, metres and newtons lives here, in one file per rig that
is versioned with the host code. A calibration is a TOML file or a dict with these tables (every
key is validated; a violation raises :class:`ftsmc.errors.ConfigError` naming the key, the
constraint and the value):

* ``[device]`` ``id``: expected ``device_id`` of DEVICE_INFO (omit: any rig).
* ``[pole_encoder]`` ``counts_per_rev`` [counts/rev] after quadrature decoding (required, >= 4);
  ``reference_counts`` [counts] and ``reference_rad`` [rad, or ``"hanging"`` = pi, ``"upright"``
  = 0]: the encoder reads ``reference_counts`` when the pole is at ``reference_rad``.
* ``[cart_encoder]`` ``counts_per_rev`` [counts/rev] with ``pulley_radius_m`` [m] (a rotary
  encoder on the belt pulley), or ``counts_per_m`` [counts/m] (a linear scale);
  ``reference_counts`` [counts] and ``reference_m`` [m] as for the pole.
* ``[motor]`` ``newtons_per_full_scale`` [N]: cart force at motor command +32767 (beyond the dead
  band); ``deadband_fraction`` [1] in [0, 0.5): fraction of full scale that produces no force;
  ``max_force_n`` [N]: rating of motor and driver, no ``force_limit_n`` above it.
* ``[limits]`` ``end_stop_m`` [m]: ``|x|`` at which the end-stop switches close;
  ``soft_rail_limit_m`` [m]: default soft rail limit of the guard, below ``end_stop_m``.
* ``[model]`` (optional): :class:`ftsmc.models.CartPoleParameters` fields, what a controller
  believes about this rig (``nominal_params`` of the adapter).

The encoders count from zero at power-up, so the references say where the pole and the cart
were then. The reference rig (:data:`REFERENCE_CALIBRATION`, which the device emulator implements
and ``examples/calibration.toml`` spells out) is powered up with the pendulum hanging at rest and
the cart at the rail centre: ``reference_counts = 0`` at ``theta = pi`` and at ``x = 0``.

Force map (dead-band compensation): ``fraction = sign(F) (d + (1 - d) |F| / F_fs)`` for
``F != 0`` and ``0`` for ``F = 0``, then :func:`~ftsmc.envs.hardware.protocol.
motor_command_from_fraction` rounds to the nearest of the 32767 steps; the inverse maps an echoed
command back to newtons (``|fraction| <= d`` gives 0 N).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields, replace
from os import PathLike
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters
from ftsmc.params import Options, Param, param

from ..sensors import EncoderQuantizer
from .protocol import MOTOR_COMMAND_MAX, motor_command_from_fraction

__all__ = ["REFERENCE_CALIBRATION", "Calibration", "load_calibration"]

_ANGLE_NAMES = {"hanging": math.pi, "upright": 0.0}
_SECTIONS: dict[str, tuple[str, ...]] = {
    "device": ("id",),
    "pole_encoder": ("counts_per_rev", "reference_counts", "reference_rad"),
    "cart_encoder": ("counts_per_rev", "pulley_radius_m", "counts_per_m", "reference_counts",
                     "reference_m"),
    "motor": ("newtons_per_full_scale", "deadband_fraction", "max_force_n"),
    "limits": ("end_stop_m", "soft_rail_limit_m"),
    "model": tuple(f.name for f in fields(CartPoleParameters)),
}


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


_INT32 = {"kind": "integer", "low": -2**31, "high": 2**31 - 1}
_POSITIVE = {"low": 0.0, "low_open": True}
#: A rotary cart encoder's pulley (``[cart_encoder] pulley_radius_m``, turned into
#: :attr:`Calibration.cart_counts_per_m` by :meth:`Calibration.from_dict`).
PULLEY_RADIUS_M = Param("belt pulley radius", "m", **_POSITIVE)
#: The counts of a rotary encoder (both encoders' ``counts_per_rev``).
_ROTARY_COUNTS = {"kind": "integer", "low": 4, "high": 2**31 - 1}


@dataclass(frozen=True)
class Calibration(Options):
    """One rig's calibration (see the module docstring for the file format), one declared field
    per value (:mod:`ftsmc.params`); a message names the file's ``section.key``.

    ``cart_counts_per_rev`` is sent in CONFIGURE for the device to check (0 for a linear scale:
    not checked); ``model`` (:class:`ftsmc.models.CartPoleParameters` or ``None``) is the rig's
    nominal parameters for a controller, if known.
    """

    PARAM_PREFIX = "calibration."

    pole_counts_per_rev: int = param(MISSING, "pole encoder counts per revolution after "
                                     "quadrature decoding", "counts/rev",
                                     key="pole_encoder.counts_per_rev", **_ROTARY_COUNTS)
    cart_counts_per_m: float = param(MISSING, "cart encoder counts per metre of cart travel",
                                     "counts/m", key="cart_encoder.counts_per_m", **_POSITIVE)
    cart_counts_per_rev: int = param(0, "cart encoder counts per revolution (0: a linear "
                                     "scale)", "counts/rev", key="cart_encoder.counts_per_rev",
                                     kind="integer", low=0, high=2**31 - 1)
    pole_reference_counts: int = param(0, "the pole encoder reads this at pole_reference_rad",
                                       "counts", key="pole_encoder.reference_counts", **_INT32)
    pole_reference_rad: float = param(math.pi, "the pole angle at pole_reference_counts",
                                      "rad", key="pole_encoder.reference_rad")
    cart_reference_counts: int = param(0, "the cart encoder reads this at cart_reference_m",
                                       "counts", key="cart_encoder.reference_counts", **_INT32)
    cart_reference_m: float = param(0.0, "the cart position at cart_reference_counts "
                                    "(|x| < end_stop_m)", "m", key="cart_encoder.reference_m")
    newtons_per_full_scale: float = param(25.0, "force on the cart at motor command +32767",
                                          "N", key="motor.newtons_per_full_scale", **_POSITIVE)
    deadband_fraction: float = param(0.0, "fraction of full scale below which the driver "
                                     "produces no force", key="motor.deadband_fraction",
                                     low=0.0, high=0.5, high_open=True)
    max_force_n: float = param(20.0, "largest force the motor and driver are rated for "
                               "(<= newtons_per_full_scale)", "N", key="motor.max_force_n",
                               **_POSITIVE)
    end_stop_m: float = param(0.47, "|x| at which the end-stop switches close", "m",
                              key="limits.end_stop_m", **_POSITIVE)
    soft_rail_limit_m: float = param(0.45, "default soft rail limit of the guard (< "
                                     "end_stop_m)", "m", key="limits.soft_rail_limit_m",
                                     **_POSITIVE)
    device_id: int | None = param(None, "expected device_id (None: any device)",
                                  key="device.id", kind="integer", low=0, high=2**32 - 1,
                                  optional=True)
    model: CartPoleParameters | None = None

    def check(self) -> None:
        """The coupled checks (each bound depends on another field), after the declarations';
        then the encoders' quantizers."""
        p = "calibration."
        fs, fmax = self.newtons_per_full_scale, self.max_force_n
        if fmax > fs:
            raise ConfigError(p + "motor.max_force_n",
                              f"max_force_n <= newtons_per_full_scale = {fs:g} N", fmax)
        stop, soft = self.end_stop_m, self.soft_rail_limit_m
        if not soft < stop:
            raise ConfigError(p + "limits.soft_rail_limit_m",
                              f"soft_rail_limit_m < end_stop_m = {stop:g} m", soft)
        if not abs(self.cart_reference_m) < stop:
            raise ConfigError(p + "cart_encoder.reference_m",
                              f"|reference_m| < end_stop_m = {stop:g} m", self.cart_reference_m)
        if self.model is not None and not isinstance(self.model, CartPoleParameters):
            raise ConfigError(p + "model", "a table of CartPoleParameters fields", self.model)
        # Derived, kept out of the dataclass fields so that equality compares the file's values.
        self._set("_pole", EncoderQuantizer.rotary(
            self.pole_counts_per_rev, name=p + "pole_encoder.counts_per_rev"))
        self._set("_cart", EncoderQuantizer.linear(
            self.cart_counts_per_m, name=p + "cart_encoder.counts_per_m"))

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "calibration") -> Calibration:
        """Build from the nested tables of the file format (unknown tables or keys refused)."""
        if not isinstance(data, Mapping):
            raise ConfigError(where, "a table of calibration sections", data)
        for section, table in data.items():
            if section not in _SECTIONS:
                raise ConfigError(f"{where}.{section}", f"a section in {sorted(_SECTIONS)}",
                                  table)
            if not isinstance(table, Mapping):
                raise ConfigError(f"{where}.{section}", "a table", table)
            for key in table:
                if key not in _SECTIONS[section]:
                    raise ConfigError(f"{where}.{section}.{key}",
                                      f"a key in {list(_SECTIONS[section])}", table[key])

        def get(section: str, key: str, default: Any = None) -> Any:
            return data.get(section, {}).get(key, default)

        if "counts_per_rev" not in data.get("pole_encoder", {}):
            raise ConfigError(f"{where}.pole_encoder.counts_per_rev", "present (required)", None)
        ref = get("pole_encoder", "reference_rad", math.pi)
        if isinstance(ref, str):
            if ref not in _ANGLE_NAMES:
                raise ConfigError(f"{where}.pole_encoder.reference_rad",
                                  "a number [rad] or one of 'hanging', 'upright'", ref)
            ref = _ANGLE_NAMES[ref]
        cart = data.get("cart_encoder", {})
        cpr = cart.get("counts_per_rev", 0)
        if "counts_per_m" in cart:
            if "pulley_radius_m" in cart:
                raise ConfigError(f"{where}.cart_encoder.pulley_radius_m",
                                  "absent when counts_per_m is given (one scale, not two)",
                                  cart["pulley_radius_m"])
            counts_per_m = cart["counts_per_m"]
        elif "pulley_radius_m" in cart:
            # A rotary encoder: its counts are checked here, where they become counts per metre.
            Param("", **_ROTARY_COUNTS).check(f"{where}.cart_encoder.counts_per_rev", cpr)
            radius = PULLEY_RADIUS_M.check(f"{where}.cart_encoder.pulley_radius_m",
                                           cart["pulley_radius_m"])
            counts_per_m = cpr / (2.0 * math.pi * radius)
        else:
            raise ConfigError(f"{where}.cart_encoder",
                              "counts_per_m, or counts_per_rev with pulley_radius_m", dict(cart))
        model = data.get("model")
        if model is not None:
            try:
                model = CartPoleParameters(**model)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{where}.model", "valid CartPoleParameters fields",
                                  f"{dict(model)} ({exc})") from None
        defaults = cls.__dataclass_fields__
        return cls(
            pole_counts_per_rev=get("pole_encoder", "counts_per_rev"),
            cart_counts_per_m=counts_per_m,
            cart_counts_per_rev=cpr,
            pole_reference_counts=get("pole_encoder", "reference_counts", 0),
            pole_reference_rad=ref,
            cart_reference_counts=get("cart_encoder", "reference_counts", 0),
            cart_reference_m=get("cart_encoder", "reference_m", 0.0),
            newtons_per_full_scale=get("motor", "newtons_per_full_scale",
                                       defaults["newtons_per_full_scale"].default),
            deadband_fraction=get("motor", "deadband_fraction", 0.0),
            max_force_n=get("motor", "max_force_n", defaults["max_force_n"].default),
            end_stop_m=get("limits", "end_stop_m", defaults["end_stop_m"].default),
            soft_rail_limit_m=get("limits", "soft_rail_limit_m",
                                  defaults["soft_rail_limit_m"].default),
            device_id=get("device", "id"),
            model=model,
        )

    @classmethod
    def from_toml(cls, path: str | PathLike[str]) -> Calibration:
        """Read a calibration file (see the module docstring)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError("calibration", "an existing TOML file", str(path)) from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"calibration file {path}", "valid TOML", str(exc)) from None
        return cls.from_dict(data, where=f"calibration ({path.name})")

    def replace(self, **changes: Any) -> Calibration:
        """A copy with ``changes`` (validated again)."""
        return replace(self, **changes)

    # -- encoders -------------------------------------------------------------------------------

    @property
    def pole_encoder(self) -> EncoderQuantizer:
        """The pole encoder's counts <-> radians (shared with the MuJoCo rig's sensors)."""
        return self._pole  # type: ignore[attr-defined]

    @property
    def cart_encoder(self) -> EncoderQuantizer:
        """The cart encoder's counts <-> metres."""
        return self._cart  # type: ignore[attr-defined]

    def theta_from_counts(self, counts: int) -> float:
        """Pole angle [rad] (not wrapped) at pole encoder reading ``counts``."""
        return self.pole_reference_rad + (counts - self.pole_reference_counts) * self._pole.step

    def x_from_counts(self, counts: int) -> float:
        """Cart position [m] at cart encoder reading ``counts``."""
        return self.cart_reference_m + (counts - self.cart_reference_counts) * self._cart.step

    # -- motor ----------------------------------------------------------------------------------

    def fraction_from_force(self, force_n: float) -> float:
        """Fraction of the driver's full scale for ``force_n`` [N], dead band compensated."""
        if force_n == 0.0:
            return 0.0
        d = self.deadband_fraction
        magnitude = d + (1.0 - d) * abs(force_n) / self.newtons_per_full_scale
        return math.copysign(magnitude, force_n)

    def motor_command(self, force_n: float) -> int:
        """Motor command [1/32767 of full scale] for ``force_n`` [N].

        Raises
        ------
        ftsmc.envs.hardware.protocol.ProtocolError
            ``NON_FINITE`` for NaN or inf, ``OUT_OF_RANGE`` beyond full scale: such a force has
            no motor command, so nothing can be sent for it.
        """
        return motor_command_from_fraction(self.fraction_from_force(force_n))

    def force_from_command(self, motor_command: int) -> float:
        """Force [N] the driver produces at ``motor_command`` (the inverse map, dead band 0 N)."""
        f = motor_command / MOTOR_COMMAND_MAX
        d = self.deadband_fraction
        if abs(f) <= d:
            return 0.0
        return math.copysign((abs(f) - d) / (1.0 - d) * self.newtons_per_full_scale, f)

    def command_limit(self, force_limit_n: float) -> int:
        """CONFIGURE ``command_limit``: the motor command of ``force_limit_n`` [N], the largest
        any force the guard lets through can map to (rounding is monotonic)."""
        if not (_is_number(force_limit_n) and 0 < force_limit_n <= self.max_force_n):
            raise ConfigError("force_limit_n", f"0 < force_limit_n <= calibration.motor."
                              f"max_force_n = {self.max_force_n:g} N", force_limit_n)
        return max(1, self.motor_command(force_limit_n))


#: The reference rig: what ``ftsmc rig-emulator`` implements by default and
#: ``examples/calibration.toml`` writes out. A 1024-line (4096 counts/rev) pole encoder, a
#: 512-line (2048 counts/rev) encoder on a 10 mm belt pulley (30.7 um per count), a driver whose
#: full scale is 25 N with a 20 N rating, end-stop switches at +-0.47 m (hard stops at 0.5 m).
REFERENCE_CALIBRATION = Calibration.from_dict({
    "pole_encoder": {"counts_per_rev": 4096, "reference_counts": 0, "reference_rad": "hanging"},
    "cart_encoder": {"counts_per_rev": 2048, "pulley_radius_m": 0.01, "reference_counts": 0,
                     "reference_m": 0.0},
    "motor": {"newtons_per_full_scale": 25.0, "deadband_fraction": 0.0, "max_force_n": 20.0},
    "limits": {"end_stop_m": 0.47, "soft_rail_limit_m": 0.45},
})


def load_calibration(source: Calibration | Mapping[str, Any] | str | PathLike[str] | None
                     ) -> Calibration:
    """A :class:`Calibration` from itself, a dict of tables, or a TOML path; ``None`` gives
    :data:`REFERENCE_CALIBRATION`."""
    if source is None:
        return REFERENCE_CALIBRATION
    if isinstance(source, Calibration):
        return source
    if isinstance(source, Mapping):
        return Calibration.from_dict(source)
    if isinstance(source, (str, PathLike)):
        return Calibration.from_toml(source)
    raise ConfigError("calibration", "a Calibration, a dict of tables or a TOML path", source)
