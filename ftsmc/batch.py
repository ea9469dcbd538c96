"""N controllers stepped together: numpy-vectorised FTSMC laws and swing-up supervisor.

:class:`BatchFTSMC` is ``N`` independent copies of one of the laws of :mod:`ftsmc.laws`
(Theorems 2-4, Remark 3: Eqs. 13, 17-18, 25-28, 34-36) evaluated on arrays of shape ``(N,)``;
:class:`ftsmc.batch_swingup.BatchSwingUp` does the same for
:class:`ftsmc.swingup.SwingUpSupervisor`. Both are
built by stacking scalar controllers (:meth:`BatchFTSMC.from_laws`,
:meth:`BatchSwingUp.from_supervisors`), so every gain is validated exactly as for a single
run, and each instance may have its own gains, command limit and nominal model parameters.

They compute what the scalar classes compute, operation for operation, with the same sdot
sources (paper note 10) and regularisations (paper note 6-9: capped ``cosh^2``,
``sdot s / (s^2 + delta^2)``, the regularised coth, ``max(chi_hat, chi_min)``,
``sgn(sdot)|sdot|^eta``), the same projection of ``chi_hat`` and ``phi_hat``, the same ``b``
guard (paper note 14) and the same conditional integration (surface
integral and adaptive gains frozen while an instance's command is clamped). By default
(``exact=True``) the elementary functions are the scalar laws' own, so a batch reproduces ``N``
scalar trajectories bit for bit; ``exact=False`` uses numpy's SIMD ``tanh``, ``cosh`` and ``pow``
(equal to an ulp or so: ~1e-12 along a trajectory, pinned at 1e-9 by ``tests/test_batch.py``).
A step works on stacked ``(2, N)`` / ``(3, N)`` arrays where the law treats two or three
quantities alike (``|e1|, |e2|, |s|`` to their powers, the tanh arguments), because at the batch
sizes of a study a numpy call costs more than the arithmetic it does.

Controller core: numpy and math only, no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .elementary import IGNORE_FP_ERRORS, Exact, Fast, sgn_array, stack_floats
from .errors import ConfigError
from .laws import FTSMCLaw, Remark3, Theorem2, Theorem3, Theorem4
from .models import NominalModel, ReducedPendulumModel

__all__ = ["BatchFTSMC", "pendulum_f_b"]


class _PendulumModels:
    """``(f, b)`` of Eq. (42) for ``N`` :class:`ReducedPendulumModel` s, each with its own
    parameters, evaluated in the order of :meth:`ReducedPendulumModel.f_b`."""

    def __init__(self, models: Sequence[ReducedPendulumModel]):
        constants = [m.f_b_constants for m in models]
        self._two_g_M = stack_floats(c.two_g_M for c in constants)
        self._m_l = stack_floats(c.m_l for c in constants)
        self._l = stack_floats(c.l for c in constants)
        self._four_thirds_M = stack_floats(c.four_thirds_M for c in constants)
        self._m = stack_floats(c.m for c in constants)

    def f_b(self, x1, x2, t):
        # l (4/3 M - m c c), (2 g M s - m l x2 x2 s c) / den and 2 c / den, operation for
        # operation, written in place (a numpy call at N = 256 costs mostly its overhead)
        s = np.sin(x1)
        c = np.cos(x1)
        den = self._m * c
        den *= c
        np.subtract(self._four_thirds_M, den, out=den)
        den *= self._l
        centripetal = self._m_l * x2
        centripetal *= x2
        centripetal *= s
        centripetal *= c
        f = self._two_g_M * s
        f -= centripetal
        f /= den
        b = 2.0 * c
        b /= den
        return f, b


def pendulum_f_b(model: ReducedPendulumModel, x1, x2) -> tuple[np.ndarray, np.ndarray]:
    """``(f, b)`` of Eq. (42) on arrays, bit for bit :meth:`ReducedPendulumModel.f_b`."""
    return _PendulumModels([model]).f_b(np.asarray(x1, dtype=float), np.asarray(x2, dtype=float),
                                        0.0)


class _SharedModel:
    """One nominal model for every instance, through its vectorised ``f`` and ``b``."""

    def __init__(self, model: NominalModel):
        self.model = model

    def f_b(self, x1, x2, t):
        return self.model.f(x1, x2, t), self.model.b(x1, x2, t)


def _batch_model(models: Sequence[NominalModel]):
    if all(type(m) is ReducedPendulumModel for m in models):
        return _PendulumModels(models)
    first = models[0]
    if all(m is first or m == first for m in models):
        return _SharedModel(first)
    raise ConfigError("batch.models", "reduced-pendulum models, or one model shared by all",
                      sorted({type(m).__name__ for m in models}))


class BatchFTSMC:
    """``N`` FTSMC laws of one kind, evaluated together on arrays of shape ``(N,)``.

    Build it with :meth:`from_laws` (or :meth:`build`). :meth:`compute` takes the arguments of
    :meth:`ftsmc.laws.FTSMCLaw.compute` as arrays (or scalars, broadcast) and returns the
    commands ``u`` (N,); ``active`` (a boolean mask) restricts the step to some instances: the
    others keep every internal state exactly as if they had not been called, which is how
    :class:`BatchSwingUp` calls its law only for the instances that balance.

    Attributes
    ----------
    n : int
        Number of instances.
    z, chi_hat, phi_hat : ndarray (N,)
        Surface integral (Eq. 4) and the adaptive gains.
    saturated : ndarray of bool (N,)
        Whether each instance's last command was clamped.
    b_guard_count : ndarray of int (N,)
        How often each instance floored ``|b|`` (paper note 14).
    """

    internal_fields = FTSMCLaw.internal_fields

    def __init__(self, laws: Sequence[FTSMCLaw], exact: bool = True):
        laws = list(laws)
        if not laws:
            raise ConfigError("batch.laws", "at least one law", laws)
        cls = type(laws[0])
        if cls not in (Theorem2, Theorem3, Theorem4, Remark3):
            raise ConfigError("batch.laws", "ftsmc.laws.Theorem2/3/4 or Remark3", cls.__name__)
        for law in laws:
            for what, a, b in (("class", type(law), cls), ("dt", law.dt, laws[0].dt),
                               ("sdot_source", law.sdot_source, laws[0].sdot_source),
                               ("power_term", law.power_term, laws[0].power_term)):
                if a != b:
                    raise ConfigError(f"batch.laws {what}", f"the same for every law ({b!r})", a)
        self.laws = laws
        self.n = len(laws)
        self.name = laws[0].name
        self.kind = cls
        self.dt = laws[0].dt
        self.sdot_source = laws[0].sdot_source
        self._tanh_power = laws[0].power_term == "tanh"
        self._adaptive_tanh = cls in (Theorem4, Remark3)
        self._remark3 = cls is Remark3
        self.model = _batch_model([law.model for law in laws])
        g = [law.gains for law in laws]
        sf = [law.surface for law in laws]
        self.u_limit = stack_floats(law.u_limit for law in laws)
        self._limited = bool(np.isfinite(self.u_limit).any())
        self._sdot_blend = stack_floats(law.sdot_blend for law in laws)
        # Surface constants, taken from each scalar surface (its outer gains eps^(gamma - rho)
        # were computed there once, with Python's pow).
        self.c1, self.c2 = stack_floats(s.c1 for s in sf), stack_floats(s.c2 for s in sf)
        self.g1, self.g2 = stack_floats(s.g1 for s in sf), stack_floats(s.g2 for s in sf)
        self.r1, self.r2 = stack_floats(s.r1 for s in sf), stack_floats(s.r2 for s in sf)
        self.eps1, self.eps2 = stack_floats(s.eps1 for s in sf), stack_floats(s.eps2 for s in sf)
        self.k1, self.k2 = stack_floats(s.k1 for s in sf), stack_floats(s.k2 for s in sf)
        self.integral_limit = stack_floats(s.limit for s in sf)
        for name in ("k_s", "kappa", "eta", "tanh_steepness", "chi", "psi", "alpha", "beta",
                     "chi0", "phi0", "chi_min", "chi_max", "phi_min", "phi_max",
                     "cosh_argument_limit", "b_min"):
            setattr(self, name, stack_floats(getattr(x, name) for x in g))
        self._fn = Exact if exact else Fast
        self.exact = bool(exact)
        self._s_reg2 = stack_floats(x.s_regularisation**2 for x in g)
        self._c_reg2 = stack_floats(x.coth_regularisation**2 for x in g)
        self._chi_start = self.chi if cls is Theorem2 else self.chi0
        self._stack_constants()
        self.reset()

    def _stack_constants(self) -> None:
        """The per-step constants, stacked so that a step takes fewer, larger numpy calls."""
        n = self.n
        # Rows |e1|, |e2|, |s|: Eq. (5)'s breakpoints and exponents, and |s|^eta.
        self._eps3 = np.stack((self.eps1, self.eps2, np.full(n, math.inf)))
        self._g3 = np.stack((self.g1, self.g2, self.eta))
        self._r3 = np.stack((self.r1, self.r2, self.eta))
        self._k = np.stack((self.k1, self.k2))
        self._c = np.stack((self.c1, self.c2))
        self._two_eta = np.stack((np.full(n, 2.0), self.eta))  # cosh^2 and |sdot|^eta
        self._minus_u_limit = -self.u_limit
        self._minus_integral_limit = -self.integral_limit
        self._never_saturated = np.zeros(n, dtype=bool)
        self._n_tanh = int(self._tanh_power) + (int(self._remark3) + 1) * self._adaptive_tanh
        # Rows chi_hat, phi_hat: the two estimates are advanced and projected together.
        self._estimates_start = np.stack((self._chi_start, self.phi0))
        self._estimates_min = np.stack((self.chi_min, self.phi_min))
        self._estimates_max = np.stack((self.chi_max, self.phi_max))

    @classmethod
    def from_laws(cls, laws: Sequence[FTSMCLaw], exact: bool = True) -> BatchFTSMC:
        """Stack scalar laws (same class, ``dt``, ``sdot_source`` and ``power_term``).

        ``exact`` evaluates tanh, cosh and powers with Python's scalar functions, element by
        element (bit-for-bit the scalar law); ``False`` uses numpy's (faster, within an ulp).
        """
        return cls(laws, exact=exact)

    @classmethod
    def build(cls, law: str | type[FTSMCLaw], models: NominalModel | Sequence[NominalModel],
              gains, n: int, **options) -> BatchFTSMC:
        """``n`` laws named ``law`` (a key of :data:`ftsmc.laws.LAWS` or a class), with one
        model and gains for all or a sequence of ``n`` each; ``options`` go to every law."""
        from .laws import LAWS

        law_cls = LAWS[law] if isinstance(law, str) else law
        models = list(models) if isinstance(models, (list, tuple)) else [models] * n
        gains = list(gains) if isinstance(gains, (list, tuple)) else [gains] * n
        if len(models) != n or len(gains) != n:
            raise ConfigError("batch.n", f"len(models) == len(gains) == n = {n}",
                              (len(models), len(gains)))
        return cls([law_cls(m, g, **options) for m, g in zip(models, gains, strict=True)])

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Reset every instance (or those where ``mask`` is True) as ``FTSMCLaw.reset``."""
        n = self.n
        if mask is None:
            self.z = np.zeros(n)
            self._estimates = self._estimates_start.copy()
            self.saturated = np.zeros(n, dtype=bool)
            self.b_guard_count = np.zeros(n, dtype=np.int64)
            self._s_prev = np.full(n, math.nan)
            self._x2_prev = np.full(n, math.nan)
            self._accel_prev = np.zeros(n)
            self._sdot_f = np.zeros(n)
            self._last = np.zeros((len(self.internal_fields), n))
            return
        # New arrays, not writes in place: a step's state may be a view of its internals or
        # of the caller's observation.
        mask = np.asarray(mask, dtype=bool)
        self.z = np.where(mask, 0.0, self.z)
        self._estimates = np.where(mask, self._estimates_start, self._estimates)
        self.saturated = np.where(mask, False, self.saturated)
        self.b_guard_count = np.where(mask, 0, self.b_guard_count)
        self._s_prev = np.where(mask, math.nan, self._s_prev)
        self._x2_prev = np.where(mask, math.nan, self._x2_prev)
        self._accel_prev = np.where(mask, 0.0, self._accel_prev)
        self._sdot_f = np.where(mask, 0.0, self._sdot_f)
        self._last = np.where(mask, 0.0, self._last)

    def internals(self) -> np.ndarray:
        """``(len(internal_fields), N)``: the values of :attr:`internal_fields` of the last
        :meth:`compute`, instance by instance."""
        return self._last

    def compute(self, t, x1, x2, r, r_dot, r_ddot, active: np.ndarray | None = None) -> np.ndarray:
        """Commands ``u`` (N,) for states ``(x1, x2)`` and references ``(r, r', r'')``.

        Operation for operation :meth:`ftsmc.laws.FTSMCLaw.compute` (Eqs. 4-5 and 13/17/25/34)
        followed by the adaptation of Eqs. (18), (27)-(28) or (35)-(36).
        """
        with np.errstate(**IGNORE_FP_ERRORS):
            return self._compute(t, np.asarray(x1, dtype=float), np.asarray(x2, dtype=float),
                                 r, r_dot, r_ddot, active)

    def _compute(self, t, x1, x2, r, r_dot, r_ddot, active):
        # The internals of this step are written in place into a fresh (9, N) array, which
        # doubles as the step's workspace: e1, e2, s, sdot, chi_hat, phi_hat, u_eq/reach/robust.
        last = np.empty((len(self.internal_fields), self.n))
        s, s12, s_pow = self._surface(x1, x2, r, r_dot, last)
        f, b = self._nominal(x1, x2, t, active)
        cs = self._c * s12  # c1 S1, c2 S2 (Eq. 4), shared by u_eq and the integral
        equivalent = f - r_ddot
        equivalent += cs[0]
        equivalent += cs[1]
        tanh_j_s, tanh_phi_s, tanh_j_b = self._tanhs(s, b)
        direction = tanh_j_s if self._tanh_power else sgn_array(s)
        reach = self.k_s * s
        power_term = self.kappa * direction
        power_term *= s_pow
        reach += power_term
        if self.kind is Theorem2:
            robust = self.chi * sgn_array(s)
        elif self.kind is Theorem3:
            robust = self.chi_hat * sgn_array(s)
        else:
            robust = self.chi_hat * tanh_phi_s
        inv_b = -1.0 / b
        total = equivalent + reach
        total += robust
        total *= inv_b
        u, saturated = self._limit(total)
        bu = b * u
        sdot, d_hat, accel = self._sdot(x2, s, f, bu, equivalent + bu, last[3])
        if active is None:
            integrate = ~saturated if self._limited and np.count_nonzero(saturated) else None
        else:
            integrate = ~saturated & active
        estimates = self._advance_gains(s, sdot, b, integrate, tanh_phi_s, tanh_j_b)
        self._integrate_surface(cs, integrate)
        self._commit(active, x2, s, saturated, estimates, d_hat, accel)
        if self._adaptive_tanh:
            last[4:6] = self._estimates
        else:
            last[4] = self._estimates[0]
            last[5] = math.nan
        np.multiply(equivalent, inv_b, out=last[6])
        np.multiply(reach, inv_b, out=last[7])
        np.multiply(robust, inv_b, out=last[8])
        self._last = last if active is None else np.where(active, last, self._last)
        return u

    def _surface(self, x1, x2, r, r_dot, last):
        """``e1, e2, s`` (into ``last[:3]``), ``S1, S2`` of Eq. (5) (2, N) and ``|s|^eta``.

        One power call for the step: ``|e_i|`` to the exponent of the branch of Eq. (5) that
        applies (the factor 1.0 of the inner branch is exact) and ``|s|^eta``."""
        e = last[:2]
        np.subtract(x1, r, out=e[0])
        np.subtract(x2, r_dot, out=e[1])
        s = np.add(e[1], self.z, out=last[2])
        magnitudes = np.abs(last[:3])
        inner = magnitudes <= self._eps3  # row 2 (|s|) picks eta either way
        powers = self._fn.power(magnitudes, np.where(inner, self._g3, self._r3))
        factor = np.where(inner[:2], 1.0, self._k)
        # m if e >= 0 else -m, as IntegralSlidingSurface.terms ((-k) p is -(k p) exactly)
        s12 = np.where(e >= 0.0, factor, -factor)
        s12 *= powers[:2]
        return s, s12, powers[2]

    def _nominal(self, x1, x2, t, active):
        """``f, b`` of the nominal models, ``|b|`` floored at ``b_min`` (paper note 14)."""
        f, b = self.model.f_b(x1, x2, t)
        small = np.abs(b) < self.b_min  # never invert a vanishing input gain
        if np.count_nonzero(small):  # (a count is several times cheaper than .any())
            self.b_guard_count += small if active is None else (small & active)
            b = np.where(small, np.where(b >= 0.0, self.b_min, -self.b_min), b)
        return f, b

    def _tanhs(self, s, b):
        """``tanh(J s)``, ``tanh(phi_hat s)`` and Remark 3's ``tanh(J b)``, as far as the law
        uses them (``None`` otherwise), in one call."""
        if not self._n_tanh:
            return None, None, None
        args = np.empty((self._n_tanh, self.n))
        row = 0
        if self._tanh_power:
            np.multiply(self.tanh_steepness, s, out=args[0])
            row = 1
        if self._adaptive_tanh:
            np.multiply(self.phi_hat, s, out=args[row])
            if self._remark3:
                np.multiply(self.tanh_steepness, b, out=args[row + 1])
        values = self._fn.tanh(args)
        return (values[0] if self._tanh_power else None,
                values[row] if self._adaptive_tanh else None,
                values[row + 1] if self._remark3 else None)

    def _limit(self, u):
        """``u`` clamped to ``u_limit`` and where it was."""
        if not self._limited:
            return u, self._never_saturated
        lim = self.u_limit
        high = u > lim
        low = u < self._minus_u_limit
        return np.where(high, lim, np.where(low, self._minus_u_limit, u)), high | low

    def _sdot(self, x2, s, f, bu, model_sdot, out):
        """``sdot`` (into ``out``) from its source (paper note 10), the filtered residual and
        the model's acceleration ``f + b u`` (``None`` where the source does not use them);
        ``bu`` is ``b u``."""
        dt = self.dt
        if self.sdot_source == "model":
            np.copyto(out, model_sdot)
            return out, None, None
        sdot_f = self._sdot_f
        if self.sdot_source == "observer":
            x2_prev = self._x2_prev
            step = x2 - x2_prev  # ((x2 - x2_prev) / dt - accel_prev - sdot_f) blend + sdot_f
            step /= dt
            step -= self._accel_prev
            step -= sdot_f
            step *= self._sdot_blend
            d_hat = sdot_f + step
            first = np.isnan(x2_prev)  # no previous x2 (the first step after a reset)
            if np.count_nonzero(first):
                d_hat = np.where(first, sdot_f, d_hat)
            np.add(model_sdot, d_hat, out=out)
            return out, d_hat, f + bu
        s_prev = self._s_prev
        raw = (s - s_prev) / dt
        first = np.isnan(s_prev)  # no previous s (the first step after a reset)
        if np.count_nonzero(first):
            raw = np.where(first, model_sdot, raw)
        np.add(sdot_f, self._sdot_blend * (raw - sdot_f), out=out)
        return out, out, None

    def _integrate_surface(self, cs, integrate):
        """The surface integral (Eq. 4), forward Euler, held where it would become nan or while
        the command is clamped, clipped to the integral limit."""
        z = self.z
        z_new = cs[0] + cs[1]  # z + dt (c1 S1 + c2 S2)
        z_new *= self.dt
        z_new += z
        lim = self.integral_limit
        if np.count_nonzero(np.abs(z_new) > lim):  # nan is never beyond: it is held below
            z_new = np.where(z_new < self._minus_integral_limit, self._minus_integral_limit,
                             np.where(z_new > lim, lim, z_new))
        keep = np.isnan(z_new)
        if integrate is not None:
            keep |= ~integrate
        elif not np.count_nonzero(keep):
            self.z = z_new  # nothing held: the usual step
            return
        self.z = np.where(keep, z, z_new)

    @property
    def chi_hat(self) -> np.ndarray:
        """The robust gain estimates (N,) (``chi`` itself for Theorem 2)."""
        return self._estimates[0]

    @property
    def phi_hat(self) -> np.ndarray:
        """The tanh steepness estimates (N,) (``phi0`` where the law does not adapt it)."""
        return self._estimates[1]

    def _advance_gains(self, s, sdot, b, integrate, tanh_phi_s, tanh_j_b):
        """The adaptive gains after this period (Eq. 18, 27-28 or 35-36) as rows chi_hat,
        phi_hat (2, N); unchanged where ``integrate`` (``None``: everywhere) is False."""
        old = self._estimates
        if self.kind is Theorem3:
            chi_old = old[0]
            chi_new = chi_old + self.dt * self.psi * np.abs(s)
            chi_new = np.where(chi_new > self.chi_max, self.chi_max, chi_new)
            new = old.copy()
            new[0] = chi_new if integrate is None else np.where(integrate, chi_new, chi_old)
            return new
        if self._adaptive_tanh:
            return self._adapt(s, sdot, b, old, integrate, tanh_phi_s, tanh_j_b)
        return old

    def _commit(self, active, x2, s, saturated, estimates, d_hat, accel):
        """Store this period's state, for the instances in ``active`` (``None``: all)."""
        source = self.sdot_source
        if active is None:
            self._estimates = estimates
            self.saturated = saturated
            if source != "model":
                self._sdot_f = d_hat
            if source == "observer":
                self._accel_prev = accel
            self._s_prev = s
            self._x2_prev = x2
            return
        self._estimates = np.where(active, estimates, self._estimates)
        self.saturated = np.where(active, saturated, self.saturated)
        if source != "model":
            self._sdot_f = np.where(active, d_hat, self._sdot_f)
        if source == "observer":
            self._accel_prev = np.where(active, accel, self._accel_prev)
        self._s_prev = np.where(active, s, self._s_prev)
        self._x2_prev = np.where(active, x2, self._x2_prev)

    def _adapt(self, s, sdot, b, estimates, integrate, tanh_phi_s, tanh_j_b):
        """Eqs. (27)-(28) / (35)-(36), regularised (paper note 6-8) and projected (paper note 9):
        ``estimates`` (rows chi_hat, phi_hat) after this period."""
        fn = self._fn
        chi, phi = estimates
        rates = np.empty((2, self.n))  # chi_hat', phi_hat'
        chi_rate, phi_rate = rates
        gain = b * tanh_j_b if self._remark3 else np.abs(b)
        xc = phi * s
        np.abs(xc, out=xc)
        np.minimum(xc, self.cosh_argument_limit, out=xc)
        # cosh(xc)^2 and |sdot|^eta in one call.
        bases = np.empty((2, self.n))
        bases[0] = fn.cosh(xc)
        np.abs(sdot, out=bases[1])
        powers = fn.power(bases, self._two_eta)
        cosh2 = powers[0]  # 0.25 (e^x + e^-x)^2, paper note 6
        # The rates, operation for operation the scalar law's, written in place.
        ratio = sdot * s  # sdot / s, paper note 7: sdot s / (s s + delta_s^2)
        s_reg = s * s
        s_reg += self._s_reg2
        ratio /= s_reg
        np.multiply(self.alpha, gain, out=phi_rate)  # alpha gain cosh2 ratio / max(chi, chi_min)
        phi_rate *= cosh2
        phi_rate *= ratio
        phi_rate /= np.maximum(chi, self.chi_min)
        th = tanh_phi_s  # tanh(x), already computed for R(s)
        coth = th * th  # coth(x), paper note 7: th / (th th + delta_c^2)
        coth += self._c_reg2
        np.divide(th, coth, out=coth)
        # sgn(sdot) |sdot|^eta, paper note 8 (np.sign(nan) = nan meets |nan|^eta = nan)
        np.multiply(self.beta, gain, out=chi_rate)
        chi_rate *= coth
        chi_rate *= np.sign(sdot)
        chi_rate *= powers[1]
        rates *= self.dt  # the estimates plus dt times their rates
        new = estimates + rates
        # paper note 9: projection; a non-finite rate leaves the estimate unchanged.
        ok = np.isfinite(new)
        if integrate is not None:
            ok &= integrate
        np.maximum(new, self._estimates_min, out=new)
        np.minimum(new, self._estimates_max, out=new)
        # every estimate updated (the usual step): no selection needed
        return new if np.count_nonzero(ok) == ok.size else np.where(ok, new, estimates)
