"""The notebooks stay thin: ordered, no functions or classes, only library calls, no walls of output.

Their outputs are checked by nbval (strict) in the same pytest run.
"""

import ast
import json
from pathlib import Path

import pytest

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
EXPECTED = [
    "01_coherent_risk_measures",
    "02_well_posedness",
    "03_bellman_convergence",
    "04_dcp",
    "05_table1_reproduction",
    "06_your_own_model",
    "07_what_the_missing_figures_decide",
    "08_static_vs_nested",
    "09_trading_cost_for_safety",
]


def test_ordered_notebooks_exist():
    assert sorted(p.stem for p in NB_DIR.glob("*.ipynb")) == EXPECTED


@pytest.mark.parametrize("name", EXPECTED)
def test_no_def_or_class_and_a_findings_cell(name):
    nb = json.loads((NB_DIR / f"{name}.ipynb").read_text(encoding="utf-8"))
    cells = nb["cells"]
    assert cells[0]["cell_type"] == "markdown" and "Paper" in "".join(cells[0]["source"])
    assert "What we found" in "".join(cells[-1]["source"])
    for cell in cells:
        if cell["cell_type"] != "code":
            continue
        src = "".join(cell["source"])
        code = "\n".join(line for line in src.splitlines() if not line.lstrip().startswith("%"))
        tree = ast.parse(code)
        for node in ast.walk(tree):
            assert not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda), src
        assert "np.random.seed" not in src
        # every cell was executed and stored in order (nbval compares these outputs)
        assert cell["execution_count"] is not None


#: The most lines a reader scrolls through in one cell's output: summaries and plots, not walls of numbers.
MAX_OUTPUT_LINES = 40


def output_lines(output: dict) -> int:
    """The lines one stored output shows: stream text, a traceback, ``text/plain`` or ``text/markdown``
    (a table's rows when it is shown as HTML); 0 for a figure (an output with an image)."""
    if output["output_type"] == "stream":
        return len("".join(output["text"]).splitlines())
    if output["output_type"] == "error":
        return len(output["traceback"])
    data = output.get("data", {})
    if any(kind.startswith("image/") for kind in data):
        return 0
    text = max(len("".join(data.get(kind, "")).splitlines()) for kind in ("text/plain", "text/markdown"))
    return max(text, "".join(data.get("text/html", "")).count("<tr"))


def test_output_lines_counts_what_a_reader_sees():
    table = {"output_type": "execute_result", "data": {"text/plain": "a\nb", "text/html": "<tr></tr>" * 5}}
    figure = {"output_type": "display_data", "data": {"image/png": "...", "text/plain": "<Figure size 640x480>"}}
    markdown = {"output_type": "display_data", "data": {"text/markdown": "|a|\n|-|\n|1|", "text/plain": "<Markdown>"}}
    stream = {"output_type": "stream", "text": ["x\n", "y\n"]}
    assert [output_lines(o) for o in (table, figure, markdown, stream)] == [5, 0, 3, 2]


@pytest.mark.parametrize("name", EXPECTED)
def test_no_output_cell_is_a_wall_of_text(name):
    nb = json.loads((NB_DIR / f"{name}.ipynb").read_text(encoding="utf-8"))
    long = {}
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            n = sum(output_lines(o) for o in cell.get("outputs", []))
            if n > MAX_OUTPUT_LINES:
                long[f"cell {i}"] = n
    assert not long, f"outputs over {MAX_OUTPUT_LINES} lines (summarize or plot them): {long}"
