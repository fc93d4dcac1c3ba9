"""Google-style docstrings to Markdown (the subset the gs3lam docstrings use).

Sections are a known title alone on a line ("Args:"); their bodies are indented by four
spaces. ``Args``, ``Attributes`` and ``Raises`` entries (``name: text`` with indented
continuation lines) become tables; ``Example`` becomes a code block; every other section is
Markdown already (paragraphs and "- " bullets) and is only dedented.
"""

from __future__ import annotations

import inspect
import re
import textwrap

TABLE_SECTIONS = {"Args": "Argument", "Attributes": "Field", "Raises": "Exception"}
CODE_SECTIONS = {"Example", "Examples"}
TEXT_SECTIONS = {"Returns", "Gradients", "Numerics", "Backends", "Performance", "Note"}
_ROLE = re.compile(r":(?:class|func|meth|attr|mod|data):`~?([^`]+)`")


def inline(text: str) -> str:
    """Sphinx roles and ``double backticks`` to Markdown code spans."""
    return _ROLE.sub(r"`\1`", text).replace("``", "`")


def _entries(body: list[str]) -> list[tuple[str, str]]:
    """``name: text`` entries with continuation lines (indented further) joined."""
    out: list[tuple[str, str]] = []
    for line in body:
        if not line.strip():
            continue
        if not line.startswith(" "):
            name, sep, text = line.partition(":")
            if not sep:
                raise ValueError(f"docstring entry without 'name:': {line!r}")
            out.append((name.strip(), text.strip()))
        elif out:
            out[-1] = (out[-1][0], f"{out[-1][1]} {line.strip()}")
        else:
            raise ValueError(f"docstring continuation line before any entry: {line!r}")
    return out


def _split_sections(doc: str) -> tuple[list[str], list[tuple[str, list[str]]]]:
    known = set(TABLE_SECTIONS) | CODE_SECTIONS | TEXT_SECTIONS
    intro: list[str] = []
    sections: list[tuple[str, list[str]]] = []
    for line in doc.splitlines():
        title = line[:-1] if line.endswith(":") else ""
        if title in known:
            sections.append((title, []))
        elif line and not line.startswith(" ") and sections and sections[-1][0] != "":
            sections.append(("", [line]))  # unindented text after a section: a paragraph
        elif sections:
            sections[-1][1].append(line)
        else:
            intro.append(line)
    return intro, [(t, textwrap.dedent("\n".join(b)).strip("\n").splitlines()) for t, b in sections]


def section_entries(obj: object, title: str) -> list[tuple[str, str]]:
    """The entries of one table section of ``obj``'s docstring (e.g. every documented arg)."""
    _, sections = _split_sections(inspect.getdoc(obj) or "")
    return [e for t, body in sections if t == title for e in _entries(body)]


def docstring_markdown(obj: object, heading: str = "####") -> str:
    doc = inspect.getdoc(obj)
    if not doc:
        raise ValueError(f"{obj!r} has no docstring to document")
    intro, sections = _split_sections(doc)
    parts = [inline("\n".join(intro).strip())]
    for title, body in sections:
        if title:
            parts.append(f"{heading} {title}")
        if title in TABLE_SECTIONS:
            rows = [f"| {TABLE_SECTIONS[title]} | Description |", "| --- | --- |"]
            for name, text in _entries(body):
                rows.append(f"| `{name}` | {inline(text).replace('|', '&#124;')} |")
            parts.append("\n".join(rows))
        elif title in CODE_SECTIONS:
            parts.append("```pycon\n" + "\n".join(body) + "\n```")
        else:
            parts.append(inline("\n".join(body)))
    return "\n\n".join(p for p in parts if p) + "\n"
