"""Generated blocks inside hand-written documents: the text between
``<!-- NAME begin -->`` and ``<!-- NAME end -->`` lines is written only from a run's data, so a
test can render it again and check the document holds it verbatim."""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["demoted", "held", "replace_block"]


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- {re.escape(name)} begin -->\n)(.*?)(\n<!-- {re.escape(name)} "
                      r"end -->)", re.S)


def held(text: str, name: str) -> str | None:
    """The block ``name`` as ``text`` holds it (``None`` if it has none)."""
    m = _pattern(name).search(text)
    return None if m is None else m.group(2)


def replace_block(path: Path, name: str, block: str) -> bool:
    """Write ``block`` as the block ``name`` of the document ``path``; True if it changed."""
    old = path.read_text()
    if held(old, name) is None:
        raise ValueError(f"{path} has no block {name} (<!-- {name} begin --> ... end -->)")
    new = _pattern(name).sub(lambda m: m.group(1) + block + m.group(3), old)
    if new != old:
        path.write_text(new)
    return new != old


def demoted(markdown: str, levels: int) -> str:
    """``markdown`` with every ATX heading ``levels`` deeper (a card inside a section)."""
    return re.sub(r"^(#+) ", lambda m: "#" * (len(m.group(1)) + levels) + " ", markdown,
                  flags=re.M)
