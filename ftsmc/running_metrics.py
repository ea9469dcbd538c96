"""The indices of :func:`ftsmc.metrics.summarize`, accumulated over a record fed in chunks.

A closed loop at 1 kHz for an hour has 3.6 million samples; keeping them to score the run at
the end costs memory that grows with the run. :class:`RunningSummary` takes the samples chunk by
chunk (each chunk is scored with the functions of :mod:`ftsmc.metrics` on the chunk plus the
last sample of the previous one, so the integrals add up exactly like windowed ones) and keeps
only a few floats per index, so a run's memory does not grow with its duration -- except for
``chattering_hf_share``, a spectral share of the whole record, for which the command is kept as
float64 blocks of 1 MiB (8 bytes per sample, not a row of the run; the instants too,
only if they are not uniform). The share is then computed with a DCT-II of the record, which is the
plain FFT of its even extension that :func:`ftsmc.metrics.chattering` takes (same bins, same
powers), at half its memory.

The result equals ``metrics.summarize`` on the concatenated record up to rounding (the sums are
added chunk by chunk: relative differences of order 1e-15, pinned at 1e-12 by the tests).
"""

from __future__ import annotations

import math

import numpy as np

from . import metrics
from .dct import dct_ii
from .errors import ConfigError
from .validation import choice, integer, nonnegative, positive

__all__ = ["RunningSummary"]


def _sum_of_squares(values: np.ndarray) -> float:
    """``sum(values**2)`` in numpy's own loop (single-threaded, the same on every machine)."""
    return np.einsum("i,i->", values, values)


class _Samples:
    """A growing float64 record in fixed 1 MiB blocks: appending never copies what is stored,
    and the blocks are large enough that the allocator maps them from (and returns them to)
    the system instead of keeping them in its heap."""

    BLOCK = 1 << 17  # samples per block (1 MiB)

    def __init__(self, first: np.ndarray | None = None):
        self._blocks: list[np.ndarray] = []
        self._fill = self.BLOCK
        if first is not None:
            self.append(first)

    def append(self, values: np.ndarray) -> None:
        i = 0
        while i < len(values):
            if self._fill == self.BLOCK:
                self._blocks.append(np.empty(self.BLOCK))
                self._fill = 0
            k = min(self.BLOCK - self._fill, len(values) - i)
            self._blocks[-1][self._fill:self._fill + k] = values[i:i + k]
            self._fill += k
            i += k

    def array(self) -> np.ndarray:
        """Everything appended, as one new array."""
        if not self._blocks:
            return np.empty(0)
        return np.concatenate([*self._blocks[:-1], self._blocks[-1][:self._fill]])


class RunningSummary:
    """Online :func:`ftsmc.metrics.summarize` (without windows).

    Parameters
    ----------
    reaching_band : float
        Band of the reaching time of ``s`` [unit of s], ``>= 0``.
    settling_tolerance : float
        Absolute band of the settling time of ``e1`` [unit of e1], ``> 0``.
    cutoff_hz : float
        Chattering cutoff [Hz], ``> 0``.
    isv_method : str
        See :func:`ftsmc.metrics.isv` (``"zoh"`` for a held command).
    segment_samples : int or None
        ``None`` (default): ``chattering_hf_share`` from the whole record, exactly as
        :func:`ftsmc.metrics.chattering` (the command is kept: memory grows with the run). An
        integer ``L >= 1024``: memory stays bounded for runs of any length (a real rig's hour):
        at most ``L`` samples are kept; each full segment of ``L`` samples is folded into the
        share's two sums (the energy above the cutoff and the total energy of the segment with
        its own mean removed, from the same DCT-II) and dropped. A run of at most ``L``
        samples gets exactly the unsegmented value; a longer one the segment-averaged share,
        which leaves out the power below one bin of a segment (``1 / (2 L h)`` Hz).
    """

    def __init__(self, *, reaching_band: float = 1e-2, settling_tolerance: float = 1e-2,
                 cutoff_hz: float = metrics.DEFAULT_CUTOFF_HZ, isv_method: str = "trapezoid",
                 segment_samples: int | None = None):
        self.reaching_band = nonnegative("reaching_band", reaching_band)
        self.settling_tolerance = positive("settling_tolerance", settling_tolerance)
        self.cutoff_hz = positive("cutoff_hz", cutoff_hz)
        self.isv_method = choice("isv_method", isv_method, ("trapezoid", "linear", "zoh"))
        self.n = 0
        self._t0 = math.nan
        self._t_last = math.nan
        self._last: np.ndarray | None = None  # (5,) last sample: t, e1, e2, u, s
        self._sums = dict.fromkeys(("iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv", "tv"), 0.0)
        self._max_abs_u = 0.0
        self._reaching = math.nan
        self._settling = math.nan
        self._u_all = _Samples()  # the command
        # Instants are stored only once they stop being uniform (metrics' criterion below).
        self._t_all: _Samples | None = None
        self._h0 = math.nan
        self._h_min, self._h_max = math.inf, -math.inf
        if segment_samples is not None:
            segment_samples = integer("segment_samples", segment_samples, low=1024)
            self._t_all = _Samples()  # a segment's own instants give its own sampling rate
        self.segment_samples = segment_samples
        self._stored = 0  # samples in _u_all
        self._folded = [0.0, 0.0]  # energy above the cutoff, total energy of folded segments
        self._segments_folded = 0

    def add(self, t, e1, e2, u, s) -> None:
        """Append a chunk of samples (1-D arrays of one length, finite, ``t`` increasing and
        after the previous chunk's last instant)."""
        fresh = np.vstack([np.asarray(v, dtype=float) for v in (t, e1, e2, u, s)])
        if fresh.shape[1] == 0:
            return
        if self._last is None:
            self._t0 = float(fresh[0, 0])
            self._reaching = self._settling = self._t0
            chunk = fresh
        else:
            chunk = np.hstack((self._last[:, None], fresh))
        self._last = chunk[:, -1].copy()
        self._t_last = float(chunk[0, -1])
        self.n += fresh.shape[1]
        self._u_all.append(fresh[3])
        self._stored += fresh.shape[1]
        self._track_instants(chunk[0], fresh[0])
        if self.segment_samples is not None and self._stored >= self.segment_samples:
            self._fold_segments()
        self._max_abs_u = max(self._max_abs_u, float(np.max(np.abs(fresh[3]))))
        if chunk.shape[1] < 2:
            return
        tc, e1c, e2c, uc, sc = chunk
        sums = self._sums
        sums["iae_e1"] += metrics.iae(tc, e1c)
        sums["iae_e2"] += metrics.iae(tc, e2c)
        sums["itae_e1"] += metrics.itae(tc, e1c, t_origin=self._t0)
        sums["itae_e2"] += metrics.itae(tc, e2c, t_origin=self._t0)
        sums["isv"] += metrics.isv(tc, uc, method=self.isv_method)
        sums["tv"] += float(np.sum(np.abs(np.diff(uc))))
        # A chunk whose samples all lie in the band leaves the last entry where it was; any
        # sample outside it moves the entry into this chunk (or to inf at its end).
        reaching = metrics.reaching_time(tc, sc, self.reaching_band)
        if reaching != tc[0]:
            self._reaching = reaching
        settling = metrics.settling_time(tc, e1c, self.settling_tolerance)
        if settling != tc[0]:
            self._settling = settling

    def _track_instants(self, t: np.ndarray, fresh_t: np.ndarray) -> None:
        if len(t) >= 2:
            h = np.diff(t)
            if math.isnan(self._h0):
                self._h0 = float(h[0])
            self._h_min = min(self._h_min, float(h.min()))
            self._h_max = max(self._h_max, float(h.max()))
        if self._t_all is not None:
            self._t_all.append(fresh_t)
        elif self._h_max - self._h_min > 0.5e-9 * self._h0:
            # Not uniform: from now on the instants are needed. The ones before were uniform
            # (to 1e-9), so they are rebuilt from the first instant and step: exactly the
            # plants' clocks ``k dt`` when the record starts at 0, else equal to ~1e-9 h.
            before = self.n - len(fresh_t)
            self._t_all = _Samples(self._t0 + self._h0 * np.arange(before))
            self._t_all.append(fresh_t)

    @property
    def samples_held(self) -> int:
        """Command samples kept for the chattering share now (bounded with
        ``segment_samples``)."""
        return self._stored

    def _fold_segments(self) -> None:
        """Fold every full segment into the share's sums and drop its samples."""
        u, t = self._u_all.array(), self._t_all.array()
        size = self.segment_samples
        start = 0
        while len(u) - start >= size:
            high, total = self._hf_energies(u[start:start + size].copy(),
                                            t[start:start + size], uniform=False)
            self._folded[0] += high
            self._folded[1] += total
            self._segments_folded += 1
            start += size
        self._u_all, self._t_all = _Samples(u[start:]), _Samples(t[start:])
        self._stored = len(u) - start

    def _hf_share(self) -> float:
        u = self._u_all.array()
        if self._segments_folded:
            high, total = self._folded
            if len(u) >= 2:
                extra = self._hf_energies(u, self._t_all.array(), uniform=False)
                high, total = high + extra[0], total + extra[1]
            return _share(high, total)
        uniform = not self._h_max - self._h_min > 1e-9 * (self._t_last - self._t0) / (len(u) - 1)
        high, total = self._hf_energies(u, None if uniform else self._t_all.array(),
                                        uniform=uniform)
        return _share(high, total)

    def _hf_energies(self, u: np.ndarray, t: np.ndarray | None, uniform: bool
                     ) -> tuple[float, float]:
        """(energy above the cutoff, total energy) of ``u - mean(u)`` (``u`` is this method's
        own copy) sampled at ``t`` (``None``: uniform from the record's first to last
        instant)."""
        n = len(u)
        duration = self._t_last - self._t0 if t is None else float(t[-1] - t[0])
        mean_h = duration / (n - 1)
        fs = (n - 1) / duration
        if not self.cutoff_hz < 0.5 * fs:
            # The record cannot resolve the cutoff (a real rig's host that answered only every
            # 17th report on a loaded machine): the share is not measured (NaN), and the run's
            # other figures stand. metrics.chattering, given such a record, says so by name.
            return math.nan, math.nan
        if t is not None and not uniform and float(np.ptp(np.diff(t))) > 1e-9 * mean_h:
            # Non-uniform: metrics' resampling of the linear interpolant on n uniform instants.
            u = np.interp(np.linspace(t[0], t[-1], n), t, u)
        u -= u.mean()
        # DCT-II bin k is the even extension's FFT bin k, at k fs / (2 n) Hz, same power.
        c = dct_ii(u)  # scipy's pocketfft, without scipy.fft's 0.25 s import (ftsmc.dct)
        # einsum's own loop, not np.dot: OpenBLAS splits a dot of 10,000 values or more
        # across its threads, whose partial sums then depend on the machine's core count, and
        # its idle worker spins on the other core for a while after each such call, which
        # slowed the next run's loop by a quarter (and the log writer's thread beside it).
        total = float(_sum_of_squares(c))
        if total == 0.0:
            return 0.0, 0.0
        step = fs / (2 * n)
        k0 = int(self.cutoff_hz / step)  # first bin above the cutoff (as metrics' freqs > cutoff)
        while k0 * step <= self.cutoff_hz:
            k0 += 1
        while k0 > 0 and (k0 - 1) * step > self.cutoff_hz:
            k0 -= 1
        high = c[k0:]
        return float(_sum_of_squares(high)), total

    def result(self) -> dict[str, float]:
        """The indices of :func:`ftsmc.metrics.summarize` (``n >= 2`` samples needed)."""
        if self.n < 2:
            raise ConfigError("t", "len(t) >= 2", self.n)
        sums = self._sums
        return {
            "iae_e1": sums["iae_e1"],
            "iae_e2": sums["iae_e2"],
            "itae_e1": sums["itae_e1"],
            "itae_e2": sums["itae_e2"],
            "isv": sums["isv"],
            "max_abs_u": self._max_abs_u,
            "reaching_time": self._reaching,
            "settling_time": self._settling,
            "chattering_tv_per_s": sums["tv"] / (self._t_last - self._t0),
            "chattering_hf_share": self._hf_share(),
        }


def _share(high: float, total: float) -> float:
    """The high-frequency share of ``total`` (0 for a constant command; NaN where a part of
    the record could not resolve the cutoff)."""
    if math.isnan(high) or math.isnan(total):
        return math.nan
    return high / total if total > 0.0 else 0.0
