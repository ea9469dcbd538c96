"""95 % intervals that allow for correlated replay errors: a sandwich covariance over chunks.

The Jacobian interval of ``mujoco.sysid.calculate_intervals`` treats every residual sample as
independent noise. The replay errors of one chunk are not: a wrong start velocity or an unmodelled
effect makes a smooth error that lasts the whole chunk, and the quantisation of a 1024-count
encoder is not white either. Taken as independent, hundreds of correlated samples per chunk made
the stated intervals 30-60x narrower than the errors measured on hidden truths.

Here each chunk is one cluster (the chunks start from fresh measured states, so their errors are
nearly independent of each other): the cluster-robust sandwich ``H^-1 (sum_c g_c g_c^T) H^-1``
with ``H = J^T J`` and ``g_c = J_c^T r_c`` the gradient of chunk ``c``, scaled by ``C / (C - 1)``,
and the half-width is Student's ``t`` with ``C - 1`` degrees of freedom for ``C`` chunks. It is
the large-sample form of a bootstrap over chunks, without refitting. Coverage measured on drawn
truths: ``scripts/identification_coverage.py`` (docs/identification.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats

__all__ = ["chunk_sandwich_intervals"]


def chunk_sandwich_intervals(jac: np.ndarray, residuals: Sequence[np.ndarray],
                             level: float = 0.95) -> np.ndarray:
    """Half-widths of the ``level`` intervals of each parameter (columns of ``jac``).

    ``jac`` stacks the Jacobians of the chunks' residuals ``residuals`` in their order.
    """
    jac = np.asarray(jac, dtype=float)
    sizes = [len(r) for r in residuals]
    if sum(sizes) != jac.shape[0]:
        raise ValueError(f"jac has {jac.shape[0]} rows for {sum(sizes)} residuals")
    chunks = len(sizes)
    h_inv = np.linalg.pinv(jac.T @ jac)
    meat = np.zeros((jac.shape[1], jac.shape[1]))
    row = 0
    for r, n in zip(residuals, sizes, strict=True):
        g = jac[row:row + n].T @ np.asarray(r, dtype=float)
        meat += np.outer(g, g)
        row += n
    cov = h_inv @ meat @ h_inv * (chunks / max(chunks - 1, 1))
    t = stats.t.ppf(0.5 + 0.5 * level, max(chunks - 1, 1))
    return t * np.sqrt(np.clip(np.diag(cov), 0.0, None))
