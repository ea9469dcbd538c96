"""Small helpers shared by the command line's file formats (TOML in, JSON out)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError
from ftsmc.io.output_paths import check_input_file

__all__ = ["from_json_number", "jsonable", "parse_toml", "read_toml"]


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars made Python numbers and every non-finite float made ``None``,
    so ``json.dumps(..., allow_nan=False)`` writes strict JSON (RFC 8259 has no inf or nan).

    The encoding, documented with every JSON file the project writes: ``null`` for a number
    means "not finite" -- an instant that never happened (a reaching or swing-up time that was
    not reached, ``inf`` in Python), a limit that is not set (an unlimited rail's margin), or an
    index that is undefined (``nan``, e.g. the reaching time of a law without a sliding
    variable). Read it back with :func:`from_json_number`."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def from_json_number(value: Any, missing: float = math.inf) -> float:
    """A number of a JSON file written with :func:`jsonable`: ``null`` becomes ``missing``
    (``inf`` for the instants and margins of a summary)."""
    return missing if value is None else float(value)


def read_toml(path: str | Path, what: str) -> dict:
    """Parse the TOML file ``path``; a missing or malformed file is a :class:`ConfigError` that
    names ``what`` (e.g. ``"sweep spec"``)."""
    path = Path(path)
    # A FIFO or a device would block the read forever, a folder cannot be read: refused first.
    check_input_file(path, what, "TOML file")
    try:
        return parse_toml(path.read_text())
    except FileNotFoundError:
        raise ConfigError(what, "an existing TOML file", str(path)) from None
    except IsADirectoryError:
        raise ConfigError(what, "a TOML file (this path is a folder)", str(path)) from None
    except UnicodeDecodeError:
        raise ConfigError(what, "a UTF-8 TOML file", str(path)) from None
    except OSError as exc:
        raise ConfigError(what, f"a readable TOML file ({exc.strerror})", str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path}", "valid TOML", str(exc)) from None


def parse_toml(text: str) -> dict:
    """``tomllib.loads(text)``; arrays or inline tables nested deeper than Python's stack
    allows (tomllib recurses once per level) are a :class:`tomllib.TOMLDecodeError`, not a
    RecursionError."""
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise tomllib.TOMLDecodeError("arrays or inline tables nested too deeply for the "
                                      "parser") from None
