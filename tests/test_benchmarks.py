"""The benchmarks' --quick modes run (speed itself is measured in benchmarks/, never in tests)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


BENCHMARKS = [
    "risk_kernels",
    "solvers",
    "paper_sizes",
    "monte_carlo",
    "scaling",
    "sweep",
    "storm",
    "certificate",
    "memory",
    "static",
    "compile",
    "constrained",
    "kernels_vs",
    "large_grids",
]


@pytest.mark.parametrize("name", BENCHMARKS)
def test_quick_mode_runs(name, tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", f"benchmarks.{name}", "--quick", "--out", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / f"{name}.csv").exists() and (tmp_path / f"{name}.md").exists()
