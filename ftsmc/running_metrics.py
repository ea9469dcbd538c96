"""The indices of :func:`ftsmc.metrics.summarize`, accumulated over a record fed in chunks.

A closed loop at 1 kHz for an hour has 3.6 million samples; keeping them to score the run at
the end costs memory that grows with the run. :class:`RunningSummary` takes the samples chunk by
chunk (each chunk is scored with the functions of :mod:`ftsmc.metrics` on the chunk plus the
last sample of the previous one, so the integrals add up exactly like windowed ones) and keeps
only a few floats per index, so a run's memory does not grow with its duration -- except for
``chattering_hf_share``, a spectral share of the whole record, for which the command and its
instants are kept as two packed float64 arrays (16 bytes per sample, not a row of the run).

The result equals ``metrics.summarize`` on the concatenated record up to rounding (the sums are
added chunk by chunk: relative differences of order 1e-15, pinned at 1e-12 by the tests).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from . import metrics
from .errors import ConfigError
from .validation import choice, nonnegative, positive

__all__ = ["RunningSummary"]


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
    """

    def __init__(self, *, reaching_band: float = 1e-2, settling_tolerance: float = 1e-2,
                 cutoff_hz: float = metrics.DEFAULT_CUTOFF_HZ, isv_method: str = "trapezoid"):
        self.reaching_band = nonnegative("reaching_band", reaching_band)
        self.settling_tolerance = positive("settling_tolerance", settling_tolerance)
        self.cutoff_hz = positive("cutoff_hz", cutoff_hz)
        self.isv_method = choice("isv_method", isv_method, ("trapezoid", "linear", "zoh"))
        self.n = 0
        self._t0 = math.nan
        self._last: np.ndarray | None = None  # (5,) last sample: t, e1, e2, u, s
        self._sums = dict.fromkeys(("iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv", "tv"), 0.0)
        self._max_abs_u = 0.0
        self._reaching = math.nan
        self._settling = math.nan
        self._t_all = array("d")
        self._u_all = array("d")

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
        self.n += fresh.shape[1]
        self._t_all.frombytes(np.ascontiguousarray(fresh[0]).tobytes())
        self._u_all.frombytes(np.ascontiguousarray(fresh[3]).tobytes())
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

    def result(self) -> dict[str, float]:
        """The indices of :func:`ftsmc.metrics.summarize` (``n >= 2`` samples needed)."""
        if self.n < 2:
            raise ConfigError("t", "len(t) >= 2", self.n)
        t = np.frombuffer(self._t_all, dtype=float)
        u = np.frombuffer(self._u_all, dtype=float)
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
            "chattering_tv_per_s": sums["tv"] / (float(t[-1]) - self._t0),
            "chattering_hf_share": metrics.chattering(t, u, self.cutoff_hz).hf_share,
        }
