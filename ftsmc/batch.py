"""N controllers stepped together: numpy-vectorised FTSMC laws and swing-up supervisor.

:class:`BatchFTSMC` is ``N`` independent copies of one of the laws of :mod:`ftsmc.laws`
(Theorems 2-4, Remark 3: Eqs. 13, 17-18, 25-28, 34-36) evaluated on arrays of shape ``(N,)``;
:class:`ftsmc.batch_swingup.BatchSwingUp` does the same for
:class:`ftsmc.swingup.SwingUpSupervisor`. Both are
built by stacking scalar controllers (:meth:`BatchFTSMC.from_laws`,
:meth:`BatchSwingUp.from_supervisors`), so every gain is validated exactly as for a single
run, and each instance may have its own gains, command limit and nominal model parameters.

Their step is the single controller's: :func:`ftsmc.ftsmc_step.ftsmc_step` and
:func:`ftsmc.swingup_step.supervisor_step`, each written once against an array namespace and
run here with :class:`ftsmc.array_ops.ArrayOps` (docs/architecture.md, "Each law written
once"), so the sdot sources, regularisations, projection, ``b`` guard and conditional
integration cannot differ. By default (``exact=True``) the elementary functions are the scalar
laws' own, so a batch reproduces ``N`` scalar trajectories bit for bit; ``exact=False`` uses
numpy's SIMD ``tanh``, ``cosh`` and ``pow`` (equal to an ulp or so: ~1e-12 along a trajectory,
pinned at 1e-9 by ``tests/test_batch.py``), which pays at large batches only: the Remark 3 law
took 4.4 / 25.4 / 100.4 / 378.5 us compiled exact and 45.7 / 63.9 / 108.2 / 263.7 us with
``exact=False`` at N = 16 / 256 / 1024 / 4096 (docs/performance.md, round nine). With
``exact=True`` and a C compiler, the step runs compiled (:mod:`ftsmc.compiled`: the same
function traced into one C loop over the instances, the same floats bit for bit;
``kernel_status`` says which engine runs and why). The powers and the tanh arguments of a
step go to one call each as stacked ``(k, N)`` arrays (``ArrayOps.pow3``, ``tanh_n``),
because at the batch sizes of a study a numpy call costs more than the arithmetic it does.

Controller core: numpy and math only, no simulator.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .array_ops import ArrayOps
from .elementary import IGNORE_FP_ERRORS, stack_floats
from .errors import ConfigError
from .ftsmc_step import CONSTANT_FIELDS, LawConstants, LawState, ftsmc_step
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


#: A kernel not built yet.
_PENDING = object()


def _law_kernel(constants: LawConstants, n: int):
    """``(kernel, status)``: the compiled step of ``constants``, or None and the reason."""
    from .compiled import kernel_or_reason
    from .compiled.law_kernel import LawKernel

    return kernel_or_reason(LawKernel, constants, n)


class BatchFTSMC:
    """``N`` FTSMC laws of one kind, evaluated together on arrays of shape ``(N,)``.

    Build it with :meth:`from_laws` (or :meth:`build`). :meth:`compute` takes the arguments of
    :meth:`ftsmc.laws.FTSMCLaw.compute` as arrays (or scalars, broadcast) and returns the
    commands ``u`` (N,); ``active`` (a boolean mask) restricts the step to some instances: the
    others keep every internal state exactly as if they had not been called, which is how
    :class:`BatchSwingUp` calls its law only for the instances that balance. The step is
    :func:`ftsmc.ftsmc_step.ftsmc_step`, the very function the scalar law runs.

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
    kernel_status : str
        ``"compiled"`` once the compiled step runs (:attr:`kernel`, built at the first
        :meth:`compute`), else why the numpy step runs.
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
        self.model = _batch_model([law.model for law in laws])
        # Each law's own float constants, stacked: the same floats the scalar step reads.
        scalars = [law.law_constants() for law in laws]
        first = scalars[0]
        self.constants = LawConstants(
            robust=first.robust, tanh_power=first.tanh_power, remark3=first.remark3,
            sdot_source=first.sdot_source, dt=first.dt, model=self.model,
            **{name: stack_floats(getattr(c, name) for c in scalars)
               for name in CONSTANT_FIELDS})
        self.u_limit = self.constants.u_limit
        self._xp = ArrayOps(exact)
        self.exact = bool(exact)
        #: The compiled step (:mod:`ftsmc.compiled.law_kernel`, the exact floats) or None, and
        #: why not; built at the first :meth:`compute` (a supervisor with a compiled step of
        #: its own never calls it).
        self._kernel = _PENDING if exact else None
        self.kernel_status = "not built yet" if exact else "exact=False: numpy's SIMD functions"
        self._start = (stack_floats(law.gains.chi if first.robust == "fixed" else law.gains.chi0
                                    for law in laws),
                       stack_floats(law.gains.phi0 for law in laws))
        self.reset()

    @classmethod
    def from_laws(cls, laws: Sequence[FTSMCLaw], exact: bool = True) -> BatchFTSMC:
        """Stack scalar laws (same class, ``dt``, ``sdot_source`` and ``power_term``).

        ``exact`` evaluates tanh, cosh and powers with Python's scalar functions' bits
        (:class:`ftsmc.elementary.Exact`); ``False`` uses numpy's (within an ulp, faster per
        element; the compiled exact step is faster below about 1,000 instances).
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
        start = LawState.at_reset(0.0, *self._start)
        if mask is None:
            self._state = tuple(np.full(n, v, dtype=float) for v in start)
            self.saturated = np.zeros(n, dtype=bool)
            self.b_guard_count = np.zeros(n, dtype=np.int64)
            self._last = np.zeros((len(self.internal_fields), n))
            return
        # New arrays, not writes in place: a step's state may be a view of its internals or
        # of the caller's observation.
        mask = np.asarray(mask, dtype=bool)
        self._state = tuple(np.where(mask, a, b) for a, b in zip(start, self._state, strict=True))
        self.saturated = np.where(mask, False, self.saturated)
        self.b_guard_count = np.where(mask, 0, self.b_guard_count)
        self._last = np.where(mask, 0.0, self._last)

    @property
    def kernel(self):
        """The compiled step (:class:`ftsmc.compiled.law_kernel.LawKernel`), built on first
        use, or None (:attr:`kernel_status` says why)."""
        if self._kernel is _PENDING:
            self._kernel, self.kernel_status = _law_kernel(self.constants, self.n)
        return self._kernel

    @property
    def start_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """``(chi_hat, phi_hat)`` (N,) each, as a reset sets them (``chi`` for Theorem 2)."""
        return self._start

    def values(self) -> tuple:
        """What a step reads and changes: ``(state, saturated, b_guard_count, internals)``
        (a compiled supervisor's step computes its law's in its own)."""
        return self._state, self.saturated, self.b_guard_count, self._last

    def set_values(self, state: tuple, saturated: np.ndarray, b_guard_count: np.ndarray,
                   internals: np.ndarray) -> None:
        """Take the :meth:`values` of a step computed outside :meth:`compute`."""
        self._state, self.saturated = state, saturated
        self.b_guard_count, self._last = b_guard_count, internals

    @property
    def z(self) -> np.ndarray:
        """The surface integrals (N,) (Eq. 4)."""
        return self._state[0]

    @property
    def chi_hat(self) -> np.ndarray:
        """The robust gain estimates (N,) (``chi`` itself for Theorem 2)."""
        return self._state[1]

    @property
    def phi_hat(self) -> np.ndarray:
        """The tanh steepness estimates (N,) (``phi0`` where the law does not adapt it)."""
        return self._state[2]

    def internals(self) -> np.ndarray:
        """``(len(internal_fields), N)``: the values of :attr:`internal_fields` of the last
        :meth:`compute`, instance by instance."""
        return self._last

    def compute(self, t, x1, x2, r, r_dot, r_ddot, active: np.ndarray | None = None) -> np.ndarray:
        """Commands ``u`` (N,) for states ``(x1, x2)`` and references ``(r, r', r'')``:
        :func:`ftsmc.ftsmc_step.ftsmc_step` on arrays, the instances outside ``active`` (a
        mask; ``None``: all) keeping their state."""
        kernel = self._kernel
        if kernel is _PENDING:
            kernel = self.kernel
        if kernel is not None:
            u, saturated, floored, state, internals = kernel.step(
                t, x1, x2, r, r_dot, r_ddot, self._state)
            self._commit(active, u, saturated, floored, state, internals)
            return u
        with np.errstate(**IGNORE_FP_ERRORS):
            u, saturated, floored, state, internals = ftsmc_step(
                self._xp, self.constants, self._state, t, np.asarray(x1, dtype=float),
                np.asarray(x2, dtype=float), r, r_dot, r_ddot)
            self._commit(active, u, saturated, floored, state, internals)
        return u

    def reset_where(self, mask: np.ndarray) -> None:
        """:meth:`reset` of the instances in ``mask`` (how the supervisor's step resets it)."""
        self.reset(mask)

    def step_where(self, active: np.ndarray, t, x1, x2, r, r_dot, r_ddot):
        """:meth:`compute` for the instances in ``active`` and the internals (how the
        supervisor's step calls its law)."""
        return self.compute(t, x1, x2, r, r_dot, r_ddot, active=active), self._last

    def _commit(self, active, u, saturated, floored, state, internals) -> None:
        """Store this period's state, for the instances in ``active`` (``None``: all)."""
        n = self.n
        if not isinstance(saturated, np.ndarray):  # no finite limit: never clamped
            saturated = np.zeros(n, dtype=bool)
        if np.count_nonzero(floored):
            self.b_guard_count += floored if active is None else (floored & active)
        if internals.__class__ is np.ndarray:  # the compiled step's, one block already
            last = internals
        else:
            last = np.empty((len(self.internal_fields), n))
            for row, value in enumerate(internals):
                last[row] = value
        if active is None:
            self._state = state
            self.saturated = saturated
            self._last = last
            return
        self._state = tuple(np.where(active, new, old)
                            for new, old in zip(state, self._state, strict=True))
        self.saturated = np.where(active, saturated, self.saturated)
        self._last = np.where(active, last, self._last)
