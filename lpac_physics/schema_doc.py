"""The scenario schema as Markdown, and the README block it fills (between marker comments), so
the documented keys, defaults and bounds are always the dataclasses'."""

from __future__ import annotations

import re
from pathlib import Path

from lpac_physics.atomic import write_text_atomic

SCHEMA_BLOCK = "schema"


def schema_markdown() -> str:
    """The table printed by ``lpac-physics schema`` (one line per key, newline-terminated)."""
    from lpac_physics.config import schema_rows

    lines = [
        "| key | type | default | unit / allowed | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in schema_rows():  # key and default in code spans; a "|" in a cell escaped
        cells = (f"`{c}`" if i in (0, 2) else c.replace("|", "\\|") for i, c in enumerate(row))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _block(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- {name}:begin -->\n)(.*?)(<!-- {name}:end -->)", re.S)


def read_block(text: str, name: str = SCHEMA_BLOCK) -> str | None:
    """The text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``, or None."""
    match = _block(name).search(text)
    return match.group(2) if match else None


def update_block(path: Path, content: str, name: str = SCHEMA_BLOCK) -> bool:
    """Replaces the block in ``path`` with ``content``; returns whether the file changed."""
    text = path.read_text(encoding="utf-8")
    if read_block(text, name) is None:
        raise ValueError(
            f"{path} has no <!-- {name}:begin --> ... <!-- {name}:end --> block; add the two "
            "marker lines where the table goes"
        )
    new = _block(name).sub(lambda m: m.group(1) + content + m.group(3), text, count=1)
    if new != text:
        write_text_atomic(path, new)
    return new != text
