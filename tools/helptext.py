"""`--help` text from the modules' docstrings: whole paragraphs, no reST markup."""

from __future__ import annotations

import re

_LITERAL = re.compile(r"``([^`]+)``|`([^`]+)`")


def plain(text: str) -> str:
    """``text`` on one line with reST literals and references as plain words."""
    text = _LITERAL.sub(lambda m: m.group(1) or m.group(2), text)
    return " ".join(text.split())


def paragraph(doc: str | None, index: int = 0) -> str:
    """Paragraph ``index`` of a docstring, joined into one plain line."""
    parts = [p for p in (doc or "").split("\n\n") if p.strip()]
    return plain(parts[index]) if index < len(parts) else ""
