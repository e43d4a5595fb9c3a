"""What a result was computed with: versions and the git commit (``results.json``'s ``environment``)."""

from __future__ import annotations

import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["environment_info", "PACKAGES"]

#: distributions whose versions are recorded (absent ones are recorded as ``None``)
PACKAGES: tuple[str, ...] = ("robustgame", "torch", "tensordict", "torchrl", "numpy", "scipy", "cvxpy",
                             "cvxpylayers", "diffcp", "qpsolvers", "piqp", "statsmodels", "highway-env", "pandas",
                             "matplotlib", "pyyaml")


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_commit(path: str | Path | None = None) -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the checkout holding ``path`` (default: this package),
    or ``None`` outside a git checkout (an installed wheel) or without git."""
    root = Path(path) if path is not None else Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    sha = _git(root, "rev-parse", "HEAD")
    if not sha:
        return None
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return {"commit": sha, "dirty": bool(status) if status is not None else None}


def environment_info() -> dict[str, Any]:
    """Versions of Python, the platform and :data:`PACKAGES`, torch's build, and the git commit.

    Returns plain JSON-able data, e.g. ``{"python": "3.11.9", "platform": ..., "packages":
    {"torch": "2.5.1", "cvxpy": None, ...}, "torch": {"cuda": None, "threads": 2}, "git": {...}}``.
    """
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "implementation": sys.implementation.name,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "packages": {name: _version(name) for name in PACKAGES},
        "git": git_commit(),
    }
    try:
        import torch

        info["torch"] = {"cuda": torch.version.cuda, "threads": torch.get_num_threads(),
                         "cuda_available": bool(torch.cuda.is_available())}
    except Exception:  # noqa: BLE001 - the environment entry must never fail a run
        info["torch"] = None
    return info
