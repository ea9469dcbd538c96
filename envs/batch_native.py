"""What a loop in C needs to run a batch's glued periods itself: :class:`BatchBinding`, given by
:meth:`ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum.native_binding` (the batch lanes of
:mod:`ftsmc.experiment.lane_loop`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["BatchBinding"]


@dataclass(frozen=True)
class BatchBinding:
    """A batch's parts as a loop in C drives them: the C glue (:mod:`.batch_glue`; its
    ``paper`` says whether the theta disturbance is the paper's), MuJoCo's batch (whose
    ``state`` rows hold each simulation's integration state), the joint and actuator
    addresses ``(q_x, q_theta, v_x, v_theta, actuator)``, the physics step [s] and the
    substeps a period, the theta channel's inertia terms ``(M_xx, M_xx J_p, m L)`` (N each),
    and ``disturbance_values(k0, out)``, which fills ``out`` ``(periods, substeps, N)`` with
    the theta disturbances at the physics steps of periods ``k0``, ``k0 + 1``, ...: the
    glued period's values, at its times, through its calls."""

    glue: object
    batch: object
    addresses: tuple[int, int, int, int, int]
    physics_timestep_s: float
    substeps: int
    inertia: tuple[np.ndarray, np.ndarray, np.ndarray]
    disturbance_values: Callable[[int, np.ndarray], None]
