"""Excitation for identifying the cart-pendulum: a force signal and a safe centring loop.

The rig is identified from its own logs (``ftsmc identify``), and a log identifies only what it
excites. :class:`ExcitationSignal` is a deterministic force schedule that repeats with period
``chirp_s + prbs_s + free_s``:

1. a logarithmic chirp of amplitude ``amplitude_n`` from ``chirp_f0_hz`` to ``chirp_f1_hz``:
   it crosses the hanging pendulum's resonance (``sqrt(3 g / (2 l)) / 2 pi`` = 0.86 Hz for the
   0.5 m rod), so the pole swings widely and its length, mass and the coupling to the cart show;
2. a pseudo-random binary sequence of +-``prbs_amplitude_n`` held for random multiples of
   ``prbs_hold_s`` (seeded): broadband, many cart velocity reversals (Coulomb friction, delay);
3. a free segment without excitation: the pole's free swing decays (pivot damping).

:class:`ExcitationController` adds the signal to a cart-centring PD loop
``u = e(t) - k_x x - k_v x'`` and keeps the cart off the end stops: inside ``rail_guard_m`` of
``rail_limit_m`` it drops the excitation and brakes toward the centre. Every force is clamped to
``u_limit``. It drives the pole hanging (no balancing), so it runs the same on the MuJoCo rig
and on hardware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .controller import Controller
from .errors import ConfigError
from .params import Options, Param, param

__all__ = ["CONTROLLER_PARAMS", "ExcitationController", "ExcitationSignal"]

_GAIN = {"low": 0.0, "low_open": True, "high": 1e4}
_RAIL = {"unit": "m", "low": 0.0, "low_open": True, "high": 100.0}
#: The keywords of :class:`ExcitationController` beside the signal (the scenario's
#: ``controller`` keys of ``law = "excite"``), declared once: its defaults and its checks.
CONTROLLER_PARAMS = {
    "center_kx_n_m": Param("excite: centring stiffness", "N/m", default=20.0, **_GAIN),
    "center_kv_ns_m": Param("excite: centring damping", "N s/m", default=6.0, **_GAIN),
    "rail_limit_m": Param("excite: rail brake position", default=0.4, **_RAIL),
    "rail_guard_m": Param("excite: rail brake band", default=0.1, **_RAIL),
}


_SEGMENT = {"unit": "s", "low": 0.0, "high": 3600.0}
_FREQUENCY = {"unit": "Hz", "low": 0.0, "low_open": True, "high": 1e3}
_LEVEL = {"unit": "N", "low": 0.0, "high": 1e3}


@dataclass(frozen=True)
class ExcitationSignal(Options):
    """Force schedule [N] of the identification experiment (see the module docstring), one
    declared field each (:mod:`ftsmc.params`); the segments repeat after :attr:`period_s`.

    Two relations are :meth:`check`'s (coupled): ``chirp_s + prbs_s + free_s > 0`` and
    ``chirp_f0_hz < chirp_f1_hz``.
    """

    PARAM_PREFIX = "controller."

    chirp_s: float = param(8.0, "excite: chirp segment", **_SEGMENT)
    prbs_s: float = param(6.0, "excite: PRBS segment", **_SEGMENT)
    free_s: float = param(6.0, "excite: free-swing segment", **_SEGMENT)
    amplitude_n: float = param(4.0, "excite: chirp amplitude", **_LEVEL)
    chirp_f0_hz: float = param(0.3, "excite: chirp start frequency", **_FREQUENCY)
    chirp_f1_hz: float = param(3.0, "excite: chirp end frequency", **_FREQUENCY)
    prbs_amplitude_n: float = param(3.0, "excite: PRBS level", **_LEVEL)
    prbs_hold_s: float = param(0.05, "excite: shortest PRBS hold", "s", low=0.0, low_open=True,
                               high=60.0)
    prbs_max_hold: int = param(6, "excite: longest PRBS hold / shortest", kind="integer",
                               low=1, high=1000)
    seed: int = param(0, "excite: PRBS seed", kind="integer", low=0, high=2**32 - 1)

    def check(self) -> None:
        """The coupled checks (after the declarations'), then the PRBS levels drawn once."""
        if not self.period_s > 0:
            raise ConfigError("controller.chirp_s", "chirp_s + prbs_s + free_s > 0 [s]",
                              self.period_s)
        if not self.chirp_f0_hz < self.chirp_f1_hz:
            raise ConfigError("controller.chirp_f1_hz",
                              f"chirp_f1_hz > chirp_f0_hz = {self.chirp_f0_hz}", self.chirp_f1_hz)
        # The PRBS levels over one segment, drawn once: the schedule is a pure function of t.
        rng = np.random.default_rng(self.seed)
        n = max(1, math.ceil(self.prbs_s / self.prbs_hold_s))
        holds = rng.integers(1, self.prbs_max_hold + 1, size=n)
        edges = np.concatenate(([0.0], np.cumsum(holds) * self.prbs_hold_s))
        levels = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * rng.choice((-1.0, 1.0))
        self._set("_prbs_edges", edges)
        self._set("_prbs_levels", levels)

    @property
    def period_s(self) -> float:
        """Length of one schedule [s]; it repeats after that."""
        return self.chirp_s + self.prbs_s + self.free_s

    def segment(self, t: float) -> str:
        """``"chirp"``, ``"prbs"`` or ``"free"`` at time ``t`` [s]."""
        tau = t % self.period_s
        if tau < self.chirp_s:
            return "chirp"
        return "prbs" if tau < self.chirp_s + self.prbs_s else "free"

    def force(self, t: float) -> float:
        """Excitation force [N] at time ``t`` [s] (before the centring loop and the clamp)."""
        tau = t % self.period_s
        if tau < self.chirp_s:
            # Logarithmic chirp: instantaneous frequency f0 (f1/f0)^(tau/T), phase its integral.
            f0, T = self.chirp_f0_hz, self.chirp_s
            k = math.log(self.chirp_f1_hz / f0) / T
            phase = 2.0 * math.pi * f0 * (math.exp(k * tau) - 1.0) / k
            return self.amplitude_n * math.sin(phase)
        tau -= self.chirp_s
        if tau < self.prbs_s:
            i = int(np.searchsorted(self._prbs_edges, tau, side="right")) - 1
            return self.prbs_amplitude_n * float(self._prbs_levels[min(i, len(self._prbs_levels)
                                                                     - 1)])
        return 0.0


class ExcitationController(Controller):
    """Identification experiment: :class:`ExcitationSignal` on a cart-centring PD loop.

    Parameters
    ----------
    signal : the force schedule.
    dt : control period [s]; u_limit : force clamp [N] (finite).
    center_kx_n_m, center_kv_ns_m : centring gains [N/m], [N s/m].
    rail_limit_m : the soft rail limit the cart must stay inside [m];
    rail_guard_m : within this distance of it the excitation stops and the cart is braked.

    Call :meth:`compute_cart_pole` (it needs the cart state).
    """

    name = "excite"
    uses_cart_state = True
    internal_fields = ("excitation_n", "segment")

    def __init__(self, signal: ExcitationSignal | None = None, *, dt: float,
                 u_limit: float = 15.0,
                 center_kx_n_m: float = CONTROLLER_PARAMS["center_kx_n_m"].default,
                 center_kv_ns_m: float = CONTROLLER_PARAMS["center_kv_ns_m"].default,
                 rail_limit_m: float = CONTROLLER_PARAMS["rail_limit_m"].default,
                 rail_guard_m: float = CONTROLLER_PARAMS["rail_guard_m"].default):
        super().__init__(dt, u_limit)
        if not math.isfinite(self.u_limit):
            raise ConfigError("controller.u_limit", "a finite force limit [N] for 'excite'",
                              u_limit)
        center_kx_n_m, center_kv_ns_m, rail_limit_m, rail_guard_m = (
            CONTROLLER_PARAMS[name].check(f"controller.{name}", value) for name, value in
            (("center_kx_n_m", center_kx_n_m), ("center_kv_ns_m", center_kv_ns_m),
             ("rail_limit_m", rail_limit_m), ("rail_guard_m", rail_guard_m)))
        # Coupled (the band's bound is the limit): after the declarations' checks.
        if not rail_guard_m < rail_limit_m:
            raise ConfigError("controller.rail_guard_m", f"rail_guard_m < rail_limit_m = "
                              f"{rail_limit_m}", rail_guard_m)
        self.signal = signal if signal is not None else ExcitationSignal()
        self.kx, self.kv = float(center_kx_n_m), float(center_kv_ns_m)
        self.rail_limit_m, self.rail_guard_m = float(rail_limit_m), float(rail_guard_m)
        self.reset()

    def reset(self) -> None:
        self._last = (0.0, 0.0)

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        raise TypeError("ExcitationController needs the cart state: call compute_cart_pole()")

    def compute_cart_pole(self, t: float, theta: float, theta_dot: float, x: float,
                          x_dot: float, r: float, r_dot: float, r_ddot: float) -> float:
        """Force [N]: excitation plus centring, braked near the rail limit, clamped."""
        e = self.signal.force(t)
        u = e - self.kx * x - self.kv * x_dot
        if abs(x) > self.rail_limit_m - self.rail_guard_m and x * x_dot > 0.0:
            # Heading for the rail limit: no excitation, and at least the centring loop's
            # stiffness doubled (a bounded brake, the clamp still applies).
            e = 0.0
            u = -2.0 * (self.kx * x + self.kv * x_dot)
        segment = ("chirp", "prbs", "free").index(self.signal.segment(t))
        self._last = (e, float(segment))
        return self._limit(u)

    def internals(self):
        return self._last

