"""Name the glfw wheel's own library for pyGLFW, so that importing MuJoCo starts no process.

``import mujoco`` imports its GLFW context, and with it pyGLFW. Unless ``PYGLFW_LIBRARY``
names a library, pyGLFW reads the version of every ``libglfw`` it finds by starting a Python
subprocess per candidate (a crash while probing must not kill the caller). That costs 0.05 s of
every ``ftsmc`` process here when the machine is quiet and 0.1-0.2 s on a busy one: the
command's own start, and each sweep worker's start.

The command line opens no window (its viewer is Rerun). So :func:`name_bundled_glfw` sets
``PYGLFW_LIBRARY``, the variable pyGLFW documents for this, to the library the glfw wheel
ships, in the folder pyGLFW itself searches first (``x11``, or ``wayland`` where the session or
``PYGLFW_LIBRARY_VARIANT`` says so). On a machine with no other ``libglfw``, that is the one
pyGLFW's search would load; where a newer one is installed elsewhere, the command line takes
the wheel's instead (an offscreen frame through GLFW works with either). It changes nothing
where the variable is set already, where glfw is not installed or ships no library, or outside
Linux. Library users who import ftsmc in their own programs are not affected: only the
command line calls it, and its child processes (a sweep's workers) inherit the variable.
"""

from __future__ import annotations

import importlib.util
import os
import sys

__all__ = ["bundled_glfw_library", "name_bundled_glfw"]


def bundled_glfw_library(environ=os.environ) -> str | None:
    """The path of the ``libglfw.so`` in the installed glfw wheel, or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        spec = importlib.util.find_spec("glfw")
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin is None:
        return None
    variant = environ.get("PYGLFW_LIBRARY_VARIANT", "").lower()
    if variant not in ("wayland", "x11"):
        variant = "wayland" if environ.get("XDG_SESSION_TYPE") == "wayland" else "x11"
    path = os.path.join(os.path.dirname(spec.origin), variant, "libglfw.so")
    return path if os.path.isfile(path) else None


def name_bundled_glfw(environ=os.environ) -> str | None:
    """Set ``PYGLFW_LIBRARY`` to :func:`bundled_glfw_library` where it is unset (and glfw
    not imported yet); returns what it set, or None."""
    if environ.get("PYGLFW_LIBRARY") or "glfw" in sys.modules:
        return None
    path = bundled_glfw_library(environ)
    if path is not None:
        environ["PYGLFW_LIBRARY"] = path
    return path
