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


def test_the_readme_is_short_and_points_to_the_docs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme.count("\n") <= 150
    for doc in ("user_guide", "paper", "modelling", "architecture"):
        assert f"docs/{doc}.md" in readme and (ROOT / "docs" / f"{doc}.md").exists(), doc


def readme_blocks(heading: str) -> list[str]:
    """The python blocks of the README's section ``heading``."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return [block.split("```", 1)[0] for block in section.split("```python\n")[1:]]


def test_readme_example_runs():
    # the README's "your own MDP" example, re-run as written, with what its comments say
    scope: dict = {}
    first, second = readme_blocks("Your own MDP")
    exec(first, scope)
    sol, ssprisk, ssp = scope["sol"], scope["ssprisk"], scope["ssp"]
    assert sol.value_at() == 3.5 and sol.policy.tolist() == [0, 0] and sol.status == "optimal"
    assert not ssprisk.robust_certificate(ssp, "cvar:0.5").finite
    dcp = ssprisk.solve_dcp(ssp, "cvar:0.7")
    assert dcp.status == "optimal" and abs(dcp.value_at() - 3.5) <= dcp.stats.error_bound * 3.5
    exec(second, scope)
    assert ssprisk.solve(scope["ssp"], "e").value_at() == 11 and ssprisk.solve(
        scope["ssp"], "cvar:0.7"
    ).value_at() == pytest.approx(12.5, rel=1e-12)
