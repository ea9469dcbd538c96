"""Every plant the controller can drive, behind one ``dm_env`` interface.

The interface is documented in :mod:`ftsmc.envs.interface`.

Build any of them with :func:`make`::

    env = ftsmc.envs.make("pendulum", duration_s=20.0)
    env = ftsmc.envs.make("vdp", disturbance="triangle")
    env = ftsmc.envs.make("mujoco", rail="unlimited")
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

__all__ = ["PLANTS", "make"]

#: name -> "module:class" of each plant. Imported lazily so that ``ftsmc.envs.make("vdp")`` never
#: imports MuJoCo and the hardware adapter never imports the simulator.
PLANTS: dict[str, str] = {
    "vdp": "ftsmc.envs.analytic:VanDerPolPlant",
    "duffing": "ftsmc.envs.analytic:DuffingPlant",
    "pendulum": "ftsmc.envs.analytic:ReducedPendulumPlant",
    "mujoco": "ftsmc.envs.mujoco_rig:MujocoCartPendulum",
    "hardware": "ftsmc.envs.hardware:HardwareCartPendulum",
}


def plant_class(name: str) -> type:
    """The class registered under ``name``; unknown names list the valid ones."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; valid plants: {', '.join(sorted(PLANTS))}")
    module_name, class_name = PLANTS[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def plant_options(name: str) -> list[str]:
    """Keyword options accepted by the plant ``name``."""
    sig = inspect.signature(plant_class(name).__init__)
    return [p for p in sig.parameters if p != "self"]


def make(name: str, **options: Any):
    """Build the plant ``name`` with keyword ``options``.

    Unknown names and unknown options raise :class:`ValueError` listing the valid ones.
    """
    cls = plant_class(name)
    valid = plant_options(name)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for plant {name!r}; "
            f"valid options: {', '.join(valid)}"
        )
    return cls(**options)
