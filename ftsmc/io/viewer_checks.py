"""What a Rerun viewer needs before one is started, checked in the first second: a display for
a native viewer, free ports for a served one. Without them Rerun spends about 23 s on Rust
errors and ends in a gRPC traceback (exit 1); these checks say what to do instead in one line
(a :class:`~ftsmc.errors.ConfigError`, exit 2). Standard library only: they run before the
viewer's packages are imported.
"""

from __future__ import annotations

import errno
import os
import socket
import sys

from ftsmc.errors import ConfigError

__all__ = ["DEFAULT_GRPC_PORT", "DEFAULT_WEB_PORT", "check_free_port", "check_view_target",
           "has_display", "require_display"]

#: Ports of ``--rerun-serve`` unless ``--rerun-grpc-port`` / ``--rerun-web-port`` say others
#: (Rerun's own defaults).
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090


def has_display(environ=None) -> bool:
    """Whether a native window can open: on Linux an X11 (``DISPLAY``) or Wayland
    (``WAYLAND_DISPLAY``) display is named; macOS and Windows always have one."""
    environ = os.environ if environ is None else environ
    if not sys.platform.startswith("linux"):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def require_display(flag: str, environ=None) -> None:
    """Refuse ``flag`` (a native viewer) on a machine without a display, naming what works
    there: ``--save FILE.rrd`` (a recording to open elsewhere) or ``--rerun-serve`` (the web
    viewer, reachable through an SSH tunnel)."""
    if not has_display(environ):
        raise ConfigError(flag, "a display for the native viewer (DISPLAY and WAYLAND_DISPLAY "
                          "are unset); on a headless machine use --save FILE.rrd, or "
                          "--rerun-serve for the web viewer", "no display")


def check_free_port(port: object, flag: str, bind: str = "127.0.0.1") -> int:
    """``port`` as a TCP port nothing listens on at ``bind`` (a second server on a busy port
    would fail after the run started, or the run would stream to the first one)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ConfigError(flag, "a TCP port, 1 <= port <= 65535", port)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # As a server binds: a port left in TIME_WAIT is free, one with a listener is not.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
        except OSError as exc:
            why = "another program listens on it" if exc.errno == errno.EADDRINUSE else \
                exc.strerror
            raise ConfigError(flag, f"a free port on {bind} ({why})", port) from None
    return port


def check_view_target(save, serve: bool, grpc_port: int | None = None,
                      web_port: int | None = None) -> tuple[int, int] | None:
    """Where ``ftsmc view`` shows a log, checked before anything is loaded: ``--save``, or
    ``--rerun-serve`` on free ports (returned as ``(gRPC, web)``), or else a native viewer,
    which needs a display."""
    given = [(f, v) for f, v in (("--rerun-grpc-port", grpc_port),
                                 ("--rerun-web-port", web_port)) if v is not None]
    if save is not None and serve:
        raise ConfigError("--save", "either --save or --rerun-serve, not both", str(save))
    if given and not serve:
        raise ConfigError(given[0][0], "only with --rerun-serve", given[0][1])
    if serve:
        ports = (check_free_port(DEFAULT_GRPC_PORT if grpc_port is None else grpc_port,
                                 "--rerun-grpc-port"),
                 check_free_port(DEFAULT_WEB_PORT if web_port is None else web_port,
                                 "--rerun-web-port"))
        if ports[0] == ports[1]:
            raise ConfigError("--rerun-web-port", "a port other than --rerun-grpc-port",
                              ports[1])
        return ports
    if save is None:
        require_display("view")
    return None
