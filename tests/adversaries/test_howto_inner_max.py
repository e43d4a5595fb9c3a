"""The code of docs/howto/inner_max.rst runs as printed (its assertions are the checks)."""

from __future__ import annotations

from pathlib import Path

PAGE = Path(__file__).resolve().parents[2] / "docs" / "howto" / "inner_max.rst"


def _python_blocks(text: str) -> list[str]:
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        if lines[i].strip() == ".. code-block:: python":
            i += 1
            body = []
            while i < len(lines) and (not lines[i].strip() or lines[i].startswith("   ")):
                body.append(lines[i][3:])
                i += 1
            blocks.append("\n".join(body).strip("\n"))
        else:
            i += 1
    return blocks


def test_the_inner_max_howto_runs(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("ROBUSTGAME_CACHE", str(tmp_path / "cache"))
    blocks = _python_blocks(PAGE.read_text())
    assert len(blocks) == 4
    exec(compile("\n\n".join(blocks), str(PAGE), "exec"), {"__name__": "__docs__"})
