"""The code stays ruff-clean (lint and format)."""

import re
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
    assert "pytest" in command and re.search(r"\[test\b", command)
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert command in ci


def test_the_readme_is_short_and_points_to_the_docs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme.count("\n") <= 150
    for doc in ("user_guide", "paper", "modelling", "architecture"):
        assert f"docs/{doc}.md" in readme and (ROOT / "docs" / f"{doc}.md").exists(), doc


# The README's and the guides' code blocks run in tests/test_docs.py, with what their comments say.


def test_no_control_characters_in_the_package_source_or_its_docstrings():
    """No byte below 0x20 but the newline (nor DEL) in any .py under ssprisk/, and none in any
    docstring once Python has read it: a non-raw docstring turns ``\\tilde`` into a TAB and
    ``\\beta`` into a BACKSPACE, which renders as garbage."""
    import ast
    import re

    bad = re.compile(r"[\x00-\x09\x0b-\x1f\x7f]")
    found = []
    for path in sorted((ROOT / "ssprisk").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        found += [f"{path.relative_to(ROOT)}:{i + 1}" for i, line in enumerate(text.split("\n")) if bad.search(line)]
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Module | ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                doc = ast.get_docstring(node, clean=False)
                if doc and bad.search(doc):
                    found.append(f"{path.relative_to(ROOT)}: docstring of {getattr(node, 'name', 'the module')}")
    assert not found, found
