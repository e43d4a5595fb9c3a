"""Packaging: the wheel ships the configurations, the extras name what optional parts import,
and the core runs without them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import robustgame

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = Path(robustgame.__file__).resolve().parent


def test_top_level_configs_is_the_package_folder():
    # every documented `configs/NAME.yaml` path keeps working in a checkout
    assert (ROOT / "configs").is_symlink()
    assert (ROOT / "configs").resolve() == PACKAGE / "configs"
    assert sorted(p.name for p in (ROOT / "configs").glob("*.yaml")) == \
        sorted(p.name for p in (PACKAGE / "configs").glob("*.yaml"))


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the sources (so the checkout gets no build/ folder)."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(PACKAGE, src / "robustgame", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", str(src),
                    "-w", str(out)], check=True, capture_output=True, timeout=300)
    (whl,) = out.glob("robustgame-*.whl")
    return whl


def test_the_wheel_holds_every_shipped_config(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for p in (PACKAGE / "configs").glob("*.yaml"):
            assert f"robustgame/configs/{p.name}" in names
            assert z.read(f"robustgame/configs/{p.name}") == p.read_bytes()
        meta = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
        scripts = z.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    assert "robustgame = robustgame.cli:main" in scripts
    for extra in ("lanechange", "highd", "cvxpylayers", "tensorboard", "wandb", "mlflow"):
        assert f"Provides-Extra: {extra}" in meta
    assert "robustgame/py.typed" in names  # type checkers read the package's annotations
    assert "robustgame/__main__.py" in names


def test_python_dash_m_robustgame_runs_the_cli():
    out = subprocess.run([sys.executable, "-m", "robustgame", "list", "forecaster"], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": str(PACKAGE.parent)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("forecaster: ") and "mlp" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "robustgame", "show", str(ROOT / "no_such_run")], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(PACKAGE.parent)})
    assert bad.returncode == 2 and "error:" in bad.stderr  # the CLI's exit status, not a traceback


def test_the_unpacked_wheel_finds_its_configs_outside_a_checkout(wheel, tmp_path):
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    work = tmp_path / "elsewhere"
    work.mkdir()
    code = ("import robustgame, robustgame.cli as c; print(robustgame.__file__); "
            "raise SystemExit(c.main(['config', 'configs/arima_quick.yaml', 'game.iterations=4']))")
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    first, *rest = out.stdout.splitlines()
    assert Path(first).resolve().is_relative_to(site.resolve())  # the unpacked copy, not the checkout
    assert str(site.resolve() / "robustgame" / "configs" / "arima_quick.yaml") in rest[0]
    assert any(line.startswith("game.iterations=4 ") for line in rest)


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_extras_name_every_optional_module():
    from robustgame._optional import EXTRAS

    project = _pyproject()["project"]
    core = " ".join(project["dependencies"]).lower()
    extras = project["optional-dependencies"]
    dist = {"highway_env": "highway-env", "pandas": "pandas", "cvxpy": "cvxpy", "cvxpylayers": "cvxpylayers",
            "diffcp": "diffcp", "clarabel": "clarabel", "ray": "ray"}
    for module, extra in EXTRAS.items():
        assert any(d.startswith(dist[module]) for d in extras[extra]), (module, extra)
        assert any(d.startswith(dist[module]) for d in extras["dev"] + extras["sweep"]), module  # tests need it
        assert f'"{dist[module]}' not in core and not any(d.startswith(dist[module] + ">")
                                                          for d in project["dependencies"]), module
    assert any(d.startswith("torchrl") for d in project["dependencies"])


def test_a_missing_optional_module_names_its_extra(monkeypatch):
    from robustgame._optional import MissingDependencyError, require
    from robustgame.errors import RobustGameError

    monkeypatch.setitem(sys.modules, "highway_env", None)  # import highway_env now raises ImportError
    with pytest.raises(MissingDependencyError, match=r'robustgame\[lanechange\]') as e:
        require("highway_env", "the lane_change dataset")
    assert isinstance(e.value, ImportError) and isinstance(e.value, RobustGameError)
    assert "lane_change" in str(e.value)
    with pytest.raises(MissingDependencyError, match="pip install no_such_module_h6"):
        require("no_such_module_h6", "a test")


CORE_WITHOUT_EXTRAS = r"""
import sys
for m in ("cvxpy", "cvxpylayers", "diffcp", "clarabel", "highway_env"):
    sys.modules[m] = None  # as if not installed
import torch
from tensordict import TensorDict
from robustgame import make
from robustgame._optional import MissingDependencyError

ds = make("dataset", "arima", seed=0, n_train=8, n_test=4, n_ood=4, real_series=())
td = ds.split("test")
ctrl = make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=25,
            u_min=[-1.0], u_max=[1.0])
td["forecast"] = td["future"]
out = ctrl(td)
assert torch.isfinite(out["plan", "u"]).all()
for kind, name, kw, extra in (
        ("controller", "mpc_cvxpylayers", dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=5), "cvxpylayers"),
        ("dataset", "lane_change", dict(n_train=2, n_test=2, n_ood=2, cache=False, progress=False), "lanechange")):
    try:
        obj = make(kind, name, **kw)
        if kind == "dataset":
            obj.split("train")
    except MissingDependencyError as e:
        assert f"robustgame[{extra}]" in str(e), str(e)
    else:
        raise AssertionError(f"{name} worked without its extra")
print("ok")
"""


def test_the_core_runs_without_the_extras():
    out = subprocess.run([sys.executable, "-c", CORE_WITHOUT_EXTRAS], capture_output=True, text=True, timeout=180,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stdout + out.stderr


def test_environment_records_versions_and_the_commit():
    import json
    from importlib import metadata

    import torch

    from robustgame.runner.environment import environment_info

    env = json.loads(json.dumps(environment_info()))  # plain JSON data
    assert env["packages"]["torch"] == torch.__version__
    assert env["packages"]["robustgame"] == metadata.version("robustgame")
    assert env["packages"]["numpy"] == metadata.version("numpy")
    if (ROOT / ".git").exists():
        sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert env["git"]["commit"] == sha.strip()


def test_importing_the_command_line_entry_modules_runs_nothing(monkeypatch):
    """``python -m`` modules run the command line only as ``__main__``: the API docs import every
    module, and an import that parsed sphinx's arguments printed a usage error into the build."""
    import importlib
    import sys

    monkeypatch.setattr(sys, "argv", ["sphinx", "-b", "html"])
    for name in ("robustgame.__main__", "robustgame.cli.__main__"):
        monkeypatch.delitem(sys.modules, name, raising=False)
        importlib.import_module(name)  # a SystemExit (argparse's error) fails the test
