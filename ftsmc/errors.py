"""Errors raised by the controller core.

They subclass builtins (python-control style) so callers can catch ``ValueError``.
"""

from __future__ import annotations

__all__ = ["ConfigError", "constraint_error"]


class ConfigError(ValueError):
    """A parameter violates a documented constraint.

    The message always names the parameter, the constraint and the offending value, e.g.
    ``gains.gamma2 must satisfy 0 < gamma2 < 1, got 1.5``.
    """

    def __init__(self, parameter: str, constraint: str, value: object):
        self.parameter = parameter
        self.constraint = constraint
        self.value = value
        super().__init__(f"{parameter} must satisfy {constraint}, got {value!r}")


def constraint_error(parameter: str, constraint: str, value: object) -> ConfigError:
    """Build a :class:`ConfigError` (kept as a function so call sites read as prose)."""
    return ConfigError(parameter, constraint, value)
