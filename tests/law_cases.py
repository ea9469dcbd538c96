"""Scalar FTSMC laws that differ from instance to instance, for the batch tests
(tests/test_batch.py, tests/test_compiled_kernels.py)."""

import math

from ftsmc.gains import paper_gains
from ftsmc.laws import LAWS
from ftsmc.models import CartPoleParameters, ReducedPendulumModel


def varied_laws(name: str, sdot_source: str, n: int, dt: float) -> list:
    """``n`` laws ``name`` with different nominal models, gains and limits (every third one
    clamps at 6 N)."""
    out = []
    for i in range(n):
        model = ReducedPendulumModel(CartPoleParameters(cart_mass_kg=1.0 + 0.1 * i))
        gains = paper_gains("pendulum").replace(kappa=5.0 + 2 * i, gamma2=0.4 + 0.05 * i)
        u_limit = 6.0 if i % 3 == 0 else math.inf
        out.append(LAWS[name](model, gains, dt=dt, u_limit=u_limit, sdot_source=sdot_source))
    return out
