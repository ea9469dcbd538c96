"""``ftsmc list``: the built-in scenarios, controllers and plants."""

from __future__ import annotations

__all__ = ["register"]


def _list(args) -> int:
    from ftsmc import envs
    from ftsmc.experiment.scenarios import BUILTIN_SCENARIOS
    from ftsmc.factory import CONTROLLERS

    print("scenarios:")
    for name, cfg in BUILTIN_SCENARIOS.items():
        print(f"  {name:<20} {cfg.get('description', '')}")
    print("controllers:")
    for name, text in CONTROLLERS.items():
        print(f"  {name:<20} {text}")
    print("plants:", ", ".join(envs.PLANTS))
    return 0


def register(sub) -> None:
    """Add ``ftsmc list`` to the parser."""
    lst = sub.add_parser("list", help="list built-in scenarios, controllers and plants")
    lst.set_defaults(func=_list)
