"""Render the library's plain-text math in docstrings as written.

robustgame's docstrings are meant to be read in a terminal (``help(...)``), so they write
math as text: ``|α| < 1``, ``‖s_F − ŝ_F‖²``, ``|autograd − finite difference|``. In
reStructuredText ``|word|`` is a *substitution reference*, so autodoc would report an
undefined substitution for each. This extension escapes the bars before docutils sees them,
and also inserts the escaped space that reST needs between an inline literal and a letter
right after it (````nn.Module``s``). Literal blocks (after ``::``), doctest blocks
(``>>>``) and inline literals are left untouched, and so are table and line-block lines.
"""

from __future__ import annotations

import re

_LITERAL = re.compile(r"(``.+?``)")


def _space_after_literals(line: str) -> str:
    """Insert reST's escaped space between an inline literal and a letter that follows it."""
    out, pos = [], 0
    for m in _LITERAL.finditer(line):  # left to right, so opening and closing marks pair up
        out.append(line[pos:m.end()])
        if m.end() < len(line) and line[m.end()].isalnum():
            out.append("\\ ")
        pos = m.end()
    out.append(line[pos:])
    return "".join(out)


def _escape_bars(line: str) -> str:
    parts = _LITERAL.split(line)
    # even indices are plain text, odd ones inline literals
    for i in range(0, len(parts), 2):
        parts[i] = re.sub(r"(?<!\\)\|", r"\\|", parts[i])
    return "".join(parts)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def fix_lines(lines: list[str]) -> None:
    """Rewrite docstring ``lines`` in place (the autodoc-process-docstring contract)."""
    literal_indent: int | None = None  # indentation of the paragraph that opened a literal block
    pending_literal: int | None = None
    in_doctest = False
    for i, line in enumerate(lines):
        stripped = line.strip()
        if pending_literal is not None and stripped:
            if _indent(line) > pending_literal:
                literal_indent = pending_literal
            pending_literal = None
        if literal_indent is not None:
            if not stripped or _indent(line) > literal_indent:
                continue
            literal_indent = None
        if in_doctest:
            if not stripped:
                in_doctest = False
            continue
        if stripped.startswith(">>>"):
            in_doctest = True
            continue
        if stripped.endswith("::"):
            pending_literal = _indent(line)
        if stripped in ("|", "") or stripped.startswith(("| ", "+-", "+=")):
            continue
        new = _space_after_literals(line)
        lines[i] = _escape_bars(new) if "|" in new else new


def _process(app, what, name, obj, options, lines):
    fix_lines(lines)


def setup(app):
    app.connect("autodoc-process-docstring", _process)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
