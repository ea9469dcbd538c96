"""The safety guard that sits in front of every actuator (analytic, MuJoCo and hardware).

MuJoCo silently clamps ``inf`` to ``ctrlrange`` and a motor driver may do anything with a NaN, so
no backend may see a command that has not passed :func:`command_from_action` and
:meth:`SafetyGuard.filter` (``docs/guard.md`` has the full table):

0. the raw action is checked before any conversion, by one function on every path (the analytic
   plants, the MuJoCo rig, the hardware adapter, the Gymnasium env, the batch engine through
   :func:`command_array`): only a real number, a plain float or integer numpy array of shape
   ``(1,)`` or a list or tuple of one real number passes. A complex (``19j``,
   ``np.array([15+15j])``), a string or bytes (``'5'``, ``b'5'``), a bool (``True``,
   ``np.True_``, a bool array), a masked array, an object array, ``None``, a wrong shape or
   length and anything else raises :class:`UnsafeCommandError` whatever ``nonfinite`` says: it
   is a bug in the caller, never coerced (``np.asarray(np.array([15+15j]), float)`` would give
   15 N, ``float('5')`` 5 N, ``float(True)`` 1 N);
1. non-finite commands are never sent: ``nonfinite="raise"`` raises :class:`UnsafeCommandError`,
   ``nonfinite="stop"`` sends zero force and stops the run (a safe stop); counted either way;
2. the force is clamped to ``[-force_limit_n, force_limit_n]`` (counted);
3. an optional rate limit [N/s] bounds the change per control period (counted);
4. soft rail limits: once ``|x| > soft_rail_limit_m`` the guard sends zero force and reports a stop
   reason, so the run ends before the cart reaches the end stop (counted).

Stops latch: after a safe stop (soft limit or non-finite command with ``nonfinite="stop"``) every
later command is answered with zero force and the same reason until :meth:`SafetyGuard.reset`,
so no backend can drive again by accident. The plants go further: after a refusal, a stop or any
``LAST`` their ``step()`` raises :class:`PlantStoppedError` ("stopped: call reset() before
step()") until an explicit ``reset()``, the only place a hardware adapter re-arms and homes.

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

from ftsmc.errors import ConfigError, RunStoppedError, SafetyStopError

from .plant_params import CONTROL_TIMESTEP_S

__all__ = ["ActionShapeError", "GuardArray", "PlantStoppedError", "SafetyGuard",
           "UnsafeCommandError", "command_array", "command_from_action", "nonfinite_refusal",
           "nonfinite_stop", "real_command", "refusal", "refusal_message", "soft_limit_stop",
           "stop_cause", "stopped_error"]


class UnsafeCommandError(SafetyStopError, ValueError):
    """A command that must never reach an actuator: every refusal of the guard raises it.

    A :class:`~ftsmc.errors.SafetyStopError` (the command line exits 1, "run stopped"); still a
    ``ValueError`` for callers that catch that. The message always has the shape of
    :func:`refusal_message`: ``action <value> (<type>) refused by the safety guard: <constraint>
    (never sent to the actuator)``.
    """


class ActionShapeError(UnsafeCommandError, ConfigError):
    """An action of the wrong shape or length (not one number, shape ``(1,)``): refused before
    any backend sees it.

    Both an :class:`UnsafeCommandError` (same message shape as every refusal) and a
    :class:`~ftsmc.errors.ConfigError` naming ``action`` (the controller or caller passes the
    wrong thing: exit code 2).
    """

    def __init__(self, value: object, constraint: str = "not one real number (shape (1,))"):
        ConfigError.__init__(self, "action", constraint, value)
        message = refusal_message(value, constraint)
        self.args = (message,)
        self.cause = message


class PlantStoppedError(RunStoppedError):
    """``step()`` on a plant that is stopped: it was never reset, its run ended (``LAST``), or
    its last ``step()`` raised (a refused command, a fault, a lost link). Every plant then waits
    for an explicit ``reset()``: nothing is sent, the hardware is never re-armed and never homed
    by ``step()``. Message: ``stopped: call reset() before step() (<why>)``, one line."""


def stopped_error(reason: str | None) -> PlantStoppedError:
    """The :class:`PlantStoppedError` of a plant stopped for ``reason`` (``None``: never reset)."""
    why = "never reset" if reason is None else "the run ended: " + " ".join(str(reason).split())
    return PlantStoppedError(f"stopped: call reset() before step() ({why})")


def stop_cause(exc: BaseException) -> str:
    """The one-line stop reason a plant keeps when its ``step()`` raised ``exc``: the cause of a
    :class:`~ftsmc.errors.RunStoppedError` (a refusal, a fault), else the exception itself."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, str) and cause:
        return cause
    return " ".join(f"step() raised {type(exc).__name__}: {exc}".split())


# -- what an action may be ------------------------------------------------------------------

#: The constraint each refusal names (the table of docs/guard.md).
NOT_REAL = "not a real number"
NOT_FINITE = "not finite"
OVERFLOW = "not a finite real number (overflows a float)"
NOT_REAL_ARRAY = "not a real (float or integer) array"
MASKED = "a masked array, whatever its mask (pass a plain numpy array)"
SUBCLASS = "an array subclass (pass a plain numpy array)"
NESTED = "a list or tuple must hold one real number"


def _describe(value: object) -> str:
    """``value`` as one short line for an error message: its repr (whitespace collapsed, at most
    80 characters) and its type (an array's dtype and shape too)."""
    try:
        text = " ".join(repr(value).split())
    except Exception:  # noqa: BLE001 -- a broken __repr__ must not hide the refusal
        text = "<unprintable>"
    if len(text) > 80:
        text = text[:77] + "..."
    cls = type(value)
    kind = f"numpy.{cls.__name__}" if cls.__module__ == "numpy" else cls.__name__
    if isinstance(value, np.ndarray):
        kind += f", dtype {value.dtype}, shape {value.shape}"
    return f"{text} ({kind})"


def refusal_message(value: object, constraint: str) -> str:
    """The one message shape of every refusal: the value, its type, the violated constraint."""
    return (f"action {_describe(value)} refused by the safety guard: {constraint} "
            "(never sent to the actuator)")


def refusal(value: object, constraint: str) -> UnsafeCommandError:
    """The :class:`UnsafeCommandError` refusing ``value`` for ``constraint``."""
    return UnsafeCommandError(refusal_message(value, constraint))


def real_command(value: object, shown: object = None) -> float:
    """``value`` as a Python float if it is a real number, else :class:`UnsafeCommandError`.

    Real numbers: ``float`` (and subclasses), ``int``, :class:`fractions.Fraction` and any other
    :class:`numbers.Real`, numpy's real scalars (``np.float16`` to ``np.longdouble``,
    ``np.int*``, ``np.uint*``). Refused: bools (Python and numpy), complex numbers (even
    ``1+0j``), strings, bytes, ``None``, :class:`decimal.Decimal` (not a ``numbers.Real``),
    ``np.timedelta64``, arrays, and a value whose float overflows (``10**400``,
    ``np.longdouble("1e400")``). Nothing is coerced on the way to an actuator. NaN and inf pass:
    the guard's ``nonfinite`` option decides (:meth:`SafetyGuard.filter`). ``shown``: the action
    to name in the error (the array or list that held ``value``), ``value`` itself if None."""
    if value.__class__ is float:
        return value
    if shown is None:
        shown = value
    if isinstance(value, (bool, np.bool_, np.timedelta64)) or not isinstance(value, Real):
        raise refusal(shown, NOT_REAL)
    try:
        force = float(value)
    except (OverflowError, TypeError, ValueError) as exc:  # a huge int, an exotic Real
        raise refusal(shown, OVERFLOW) from exc
    if not math.isfinite(force) and _finite(value):
        raise refusal(shown, OVERFLOW)  # np.longdouble("1e400") gives inf silently
    return force


def _finite(value: object) -> bool:
    try:
        return bool(np.isfinite(value))
    except TypeError:
        return False


def command_from_action(action: object) -> float:
    """The one check of a raw action, on every path, before any conversion: the command [N] as
    a Python float (NaN and inf included: the guard's ``nonfinite`` option decides).

    Accepted: a real number (:func:`real_command`); a plain ``numpy.ndarray`` of shape ``(1,)``
    with a float or integer dtype; a list or tuple of one real number. Everything else raises
    :class:`UnsafeCommandError` (a wrong shape or length its subclass
    :class:`ActionShapeError`): complex, string, bytes, bool and object arrays, masked arrays
    (even with no element masked), other array subclasses, 0-d and multi-element arrays, nested
    or empty lists, ``None``, objects that only offer ``__float__`` or ``__array__``.
    """
    cls = action.__class__
    if cls is float:
        return action
    if cls is np.ndarray:
        if action.shape == (1,) and action.dtype.kind == "f" and action.itemsize <= 8:
            return float(action[0])  # the usual array: float64 (float16, float32 exactly)
        return _array_command(action)
    if isinstance(action, np.ndarray):
        raise refusal(action, MASKED if isinstance(action, np.ma.MaskedArray) else SUBCLASS)
    if cls is list or cls is tuple:
        if len(action) != 1:
            raise ActionShapeError(action, f"not one real number (length 1, got {len(action)})")
        if isinstance(action[0], (list, tuple, np.ndarray)):
            raise refusal(action, NESTED)
        return real_command(action[0], action)
    return real_command(action)


def _array_command(action: np.ndarray) -> float:
    """A plain array that is not the usual float array of shape ``(1,)``."""
    if action.dtype.kind not in "fiu":
        raise refusal(action, NOT_REAL_ARRAY)
    if action.shape != (1,):
        raise ActionShapeError(action, f"not one real number (shape (1,), got {action.shape})")
    return real_command(action[0], action)


def command_array(action: object, n: int) -> np.ndarray:
    """The same check for ``n`` rigs (the batch engine): a plain float or integer array of shape
    ``(n,)`` (returned as float64, a float64 array itself), a list or tuple of ``n`` real numbers,
    or one real number for every rig; else :class:`UnsafeCommandError` as
    :func:`command_from_action`."""
    if action.__class__ is np.ndarray:
        if action.shape == (n,) and action.dtype.kind == "f" and action.itemsize <= 8:
            return np.asarray(action, dtype=float)
        if action.dtype.kind not in "fiu":
            raise refusal(action, NOT_REAL_ARRAY)
        if action.shape != (n,):
            raise ActionShapeError(action, f"{n} real numbers (shape ({n},), got "
                                   f"{action.shape})")
        return np.array([real_command(v, action) for v in action])
    if isinstance(action, np.ndarray):
        raise refusal(action, MASKED if isinstance(action, np.ma.MaskedArray) else SUBCLASS)
    if action.__class__ is list or action.__class__ is tuple:
        if len(action) != n:
            raise ActionShapeError(action, f"{n} real numbers (length {n}, got {len(action)})")
        return np.array([real_command(v, action) for v in action])
    return np.full(n, real_command(action))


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
                 control_timestep_s: float = CONTROL_TIMESTEP_S.default,
                 soft_rail_limit_m: float = math.inf,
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

    @property
    def max_step_n(self) -> float:
        """The most the force may change in one control period [N] (``inf``: no rate
        limit)."""
        return self._max_step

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
                raise UnsafeCommandError(nonfinite_refusal(force_n))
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
    return refusal_message(force_n, NOT_FINITE)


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

    @property
    def rate_limited(self) -> bool:
        """Whether any rig's rate limit is finite (else no rig's last force is kept)."""
        return self._rate_limited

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
