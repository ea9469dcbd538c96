"""``ftsmc examples DIR``: copy the example files into DIR, from a checkout or an installed wheel.

::

    ftsmc examples my_study                 # my_study/calibration.toml, my_study/sweeps/*.toml
    ftsmc sweep my_study/sweeps/quick.toml  # then use them as the README does

The files are the repository's ``examples/`` folder, which the wheel ships as package data
(``ftsmc/examples``): the sweep and tuning specs of ``docs/sweeps.md`` and the rig calibration
template of ``docs/hardware.md``. Existing files are never overwritten unless ``--force``.
"""

from __future__ import annotations

import os
from pathlib import Path

from ftsmc.errors import ConfigError

__all__ = ["example_files", "examples_root", "copy_examples", "register"]


def examples_root() -> Path:
    """The installed examples folder (``ftsmc/examples``: in a checkout a link to
    ``examples/``, in a wheel its copy)."""
    root = Path(__file__).resolve().parents[1] / "examples"
    if not root.is_dir():
        raise FileNotFoundError(f"the example files are missing from this installation "
                                f"({root}); reinstall ftsmc")
    return root


def example_files() -> list[Path]:
    """Every example file, relative to :func:`examples_root`, sorted."""
    root = examples_root()
    return sorted(p.relative_to(root) for p in root.rglob("*.toml") if p.is_file())


def copy_examples(dest: str | Path, *, force: bool = False) -> list[Path]:
    """Copy every example file into ``dest`` (created if needed), keeping the layout; the
    paths written. Refuses (:class:`ConfigError`) to overwrite a file unless ``force``."""
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise ConfigError("DIR", "a folder (or a path to create)", str(dest))
    root = examples_root()
    files = example_files()
    existing = [str(dest / f) for f in files if os.path.lexists(dest / f)]
    if existing and not force:
        raise ConfigError("DIR", "a folder without the example files (or --force to "
                          "overwrite them)", f"{dest} holding {', '.join(existing)}")
    from ftsmc.io.output_paths import atomic_output, check_output_file

    for rel in files:  # even with --force: never through a link, onto a device or the source
        check_output_file(dest / rel, "DIR", [("the installed example", root / rel)])
    written = []
    for rel in files:
        target = dest / rel
        with atomic_output(target, "DIR") as f:
            f.write((root / rel).read_bytes())
        written.append(target)
    return written


def _command(args) -> int:
    written = copy_examples(args.dir, force=args.force)
    for path in written:
        print(path)
    dest = Path(args.dir)
    print(f"next: ftsmc sweep {dest / 'sweeps' / 'quick.toml'} --out runs/quick")
    return 0


def register(subparsers) -> None:
    """Add ``ftsmc examples`` to the CLI."""
    p = subparsers.add_parser("examples", help="copy the example sweep/tune specs and the "
                              "calibration template into a folder",
                              description=__doc__.splitlines()[0])
    p.add_argument("dir", metavar="DIR", help="destination folder (created if needed)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.set_defaults(func=_command)
