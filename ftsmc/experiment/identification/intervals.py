"""95 % intervals that allow for correlated replay errors: a jackknife over chunks.

The Jacobian interval of ``mujoco.sysid.calculate_intervals`` treats every residual sample as
independent noise. The replay errors of one chunk are not: an unmodelled effect makes a smooth
error that lasts the whole chunk, and the quantisation of a 1024-count encoder is not white
either. Taken as independent, hundreds of correlated samples per chunk made the stated intervals
30-60x narrower than the errors measured on hidden truths.

Here each chunk is one cluster (the chunks start from their own measured states, so their errors
are nearly independent of each other), and the covariance is the delete-one-chunk jackknife of
the linearised fit: leaving chunk ``c`` out moves the estimate by ``(H - J_c^T J_c)^-1 g_c``,
with ``H = J^T J``, ``J_c`` the chunk's rows of the Jacobian and ``g_c = J_c^T r_c`` its
gradient, and the covariance is ``(C - 1) / C`` times the sum of those moves' outer products
about their mean. The half-width is Student's ``t`` with ``C - 1`` degrees of freedom for ``C``
chunks. It is a resampling over segments without refitting. The cluster-robust sandwich
``H^-1 (sum_c g_c g_c^T) H^-1`` it replaced is the same without the chunk's own leverage
``J_c^T J_c`` in the inverse, so a chunk that carries much of a parameter's information counts
too little in it. Over the 40 hidden truths of docs/identification.md, section 4b, the
sandwich's 95 % intervals held the truth in 92.2 % of the cases (the friction's in 32 of 40),
the jackknife's in 96.9 % (36 of 40).
Coverage is measured by ``scripts/identification_coverage.py``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats

__all__ = ["chunk_jackknife_intervals"]


def chunk_jackknife_intervals(jac: np.ndarray, residuals: Sequence[np.ndarray],
                              level: float = 0.95) -> np.ndarray:
    """Half-widths of the ``level`` intervals of each parameter (columns of ``jac``).

    ``jac`` stacks the Jacobians of the chunks' residuals ``residuals`` in their order.
    """
    jac = np.asarray(jac, dtype=float)
    sizes = [len(r) for r in residuals]
    if sum(sizes) != jac.shape[0]:
        raise ValueError(f"jac has {jac.shape[0]} rows for {sum(sizes)} residuals")
    chunks = len(sizes)
    hessian = jac.T @ jac
    moves = []
    row = 0
    for r, n in zip(residuals, sizes, strict=True):
        rows = jac[row:row + n]
        gradient = rows.T @ np.asarray(r, dtype=float)
        # lstsq: without one chunk a parameter may lose all of its information.
        moves.append(np.linalg.lstsq(hessian - rows.T @ rows, gradient, rcond=None)[0])
        row += n
    moves = np.asarray(moves)
    spread = moves - moves.mean(axis=0)
    cov = spread.T @ spread * ((chunks - 1) / max(chunks, 1))
    t = stats.t.ppf(0.5 + 0.5 * level, max(chunks - 1, 1))
    return t * np.sqrt(np.clip(np.diag(cov), 0.0, None))
