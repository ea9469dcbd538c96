"""The safety guard that sits in front of every actuator (analytic, MuJoCo and hardware).

MuJoCo silently clamps ``inf`` to ``ctrlrange`` and a motor driver may do anything with a NaN, so
no backend may see a command that has not passed :meth:`SafetyGuard.filter`:

0. a command that is not a real number (a complex such as ``19j``, a string, a bool, ``None``,
   an array) raises :class:`UnsafeCommandError` whatever ``nonfinite`` says: it is a bug in the
   caller, never coerced (``float(19j)`` would fail, ``float(np.complex128(19j))`` gives 0 and
   a device codec may send ``|19j| = 19 N``);
1. non-finite commands are never sent: ``nonfinite="raise"`` raises :class:`UnsafeCommandError`,
   ``nonfinite="stop"`` sends zero force and stops the run (a safe stop); counted either way;
2. the force is clamped to ``[-force_limit_n, force_limit_n]`` (counted);
3. an optional rate limit [N/s] bounds the change per control period (counted);
4. soft rail limits: once ``|x| > soft_rail_limit_m`` the guard sends zero force and reports a stop
   reason, so the run ends before the cart reaches the end stop (counted).

Stops latch: after a safe stop (soft limit or non-finite command with ``nonfinite="stop"``) every
later command is answered with zero force and the same reason until :meth:`SafetyGuard.reset`,
so no backend can drive again by accident (a hardware adapter re-arms only through a reset).

:class:`GuardArray` is the same filter on arrays of ``N`` rigs (the batch engine), built from the
:class:`SafetyGuard` configurations, with the same order of checks, counters and messages
(:func:`nonfinite_refusal`, :func:`nonfinite_stop`, :func:`soft_limit_stop`); a test compares it
with ``N`` scalar guards. The scalar guard keeps its own branchy path: numpy's per-call cost makes
a one-rig array filter about 40 times slower than :meth:`SafetyGuard.filter` (measured), and the
filter runs on every control period of every backend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real

import numpy as np

from ftsmc.errors import ConfigError, SafetyStopError

__all__ = ["ActionShapeError", "GuardArray", "SafetyGuard", "UnsafeCommandError",
           "nonfinite_refusal", "nonfinite_stop", "real_command", "soft_limit_stop"]


class UnsafeCommandError(SafetyStopError, ValueError):
    """A command that must never reach an actuator (NaN, inf, or not a real number).

    A :class:`~ftsmc.errors.SafetyStopError` (the command line exits 1, "run stopped"); still a
    ``ValueError`` for callers that catch that.
    """


class ActionShapeError(UnsafeCommandError, ConfigError):
    """An action that is not one number (shape ``(1,)``): refused before any backend sees it.

    Both an :class:`UnsafeCommandError` and a :class:`~ftsmc.errors.ConfigError` naming
    ``action`` (the controller or caller passes the wrong thing: exit code 2).
    """

    def __init__(self, value: object):
        ConfigError.__init__(self, "action", "one real number, shape (1,) (never sent to the "
                             "actuator)", value)
        self.cause = str(self)


def real_command(value: object) -> float:
    """``value`` as a Python float if it is a real number (``float``, ``int``, numpy real
    scalars), else :class:`UnsafeCommandError`. Bools, complex numbers (even ``1+0j``), strings,
    ``None`` and arrays are refused: nothing is coerced on the way to an actuator."""
    if value.__class__ is float:
        return value
    if isinstance(value, bool) or not isinstance(value, Real):
        raise UnsafeCommandError(
            f"force command {value!r} ({type(value).__name__}) is not a real number: refused by "
            "the safety guard (never sent to the actuator)")
    try:
        return float(value)
    except (OverflowError, TypeError, ValueError) as exc:  # a huge int, an exotic Real
        raise UnsafeCommandError(
            f"force command {repr(value)[:40]} is not a finite real number: refused by the "
            "safety guard (never sent to the actuator)") from exc


class SafetyGuard:
    """Command filter shared by every backend.

    Parameters
    ----------
    force_limit_n : magnitude limit [N] (``inf`` = none), > 0.
    rate_limit_n_per_s : max ``|dF/dt|`` [N/s] (``inf`` = none), > 0.
    control_timestep_s : period [s] used by the rate limit.
    soft_rail_limit_m : ``|x|`` [m] beyond which the run is stopped (``inf`` = never), > 0.
    nonfinite : ``"raise"`` or ``"stop"`` -- what a NaN/inf command does.
    """

    def __init__(self, force_limit_n: float = math.inf, rate_limit_n_per_s: float = math.inf,
                 control_timestep_s: float = 1e-3, soft_rail_limit_m: float = math.inf,
                 nonfinite: str = "raise"):
        for name, v in (("force_limit_n", force_limit_n),
                        ("rate_limit_n_per_s", rate_limit_n_per_s),
                        ("control_timestep_s", control_timestep_s),
                        ("soft_rail_limit_m", soft_rail_limit_m)):
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
                    and not math.isnan(v)):
                raise ConfigError(f"guard.{name}", f"{name} > 0 (inf allowed)", v)
        if nonfinite not in ("raise", "stop"):
            raise ConfigError("guard.nonfinite", "one of ('raise', 'stop')", nonfinite)
        self.force_limit_n = float(force_limit_n)
        self.rate_limit_n_per_s = float(rate_limit_n_per_s)
        self.control_timestep_s = float(control_timestep_s)
        self.soft_rail_limit_m = float(soft_rail_limit_m)
        self.nonfinite = nonfinite
        self._max_step = self.rate_limit_n_per_s * self.control_timestep_s
        self.reset()

    def reset(self) -> None:
        """Zero the counters and the rate limiter's memory (the last command is 0 N)."""
        self.counters = {"nonfinite": 0, "clamped": 0, "rate_limited": 0, "soft_limit_stops": 0}
        self.last_force_n = 0.0
        #: The latched stop reason, ``None`` while commands may pass.
        self.stopped: str | None = None

    def filter(self, force_n: float, position_m: float = 0.0) -> tuple[float, str | None]:
        """The force that may be sent for the requested ``force_n`` at cart position
        ``position_m``, and a stop reason (``None`` while the run may go on)."""
        if force_n.__class__ is not float:  # the hot path passes floats: one identity check
            force_n = real_command(force_n)
        if self.stopped is not None:
            self.last_force_n = 0.0
            return 0.0, self.stopped
        if not math.isfinite(force_n):
            self.counters["nonfinite"] += 1
            self.last_force_n = 0.0
            if self.nonfinite == "raise":
                raise UnsafeCommandError(
                    f"non-finite force command {force_n!r} N rejected by the safety guard "
                    "(never sent to the actuator)"
                )
            self.stopped = f"safe stop: non-finite force command {force_n!r} N"
            return 0.0, self.stopped
        if not abs(position_m) <= self.soft_rail_limit_m:
            self.counters["soft_limit_stops"] += 1
            self.last_force_n = 0.0
            self.stopped = (f"safe stop: cart at x = {position_m:.4f} m beyond the soft rail limit "
                            f"{self.soft_rail_limit_m:g} m")
            return 0.0, self.stopped
        lim = self.force_limit_n
        if force_n > lim:
            force_n = lim
            self.counters["clamped"] += 1
        elif force_n < -lim:
            force_n = -lim
            self.counters["clamped"] += 1
        step = self._max_step
        last = self.last_force_n
        if force_n - last > step:
            force_n = last + step
            self.counters["rate_limited"] += 1
        elif last - force_n > step:
            force_n = last - step
            self.counters["rate_limited"] += 1
        self.last_force_n = force_n
        return force_n, None


# -- the guard on arrays --------------------------------------------------------------------


def nonfinite_refusal(force_n: float) -> str:
    """The message of :class:`UnsafeCommandError` for a NaN/inf command."""
    return (f"non-finite force command {force_n!r} N rejected by the safety guard "
            "(never sent to the actuator)")


def nonfinite_stop(force_n: float) -> str:
    """The stop reason of a NaN/inf command with ``nonfinite="stop"``."""
    return f"safe stop: non-finite force command {force_n!r} N"


def soft_limit_stop(position_m: float, limit_m: float) -> str:
    """The stop reason of the soft rail limit."""
    return (f"safe stop: cart at x = {position_m:.4f} m beyond the soft rail limit "
            f"{limit_m:g} m")


def _all_within(values: np.ndarray, bound: float) -> bool:
    """A quick sufficient test of ``|v| <= bound`` for every ``v`` of ``values`` (False
    sends the caller to its exact, element-wise test): with no finite bound (``inf`` or the
    largest float) it is "every value finite", a count of the finite ones. Two cheap array calls
    instead of three dearer ones, the all-reduction among them, at every step of a batch."""
    if bound >= _LARGEST_FLOAT:
        return np.count_nonzero(np.isfinite(values)) == values.size
    return bool(np.maximum.reduce(np.abs(values)) <= bound)  # nan compares False


_LARGEST_FLOAT = float(np.finfo(float).max)


class GuardArray:
    """``N`` :class:`SafetyGuard` s applied to arrays: :meth:`filter` takes the commands
    ``(N,)`` [N] and the cart positions ``(N,)`` [m] of ``N`` rigs and does, rig by rig and with
    the same arithmetic, what :meth:`SafetyGuard.filter` does (same order of checks, counters
    and messages). A rig's run ends at its first stop or refusal, so stops need no latch here.

    Parameters
    ----------
    guards : sequence of SafetyGuard
        The configurations (their public limits); the guards themselves are not used.
    """

    def __init__(self, guards: Sequence[SafetyGuard]):
        guards = list(guards)
        self.n = n = len(guards)
        self.force_limit_n = np.array([g.force_limit_n for g in guards])
        self.soft_rail_limit_m = np.array([g.soft_rail_limit_m for g in guards])
        self.max_step_n = np.array([g.rate_limit_n_per_s * g.control_timestep_s
                                    for g in guards])
        self.stop_on_nonfinite = np.array([g.nonfinite == "stop" for g in guards])
        self._rate_limited = bool(np.isfinite(self.max_step_n).any())
        self._finite_force_limit_n = np.minimum(self.force_limit_n, np.finfo(float).max)
        self._smallest_force_limit_n = float(self._finite_force_limit_n.min())
        self._smallest_soft_limit_m = float(self.soft_rail_limit_m.min())
        self.reset(n)

    def reset(self, n: int | None = None) -> None:
        """Zero the counters and the last forces."""
        n = self.n if n is None else n
        self.counters = {k: np.zeros(n, dtype=np.int64)
                         for k in ("nonfinite", "clamped", "rate_limited", "soft_limit_stops")}
        self.last_force_n = np.zeros(n)

    def filter(self, u: np.ndarray, x: np.ndarray, active: np.ndarray):
        """Forces to send ``(N,)``, the rigs stopped now (bool ``(N,)`` or ``None``), and
        ``{rig: reason}`` of every stop and refusal; ``refused`` rigs (``nonfinite="raise"``)
        are the keys whose rig is not in the stopped mask. Only ``active`` rigs count."""
        stopped = None
        reasons: dict[int, str] = {}
        force = u
        # One check for the usual step: every command finite and within its limit (nan and inf
        # fail it), so that nothing is refused or clamped.
        within = _all_within(u, self._smallest_force_limit_n) or \
            bool((np.abs(u) <= self._finite_force_limit_n).all())
        if not within:
            force, stopped, active = self._nonfinite(u, active, reasons)
        # Checked even on an unlimited rail: a NaN position stops the run, as in the scalar guard.
        stopped = self._soft_limit(x, active, stopped, reasons)
        if not within:
            force = self._clamp(force, active, stopped)
        if self._rate_limited:
            force = self._rate_limit(force, active, stopped)
        if stopped is not None:
            force = np.where(stopped, 0.0, force)
        if self._rate_limited:
            self.last_force_n = np.where(active, force, self.last_force_n)
        return force, stopped, reasons

    def _nonfinite(self, u, active, reasons):
        """Non-finite commands: never passed on (not even for a rig that is no longer running);
        an active rig's refusal or stop. Returns the forces, the stopped mask (or ``None``) and
        the rigs still to be guarded."""
        finite = np.isfinite(u)
        if finite.all():
            return u, None, active
        force = np.where(finite, u, 0.0)
        if finite[active].all():
            return force, None, active
        stopped = np.zeros(self.n, dtype=bool)
        bad = active & ~finite
        self.counters["nonfinite"] += bad
        for i in np.flatnonzero(bad):
            stop = bool(self.stop_on_nonfinite[i])
            reasons[int(i)] = (nonfinite_stop if stop else nonfinite_refusal)(float(u[i]))
            stopped[i] = stop
        return force, stopped, active & (~bad | stopped)

    def _soft_limit(self, x, active, stopped, reasons):
        soft = self.soft_rail_limit_m
        if _all_within(x, self._smallest_soft_limit_m):
            return stopped
        inside = np.abs(x) <= soft
        if inside.all():
            return stopped
        beyond = active & ~inside
        if stopped is not None:
            beyond &= ~stopped
        if not beyond.any():
            return stopped
        self.counters["soft_limit_stops"] += beyond
        for i in np.flatnonzero(beyond):
            reasons[int(i)] = soft_limit_stop(float(x[i]), float(soft[i]))
        return beyond if stopped is None else (stopped | beyond)

    def _clamp(self, force, active, stopped):
        lim = self.force_limit_n
        high = force > lim
        low = force < -lim
        clamped = high | low
        if clamped.any():
            counted = clamped & active
            if stopped is not None:
                counted &= ~stopped
            self.counters["clamped"] += counted
            force = np.where(high, lim, np.where(low, -lim, force))
        return force

    def _rate_limit(self, force, active, stopped):
        step, last = self.max_step_n, self.last_force_n
        up = force - last > step
        down = last - force > step
        counted = (up | down) & active
        if stopped is not None:
            counted &= ~stopped
        self.counters["rate_limited"] += counted
        return np.where(up, last + step, np.where(down, last - step, force))
