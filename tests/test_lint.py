"""The code stays ruff-clean (lint and format)."""

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff is not installed")
@pytest.mark.parametrize("cmd", [["ruff", "check", "."], ["ruff", "format", "--check", "."]])
def test_ruff(cmd):
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    i = next(k for k, line in enumerate(readme) if line.startswith("# 2."))
    command = readme[i + 1].strip()
    assert "pytest" in command and "[test]" in command
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert command in ci


def test_readme_example_runs():
    # the README's "your own MDP" example, re-run
    import numpy as np

    import ssprisk

    P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    ssp = ssprisk.SSP.from_dense(P, cost=[[1.0], [0.0]], goal=1, start=0)
    sol = ssprisk.solve(ssp, ssprisk.CVaR(0.7))
    assert sol.value_at() == 3.5 and sol.policy.tolist() == [0, 0] and sol.converged
    assert not ssprisk.robust_certificate(ssp, ssprisk.CVaR(0.5)).finite
    assert abs(ssprisk.solve_dcp(ssp, ssprisk.CVaR(0.7)).value_at() - 3.5) < 1e-6
