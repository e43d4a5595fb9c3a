"""Plugins: an override of a built-in is announced; a plugin calling sys.exit is skipped like any failure (issue 16)."""

from __future__ import annotations

import logging
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import pytest

from robustgame.errors import PluginLoadWarning
from robustgame.registry import Registry


def _plugins(tmp_path: Path, monkeypatch, modules: dict[str, str]) -> None:
    for name, body in modules.items():
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
        sys.modules.pop(name, None)
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [metadata.EntryPoint(name, name, "robustgame.plugins") for name in modules]
    monkeypatch.setattr("robustgame.registry.metadata.entry_points",
                        lambda group=None, **_: eps if group == "robustgame.plugins" else [])
    monkeypatch.delenv("ROBUSTGAME_NO_PLUGINS", raising=False)


def test_a_plugin_calling_sys_exit_on_import_is_skipped_with_a_warning(tmp_path, monkeypatch):
    _plugins(tmp_path, monkeypatch, {
        "rg_exits": "import sys\nsys.exit(3)\n",
        "rg_fine": """
            import robustgame.registry as r
            r.register("solver", "fine_solver")(dict)
        """,
    })
    fresh = Registry(load_builtins=False, load_plugins=True)
    monkeypatch.setattr("robustgame.registry.REGISTRY", fresh)
    with pytest.warns(PluginLoadWarning, match="'rg_exits'.*SystemExit: 3"):
        names = fresh.available("solver")  # no SystemExit escapes
    assert names == ["fine_solver"]  # the plugins after it still load
    assert fresh.failed_plugins["rg_exits"] == "SystemExit: 3"


def test_overriding_a_registered_name_logs_a_notice_naming_both(caplog):
    reg = Registry(load_builtins=False, load_plugins=False)

    def builtin():
        return "old"

    def replacement():
        return "new"

    reg.register("controller", "lq", source="robustgame.controllers.lq")(builtin)
    with caplog.at_level(logging.WARNING, logger="robustgame.registry"):
        reg.register("controller", "lq", override=True, source="my_plugin")(replacement)
    assert reg.make("controller", "lq") == "new"
    (rec,) = [r for r in caplog.records if r.name == "robustgame.registry"]
    assert "controller 'lq'" in rec.getMessage()
    assert "my_plugin" in rec.getMessage() and "robustgame.controllers.lq" in rec.getMessage()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="robustgame.registry"):
        reg.register("controller", "fresh_name", override=True)(builtin)  # nothing replaced: no notice
    assert not caplog.records
