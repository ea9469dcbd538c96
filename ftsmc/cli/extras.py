"""The optional extras some subcommands need, and the check that says which one to install.

A heavy part that one subcommand uses is an extra of ``pyproject.toml`` (its measured size is in
``docs/install.md``): ``identify`` (``mujoco.sysid`` and its report's plotting),
``viewer`` (Rerun) and ``distributed`` (Ray). :func:`require_extra` imports what the extra
provides and, when that fails, raises :class:`~ftsmc.errors.MissingExtraError`, which the command
line prints as one line (``ftsmc: identify needs the 'identify' extra: pip install
'ftsmc[identify]'``) with exit code 2.
"""

from __future__ import annotations

import importlib

from ftsmc.errors import MissingExtraError

__all__ = ["EXTRA_MODULES", "require_extra"]

#: The modules each extra makes importable (pyproject's ``[project.optional-dependencies]``).
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "identify": ("mujoco.sysid", "plotly"),
    "viewer": ("rerun",),
    "distributed": ("ray",),
}


def require_extra(what: str, extra: str) -> None:
    """Raise :class:`MissingExtraError` naming ``extra`` unless its modules import.

    ``what`` is what needs it, as the user typed it (``"identify"``, ``"run --rerun"``).
    """
    for module in EXTRA_MODULES[extra]:
        try:
            importlib.import_module(module)
        except ImportError:
            raise MissingExtraError(what, extra) from None
