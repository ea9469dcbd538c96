"""Named, reproducible baselines behind the same :class:`~ftsmc.controller.Controller` interface.

The paper compares against an unidentified "method in [14]" (paper note 18); we compare against:

* :class:`BoundaryLayerSMC` -- conventional SMC on the linear surface ``s = e2 + lambda e1``
  with a boundary layer ``sat(s / Phi)``.
* :class:`NonsingularTSM` -- the non-singular terminal sliding mode of Feng, Yu and Man (2002),
  ``s = e1 + (1/beta) sig(e2)^(p/q)`` with odd ``p > q`` and ``1 < p/q < 2``, reaching term
  ``K sgn(s)`` (``switching="sgn"``) or ``K sat(s / Phi)`` (``switching="sat"``).
* :class:`LinearStateFeedback` -- an LQR (``LinearStateFeedback.lqr``) or PD
  (``LinearStateFeedback.pd``) stabiliser on the nominal model linearised at the origin, with
  reference feed-forward. For the pendulum it balances the pole near upright.
"""

from __future__ import annotations

import math

import numpy as np

from .controller import Controller, saturate, sgn
from .errors import ConfigError
from .models import NominalModel
from .params import Param
from .validation import choice, vector

__all__ = ["BoundaryLayerSMC", "LinearStateFeedback", "NonsingularTSM"]


_POS = {"low": 0.0, "low_open": True}
#: The baselines' keywords (the scenario's ``controller`` keys of ``smc``, ``ntsm``, ``lqr`` and
#: ``pd``), declared once: the constructors' defaults and checks, and the schema's keys. ``q``
#: is not here: it is NTSM's odd exponent and LQR's two state weights.
BASELINE_PARAMS = {
    "lam": Param("SMC surface slope", "1/s", high=1e4, default=2.0, **_POS),
    "k_s": Param("reaching gain", low=0.0, high=1e6, default=0.5),
    "K": Param("switching gain", high=1e6, default=1.0, **_POS),
    "Phi": Param("boundary layer", high=1e3, default=0.05, **_POS),
    "b_min": Param("smallest |b| used", high=1e3, default=1e-3, **_POS),
    "beta": Param("NTSM surface gain", high=1e4, default=1.0, **_POS),
    "p": Param("NTSM exponent numerator (odd)", kind="integer", low=1, high=99, default=5),
    "r_weight": Param("LQR input weight", high=1e6, default=0.01, **_POS),
    "kp": Param("PD proportional gain", low=-1e6, high=1e6),
    "kd": Param("PD derivative gain", low=-1e6, high=1e6),
}
_NTSM_Q = Param("NTSM exponent denominator (odd)", kind="integer", low=1, high=99, default=3)


def _checked(law: str, name: str, value: object) -> object:
    """``value`` checked by the declaration of ``name`` (messages name ``law.name``)."""
    spec = _NTSM_Q if (law, name) == ("ntsm", "q") else BASELINE_PARAMS[name]
    return spec.check(f"{law}.{name}", value)


def _default(name: str) -> object:
    return BASELINE_PARAMS[name].default


def _safe_b(b: float, b_min: float) -> float:
    if abs(b) < b_min:
        return b_min if b >= 0.0 else -b_min
    return b


class BoundaryLayerSMC(Controller):
    """Conventional SMC: ``s = e2 + lam e1``,
    ``u = -b^-1 (f - x2d' + lam e2 + k_s s + K sat(s / Phi))``.

    Parameters: ``lam`` [1/s] > 0, ``k_s`` >= 0, switching gain ``K`` >= the disturbance bound,
    boundary layer ``Phi`` > 0 (units of ``s``), ``b_min`` as in :class:`~ftsmc.gains.FTSMCGains`.
    """

    name = "smc"
    internal_fields = ("e1", "e2", "s")

    def __init__(self, model: NominalModel, dt: float, u_limit: float = math.inf,
                 lam: float = _default("lam"), k_s: float = _default("k_s"),
                 K: float = _default("K"), Phi: float = _default("Phi"),
                 b_min: float = _default("b_min")):
        super().__init__(dt, u_limit)
        self.model = model
        self.lam = _checked("smc", "lam", lam)
        self.k_s = _checked("smc", "k_s", k_s)
        self.K = _checked("smc", "K", K)
        self.Phi = _checked("smc", "Phi", Phi)
        self.b_min = _checked("smc", "b_min", b_min)
        self.reset()

    def reset(self):
        self.saturated = False
        self._last = (0.0, 0.0, 0.0)

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        e1, e2 = x1 - r, x2 - r_dot
        s = e2 + self.lam * e1
        f, b = self.model.f_b(x1, x2, t)
        b = _safe_b(b, self.b_min)
        u = -(f - r_ddot + self.lam * e2 + self.k_s * s + self.K * saturate(s / self.Phi)) / b
        self._last = (e1, e2, s)
        return self._limit(u)

    def internals(self):
        return self._last


class NonsingularTSM(Controller):
    """Non-singular terminal sliding mode (Feng, Yu, Man, Automatica 38, 2002).

    ``s = e1 + (1/beta) sig(e2)^(p/q)``,
    ``u = -b^-1 (f - x2d' + beta (q/p) sig(e2)^(2 - p/q) + K sw(s))`` with ``sig(v)^a =
    sgn(v)|v|^a`` and ``sw = sgn`` or ``sat(. / Phi)``. ``p``, ``q`` odd, ``1 < p/q < 2``.
    """

    name = "ntsm"
    internal_fields = ("e1", "e2", "s")

    def __init__(self, model: NominalModel, dt: float, u_limit: float = math.inf,
                 beta: float = _default("beta"), p: int = _default("p"),
                 q: int = _NTSM_Q.default, K: float = _default("K"), switching: str = "sgn",
                 Phi: float = _default("Phi"), b_min: float = _default("b_min")):
        super().__init__(dt, u_limit)
        self.model = model
        self.beta = _checked("ntsm", "beta", beta)
        for name, v in (("p", p), ("q", q)):
            _checked("ntsm", name, v)
            if v % 2 == 0:  # odd: p/q keeps signs (no bound can say it)
                raise ConfigError(f"ntsm.{name}", "an odd positive integer", v)
        if not 1.0 < p / q < 2.0:
            raise ConfigError("ntsm.p", f"1 < p/q < 2 (q = {q})", p)
        choice("ntsm.switching", switching, ("sgn", "sat"))
        self.p, self.q = p, q
        self.K = _checked("ntsm", "K", K)
        self.Phi = _checked("ntsm", "Phi", Phi)
        self.switching = switching
        self.b_min = _checked("ntsm", "b_min", b_min)
        if switching == "sat":
            self.name = "ntsm-sat"
        self.reset()

    def reset(self):
        self.saturated = False
        self._last = (0.0, 0.0, 0.0)

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        e1, e2 = x1 - r, x2 - r_dot
        ratio = self.p / self.q
        a = abs(e2)
        s = e1 + (a**ratio if e2 >= 0 else -(a**ratio)) / self.beta
        f, b = self.model.f_b(x1, x2, t)
        b = _safe_b(b, self.b_min)
        shaped = a ** (2.0 - ratio) if e2 >= 0 else -(a ** (2.0 - ratio))
        sw = sgn(s) if self.switching == "sgn" else saturate(s / self.Phi)
        u = -(f - r_ddot + self.beta / ratio * shaped + self.K * sw) / b
        self._last = (e1, e2, s)
        return self._limit(u)

    def internals(self):
        return self._last


class LinearStateFeedback(Controller):
    """``u = u_ff - K [e1, e2]`` on the model linearised at the origin,
    ``x2' ~= a1 x1 + a2 x2 + b0 u``, with feed-forward ``u_ff = (x2d' - a1 x1d - a2 x2d) / b0``.

    Build with :meth:`lqr` (Riccati gains) or :meth:`pd` (``K = [kp, kd]``).
    """

    name = "linear"
    internal_fields = ("e1", "e2")

    def __init__(self, model: NominalModel, gain: tuple[float, float], dt: float,
                 u_limit: float = math.inf, name: str = "linear"):
        super().__init__(dt, u_limit)
        self.model = model
        self.a1, self.a2, self.b0 = linearise(model)
        k1, k2 = vector("linear.gain", tuple(float(v) for v in gain) if isinstance(
            gain, np.ndarray) else gain, 2)
        self.k1, self.k2 = k1, k2
        self.name = name
        self.reset()

    @classmethod
    def lqr(cls, model: NominalModel, q: tuple[float, float] = (100.0, 1.0),
            r_weight: float = _default("r_weight"), *, dt: float, u_limit: float = math.inf):
        """LQR gains from the continuous Riccati equation with ``Q = diag(q)``, ``R = r``."""
        a1, a2, b0 = linearise(model)
        A = np.array([[0.0, 1.0], [a1, a2]])
        B = np.array([[0.0], [b0]])
        q = vector("lqr.q", q, 2, low=0.0, low_open=True)
        R = np.array([[_checked("lqr", "r_weight", r_weight)]])
        import scipy.linalg  # here, not at the top: scipy costs ~1 s of every CLI start

        P = scipy.linalg.solve_continuous_are(A, B, np.diag(q), R)
        K = np.linalg.solve(R, B.T @ P).ravel()
        return cls(model, (K[0], K[1]), dt, u_limit, name="lqr")

    @classmethod
    def pd(cls, model: NominalModel, kp: float, kd: float, dt: float,
           u_limit: float = math.inf):
        """PD gains ``K = [kp, kd]`` in units of ``u`` per unit of ``e1`` and ``e2``."""
        kp, kd = _checked("pd", "kp", kp), _checked("pd", "kd", kd)
        return cls(model, (kp, kd), dt, u_limit, name="pd")

    def reset(self):
        self.saturated = False
        self._last = (0.0, 0.0)

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        e1, e2 = x1 - r, x2 - r_dot
        u_ff = (r_ddot - self.a1 * r - self.a2 * r_dot) / self.b0
        self._last = (e1, e2)
        return self._limit(u_ff - self.k1 * e1 - self.k2 * e2)

    def internals(self):
        return self._last


def linearise(model: NominalModel, step: float = 1e-6) -> tuple[float, float, float]:
    """``(df/dx1, df/dx2, b)`` at the origin by central differences."""
    f = model.f_b
    a1 = (f(step, 0.0, 0.0)[0] - f(-step, 0.0, 0.0)[0]) / (2 * step)
    a2 = (f(0.0, step, 0.0)[0] - f(0.0, -step, 0.0)[0]) / (2 * step)
    b0 = f(0.0, 0.0, 0.0)[1]
    if not abs(b0) > 0:
        raise ConfigError("model", "b(0, 0) != 0 for a linear stabiliser", b0)
    return a1, a2, b0
