"""``benchmarks/mpc.py --quick`` runs and writes its table (slow: it builds every controller)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "mpc.py"


@pytest.mark.slow
def test_quick_benchmark_writes_the_table(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("bench_mpc", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    out = tmp_path / "mpc.md"
    assert module.main(["--quick", "--sizes", "1", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| mpc_native | 1 |" in text and "fwd+bwd vs native" in text
    assert "a bound is active on" in text
