"""Small helpers shared by the command line's file formats (TOML in, JSON out)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError

__all__ = ["jsonable", "read_toml"]


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars made Python numbers and non-finite floats spelled out
    (``nan`` -> ``None``, ``inf`` -> ``"inf"``), so ``json.dumps`` writes strict JSON."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def read_toml(path: str | Path, what: str) -> dict:
    """Parse the TOML file ``path``; a missing or malformed file is a :class:`ConfigError` that
    names ``what`` (e.g. ``"sweep spec"``)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(what, "an existing TOML file", str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path}", "valid TOML", str(exc)) from None
