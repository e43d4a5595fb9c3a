"""Atomic writes: an interrupted write leaves the old file and no temporary; files are readable."""

from __future__ import annotations

import json
import os
import stat

import pytest

from robustgame.atomic_io import atomic_path, atomic_write_json, atomic_write_text


def test_interrupted_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path) -> None:
    target = tmp_path / "results.json"
    atomic_write_json(target, {"a": 1})
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text('{"a": 2, "trunc')
            raise KeyboardInterrupt
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_new_files_get_umask_permissions_not_owner_only(tmp_path) -> None:
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "table.md", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "table.md").stat().st_mode) == 0o644


def test_json_refuses_nan(tmp_path) -> None:
    with pytest.raises(ValueError):
        atomic_write_json(tmp_path / "r.json", {"x": float("nan")})
    assert not list(tmp_path.iterdir())
