"""The disturbances of ``N`` rigs as one array (the batch engine's): :class:`VectorDisturbance`
evaluates ``d_i(t_i, x1_i, x2_i, u_i)`` for every rig, each value bit for bit what the rig's
single env computes, at one time for all rigs or at each rig's own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ftsmc import disturbances as dist

__all__ = ["TIME_ONLY", "VectorDisturbance"]

#: Disturbances that depend on time only: evaluated once per distinct object and step.
TIME_ONLY = (dist.NoDisturbance, dist.PaperVdpDisturbance, dist.Triangle, dist.Square,
             dist.Step, dist.Impulse, dist.WhiteNoise)


class VectorDisturbance:
    """``N`` disturbances ``d_i(t, x1_i, x2_i, u_i)`` evaluated as one array.

    Instances whose disturbance objects are equal share one evaluation. Time-only disturbances
    are evaluated once per step (the scalar call); the paper's pendulum disturbance is vectorised
    term by term in the scalar order; sums are added term by term from 0 as ``sum()`` does;
    anything else is called instance by instance.
    """

    def __init__(self, disturbances: Sequence[dist.Disturbance]):
        self.n = len(disturbances)
        distinct, members = _group_equal(disturbances)
        groups = [(d, np.asarray(idx), len(idx) == self.n)
                  for d, idx in zip(distinct, members, strict=True)]
        # A box of drawn amplitudes has one group per rig: the time-only ones of each class are
        # evaluated together, as arrays (a Python call per rig and step was most of the loop).
        by_class: dict[type, list] = {}
        for d, idx, everyone in groups:
            if not everyone and type(d) in _FAMILIES:
                by_class.setdefault(type(d), []).append((d, idx))
        self._families = [_FAMILIES[cls](items) for cls, items in by_class.items()
                          if len(items) > 1]
        # The families whose values are elementwise in t, computed ahead for many times at
        # once (prefetch): every time-only class.
        self._tabled = [f for f in self._families if f.elementwise]
        self._untabled = [f for f in self._families if not f.elementwise]
        self._table: np.ndarray | None = None
        self._table_rows: dict[float, int] = {}
        vectorised = {id(d) for family in self._families for d in family.members}
        self._groups = [g for g in groups if id(g[0]) not in vectorised]
        #: True when every instance has the zero disturbance.
        self.zero = all(isinstance(d, dist.NoDisturbance) for d in distinct)
        #: Instances whose disturbance is the zero one.
        self.none_mask = np.array([isinstance(d, dist.NoDisturbance) for d in disturbances])

    def __call__(self, t, x1: np.ndarray, x2: np.ndarray, u: np.ndarray,
                 cos_x1: np.ndarray | None = None) -> np.ndarray:
        """The disturbances at ``t`` (one time for every instance, or an ``(N,)`` array of
        each instance's own); ``cos_x1`` is ``cos(x1)`` where the caller has it (the paper's
        pendulum disturbance uses it)."""
        if isinstance(t, np.ndarray):
            return self._at_own_times(t, x1, x2, u, cos_x1)
        if len(self._groups) == 1 and self._groups[0][2] and not self.zero:
            # One disturbance for every instance: its values are the result.
            value = _evaluate(self._groups[0][0], t, x1, x2, u, cos_x1)
            return value if isinstance(value, np.ndarray) and value.shape == (self.n,) \
                else np.full(self.n, value)
        row = self._table_rows.get(t) if self._table_rows else None
        if row is not None:  # the elementwise families, computed ahead at exactly this t
            out = self._table[row].copy()
            families = self._untabled
        else:
            out = np.zeros(self.n)
            families = self._families
        for family in families:
            out[family.idx] = family(t)
        for d, idx, everyone in self._groups:
            if isinstance(d, dist.NoDisturbance):
                continue
            if everyone:
                out[:] = _evaluate(d, t, x1, x2, u, cos_x1)
            elif isinstance(d, TIME_ONLY):
                # The scalar call, without slicing the states it does not read (a box of drawn
                # amplitudes has one group per rig: the slices were most of this loop's cost).
                out[idx] = d(t, 0.0, 0.0, 0.0)
            else:
                out[idx] = _evaluate(d, t, x1[idx], x2[idx], u[idx],
                                     None if cos_x1 is None else cos_x1[idx])
        return out

    @property
    def prefetches(self) -> bool:
        """Whether :meth:`prefetch` has anything to compute ahead (families of square,
        triangle, step, impulse or white-noise disturbances)."""
        return bool(self._tabled)

    def prefetch(self, times: np.ndarray) -> None:
        """Compute the elementwise families' values at ``times`` (a 1-D array of the times
        the next calls will be at, one for every instance) in one numpy call per family;
        a later call at exactly one of them reads its row. Each value is the family's own
        operation on that t, so it is bit for bit what the call would compute."""
        times = np.asarray(times, dtype=float)
        table = np.zeros((times.size, self.n))
        column = times[:, None]
        for family in self._tabled:
            table[:, family.idx] = family(column)
        self._table = table
        self._table_rows = dict(zip(times.tolist(), range(times.size), strict=True))

    def _at_own_times(self, t: np.ndarray, x1, x2, u, cos_x1) -> np.ndarray:
        """Each instance at its own time: one scalar-time evaluation per group and distinct
        time (the instances of a vector env that restarted together share a clock)."""
        out = np.zeros(self.n)
        for family in self._families:
            out[family.idx] = family(t[family.idx])
        for d, idx, _ in self._groups:
            if isinstance(d, dist.NoDisturbance):
                continue
            times = t[idx]
            for value in np.unique(times):
                sub = idx[times == value]
                out[sub] = _evaluate(d, float(value), x1[sub], x2[sub], u[sub],
                                     None if cos_x1 is None else cos_x1[sub])
        return out


class _Family:
    """The groups of one time-only class as arrays: ``idx`` the rigs (group after group),
    ``members`` the disturbance objects; :meth:`__call__` gives each rig's value at ``t`` (one
    time, or an array of the rigs' own), each operation the scalar ``__call__``'s, in its
    order, so every value is bit for bit the scalar one."""

    fields: tuple[str, ...] = ()
    #: Whether the value is an elementwise numpy function of t (any shape of t broadcast
    #: against the rigs: :meth:`VectorDisturbance.prefetch` computes many times at once).
    elementwise = True

    def __init__(self, items: list):
        self.members = [d for d, _ in items]
        self.idx = np.concatenate([idx for _, idx in items])
        for name in self.fields:
            setattr(self, name, np.concatenate([np.full(len(idx), float(getattr(d, name)))
                                                for d, idx in items]))


class _Square(_Family):
    fields = ("amplitude", "period_s")

    def __init__(self, items):
        super().__init__(items)
        self.half, self.minus = 0.5 * self.period_s, -self.amplitude

    def __call__(self, t):
        return np.where(np.mod(t, self.period_s) < self.half, self.amplitude, self.minus)


class _Triangle(_Family):
    fields = ("amplitude", "period_s")

    def __init__(self, items):
        super().__init__(items)
        self.q = self.period_s / 4.0
        self.two_q, self.three_q, self.minus = 2.0 * self.q, 3.0 * self.q, -self.amplitude

    def __call__(self, t):
        tau = np.mod(t, self.period_s)
        return np.where(tau < self.two_q, self.minus * (tau - self.q) / self.q,
                        self.amplitude * (tau - self.three_q) / self.q)


class _Step(_Family):
    fields = ("amplitude", "time_s")

    def __call__(self, t):
        return np.where(t >= self.time_s, self.amplitude, 0.0)


class _Impulse(_Family):
    fields = ("amplitude", "time_s", "width_s")

    def __init__(self, items):
        super().__init__(items)
        self.end = self.time_s + self.width_s

    def __call__(self, t):
        return np.where((self.time_s <= t) & (t < self.end), self.amplitude, 0.0)


class _WhiteNoise(_Family):
    """Each rig's held sample, read from the block its own object draws (and caches). A
    column of times (:meth:`VectorDisturbance.prefetch`) reads each rig's blocks from its
    object, block by block."""

    fields = ("hold_s",)

    def __init__(self, items):
        super().__init__(items)
        self._objects = [d for d, idx in items for _ in range(len(idx))]
        self._rows = np.arange(self.idx.size)
        self._block_of_row = np.full(self.idx.size, -1.0)
        self._blocks = np.zeros((self.idx.size, dist.WhiteNoise.BLOCK_SAMPLES))

    def __call__(self, t):
        k = np.floor(t / self.hold_s + 1e-9)
        negative = k < 0.0
        k = np.where(negative, 0.0, k)
        block, i = np.divmod(k, float(dist.WhiteNoise.BLOCK_SAMPLES))
        if block.ndim == 2:  # times down, rigs across
            return np.where(negative, 0.0, self._table(block, i.astype(np.intp)))
        stale = np.flatnonzero(block != self._block_of_row)
        for row in stale.tolist():  # a new block every 4,096 samples
            self._blocks[row] = self._objects[row].samples_block(int(block[row]))
            self._block_of_row[row] = block[row]
        values = self._blocks[self._rows, i.astype(np.intp)]
        return np.where(negative, 0.0, values)

    def _table(self, block: np.ndarray, i: np.ndarray) -> np.ndarray:
        """The samples at ``(block, i)`` ((times, rigs)), from each rig's own blocks."""
        values = np.empty(block.shape)
        lowest, highest = block.min(axis=0).tolist(), block.max(axis=0).tolist()
        for row, obj in enumerate(self._objects):
            if lowest[row] == highest[row]:  # the usual window: inside one block
                values[:, row] = obj.samples_block(int(lowest[row]))[i[:, row]]
                continue
            column = block[:, row]
            for b in np.unique(column).tolist():
                at = column == b
                values[at, row] = obj.samples_block(int(b))[i[at, row]]
        return values


#: The time-only classes evaluated as arrays when several rigs have their own of one class.
_FAMILIES: dict[type, type[_Family]] = {dist.Square: _Square, dist.Triangle: _Triangle,
                                        dist.Step: _Step, dist.Impulse: _Impulse,
                                        dist.WhiteNoise: _WhiteNoise}


def _group_equal(items: Sequence) -> tuple[list, list[list[int]]]:
    """The distinct items (equal ones are one) and the indices of each: by hash where the
    items are hashable (a sweep's 256 drawn disturbances), else by comparing each with each."""
    distinct: list = []
    members: list[list[int]] = []
    try:
        where: dict = {}
        for i, d in enumerate(items):
            j = where.setdefault(d, len(distinct))
            if j == len(distinct):
                distinct.append(d)
                members.append([])
            members[j].append(i)
        return distinct, members
    except TypeError:  # an unhashable disturbance: compare
        distinct, members = [], []
    for i, d in enumerate(items):
        for j, known in enumerate(distinct):
            if known is d or known == d:
                members[j].append(i)
                break
        else:
            distinct.append(d)
            members.append([i])
    return distinct, members


def _evaluate(d: dist.Disturbance, t: float, x1: np.ndarray, x2: np.ndarray, u: np.ndarray,
              cos_x1: np.ndarray | None = None):
    if isinstance(d, dist.PaperPendulumDisturbance):
        cos = np.cos(x1) if cos_x1 is None else cos_x1
        return 0.3 * cos + 0.2 * math.cos(math.pi * t) + 0.1 * math.sin(1.5 * t) * u
    if isinstance(d, TIME_ONLY):
        return d(t, 0.0, 0.0, 0.0)
    if isinstance(d, dist.Sum):
        total = 0.0
        for term in d.terms:
            total = total + _evaluate(term, t, x1, x2, u, cos_x1)
        return total
    return np.array([d(t, float(a), float(b), float(c)) for a, b, c in zip(x1, x2, u,
                                                                          strict=True)])
