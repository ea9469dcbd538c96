"""MJCF models of the cart-pendulum rig (see ``models/README.md`` for every number's source).

Only path helpers live here; models are built and varied in :mod:`ftsmc.envs.rig_physics`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["CART_PENDULUM_XML", "SCENE_XML", "available_models", "model_path"]

#: The rig alone (rail, cart, pole, motor, encoders).
CART_PENDULUM_XML = "cart_pendulum.xml"
#: The rig with floor, light and cameras (includes ``cart_pendulum.xml``).
SCENE_XML = "scene.xml"


def _model_dir() -> Path:
    # The package is installed as plain files (editable or wheel), so the resource directory is a
    # real directory that MuJoCo can read, includes resolved relative to it.
    return Path(str(resources.files(__name__)))


def available_models() -> list[str]:
    """File names of the MJCF models shipped in this package, sorted."""
    return sorted(p.name for p in _model_dir().glob("*.xml"))


def model_path(name: str = CART_PENDULUM_XML) -> Path:
    """Absolute path of the model file ``name`` (e.g. ``"scene.xml"``).

    Raises
    ------
    FileNotFoundError
        If no such model is shipped; the message lists the available ones.
    """
    path = _model_dir() / name
    if not path.is_file():
        raise FileNotFoundError(
            f"no model {name!r} in {_model_dir()}; available: {', '.join(available_models())}"
        )
    return path
