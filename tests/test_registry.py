"""The registry: decorator, make, available, errors, lazy entry-point plugins."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings
from importlib import metadata
from pathlib import Path

import pytest

import robustgame as rg
from robustgame.errors import ConfigError, DuplicateComponentError, PluginLoadWarning, UnknownComponentError
from robustgame.registry import Registry

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def reg() -> Registry:
    return Registry(load_builtins=False, load_plugins=False)


def test_decorator_registers_and_make_merges_defaults(reg: Registry) -> None:
    @reg.register("forecaster", "const", defaults={"value": 1.0, "scale": 2.0})
    class Const:
        def __init__(self, value: float, scale: float) -> None:
            self.value, self.scale = value, scale

    obj = reg.make("forecaster", "const", value=3.0)
    assert isinstance(obj, Const)
    assert (obj.value, obj.scale) == (3.0, 2.0)  # caller's value wins, default fills the rest
    assert reg.spec("forecaster", "const").factory is Const


def test_factory_functions_register_too(reg: Registry) -> None:
    reg.register("solver", "twice")(lambda x: 2 * x)
    assert reg.make("solver", "twice", x=21) == 42


def test_duplicate_name_is_an_error_unless_override(reg: Registry) -> None:
    reg.register("adversary", "a")(lambda: "first")
    with pytest.raises(DuplicateComponentError, match="already registered.*override=True"):
        reg.register("adversary", "a")(lambda: "second")
    assert reg.make("adversary", "a") == "first"
    reg.register("adversary", "a", override=True)(lambda: "second")
    assert reg.make("adversary", "a") == "second"


def test_unknown_name_suggests_close_ones_and_is_a_keyerror(reg: Registry) -> None:
    for name in ("mlp", "lstm", "transformer"):
        reg.register("forecaster", name)(dict)
    with pytest.raises(KeyError) as info:
        reg.make("forecaster", "mlpp")
    err = info.value
    assert isinstance(err, UnknownComponentError)
    msg = str(err)
    assert "Did you mean 'mlp'" in msg
    assert "lstm, mlp, transformer" in msg  # lists what is available, sorted
    assert "robustgame.available('forecaster')" in msg


def test_unknown_kind_suggests_the_kind(reg: Registry) -> None:
    with pytest.raises(UnknownComponentError, match="Did you mean 'forecaster'"):
        reg.available("forcaster")
    with pytest.raises(UnknownComponentError, match="unknown component kind"):
        reg.register("model", "x")


def test_unknown_argument_is_a_config_error_with_suggestion(reg: Registry) -> None:
    @reg.register("forecaster", "sized")
    def sized(hidden: int = 8, layers: int = 2) -> tuple[int, int]:
        return hidden, layers

    assert reg.make("forecaster", "sized", hidden=4) == (4, 2)
    with pytest.raises(ConfigError, match=r"'hiden' \(did you mean 'hidden'\?\).*Accepted: hidden, layers"):
        reg.make("forecaster", "sized", hiden=4)


def test_available_is_sorted_and_takes_wildcards(reg: Registry) -> None:
    for name in ("mpc_qp", "lq_tracking", "mpc_cvxpylayers"):
        reg.register("controller", name)(dict)
    assert reg.available("controller") == ["lq_tracking", "mpc_cvxpylayers", "mpc_qp"]
    assert reg.available("controller", "mpc_*") == ["mpc_cvxpylayers", "mpc_qp"]
    assert reg.available()["controller"] == ["lq_tracking", "mpc_cvxpylayers", "mpc_qp"]
    assert reg.available()["solver"] == []


# -- entry points ------------------------------------------------------------------------


def _write_module(root: Path, name: str, body: str) -> None:
    (root / f"{name}.py").write_text(textwrap.dedent(body))


@pytest.fixture
def fake_plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> list[metadata.EntryPoint]:
    """Three entry points: a module with decorators, a hook function, and a broken module."""
    _write_module(tmp_path, "rg_plugin_mod", """
        import robustgame.registry as r
        import rg_plugin_state
        rg_plugin_state.imported += 1
        r.register("forecaster", "from_module")(dict)
    """)
    _write_module(tmp_path, "rg_plugin_hook", """
        def register_all(registry):
            registry.register("solver", "from_hook")(dict)
    """)
    _write_module(tmp_path, "rg_plugin_broken", "raise ImportError('needs a missing library')\n")
    _write_module(tmp_path, "rg_plugin_state", "imported = 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for mod in ("rg_plugin_mod", "rg_plugin_hook", "rg_plugin_broken", "rg_plugin_state"):
        sys.modules.pop(mod, None)
    eps = [
        metadata.EntryPoint("mod", "rg_plugin_mod", "robustgame.plugins"),
        metadata.EntryPoint("hook", "rg_plugin_hook:register_all", "robustgame.plugins"),
        metadata.EntryPoint("broken", "rg_plugin_broken", "robustgame.plugins"),
    ]

    def entry_points(group: str | None = None, **_: object) -> list[metadata.EntryPoint]:
        return eps if group == "robustgame.plugins" else []

    monkeypatch.setattr("robustgame.registry.metadata.entry_points", entry_points)
    monkeypatch.delenv("ROBUSTGAME_NO_PLUGINS", raising=False)
    return eps


def test_entry_points_load_lazily_and_a_broken_plugin_only_warns(fake_plugins, monkeypatch) -> None:
    # module-level decorators in a plugin use the global registry: give it a fresh one
    fresh = Registry(load_builtins=False, load_plugins=True)
    monkeypatch.setattr("robustgame.registry.REGISTRY", fresh)
    assert "rg_plugin_mod" not in sys.modules  # nothing loaded before the first query
    with pytest.warns(PluginLoadWarning, match="'broken'.*needs a missing library"):
        names = fresh.available("forecaster")
    assert names == ["from_module"]
    assert fresh.available("solver") == ["from_hook"]
    assert "broken" in fresh.failed_plugins
    with pytest.raises(UnknownComponentError, match="failed to load: broken"):
        fresh.make("forecaster", "nope")
    import rg_plugin_state

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # loading happens once: no second warning
        fresh.available("forecaster")
    assert rg_plugin_state.imported == 1


def test_no_plugins_environment_variable(fake_plugins, monkeypatch) -> None:
    monkeypatch.setenv("ROBUSTGAME_NO_PLUGINS", "1")
    fresh = Registry(load_builtins=False, load_plugins=True)
    assert fresh.available("forecaster") == []
    assert "rg_plugin_mod" not in sys.modules


def test_builtins_are_registered_by_importing_their_packages() -> None:
    # each kind's package is imported lazily; controllers always include the closed form
    assert "lq_tracking" in rg.available("controller")
    assert "mlp" in rg.available("forecaster")


def test_example_plugin_installs_and_registers_gru(tmp_path: Path) -> None:
    """Install plugins/robustgame-example for real and make its forecaster by name."""
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(REPO / "plugins" / "robustgame-example")],
        check=True, capture_output=True, text=True,
    )
    script = textwrap.dedent("""
        import torch, robustgame as rg
        assert "gru" in rg.available("forecaster"), rg.available("forecaster")
        f = rg.make("forecaster", "gru", history_len=6, in_channels=2, horizon=4, out_channels=3, hidden=8)
        from tensordict import TensorDict
        td = TensorDict({"history": torch.randn(5, 6, 2)}, batch_size=[5])
        out = f(td)["forecast"]
        assert out.shape == (5, 4, 3), out.shape
        print("plugin-ok", rg.registry.spec("forecaster", "gru").source)
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), str(REPO)])}
    env.pop("ROBUSTGAME_NO_PLUGINS", None)
    res = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "plugin-ok robustgame_example" in res.stdout


def test_a_kind_is_loaded_when_first_asked_for_and_no_other():
    """Asking for a controller imports the controllers, not the datasets (their simulators are
    heavy) nor the forecasters: the registry loads one kind's package at a time."""
    import subprocess
    import sys

    code = ("import sys, robustgame as rg\n"
            "rg.make('controller', 'lq_tracking', A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], horizon=3)\n"
            "loaded = {m.split('.')[1] for m in sys.modules if m.startswith('robustgame.') and m.count('.') >= 1}\n"
            "print(sorted(loaded))\n"
            "assert 'datasets' not in loaded and 'forecasters' not in loaded, loaded\n"
            "assert 'lq_tracking' in rg.available('controller') and 'arima' in rg.available('dataset')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**__import__("os").environ, "ROBUSTGAME_NO_PLUGINS": "1"})
    assert out.returncode == 0, out.stderr
