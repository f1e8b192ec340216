"""The documentation stays true: its names resolve, its code runs, and the site builds.

* Every dotted name ``ssprisk.…`` written in the README, the guides of ``docs/`` (prose and
  code) and the notebooks' markdown cells resolves: the longest importable module, then
  ``getattr`` for the rest (``ssprisk.paper.figures.fig_policies`` is a module attribute path).
* The Python blocks of the README and of the guides run, by extraction. The rule, visible to a
  reader in the block itself: a fenced block whose info string is ``python`` runs, unless its
  first line is a comment ``# not run: <why>``; blocks of other languages (``bash``) never run.
  The blocks of one file run in order in one namespace (a block may use the names defined by the
  earlier blocks of its file), in a temporary folder that holds Storm's example ``coin2-2.nm``
  (what the PRISM examples load), with ``stormpy`` required for the blocks that call Storm.
* The site builds with every warning an error, its index and a notebook page render, and its API
  reference documents every name of ``ssprisk.__all__``.
"""

import importlib
import json
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

import ssprisk

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
NB_DIR = ROOT / "notebooks"
TEXTS = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
NOTEBOOKS = sorted(NB_DIR.glob("*.ipynb"))

NAME = re.compile(r"(?<![\w.])ssprisk(?:\.[A-Za-z_]\w*)+")
NOT_RUN = "# not run:"
STORM_CALLS = ("from_prism", "from_storm")


# -- names -------------------------------------------------------------------------------------


def resolve(name: str) -> None:
    """Import the longest module prefix of ``name`` and ``getattr`` the rest; raise if it fails."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        module = ".".join(parts[:k])
        try:
            obj = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not (module == exc.name or module.startswith(exc.name + ".")):
                raise  # the module exists and an import inside it fails: a real error
            continue
        break
    for attr in parts[k:]:
        obj = getattr(obj, attr)


def written_names(path: Path) -> list[tuple[str, str]]:
    """The ``ssprisk.…`` names written in ``path``, each with where: ``file:line`` or ``notebook cell N``."""
    rel = path.relative_to(ROOT)
    if path.suffix == ".ipynb":
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
        texts = [(f"{rel} cell {i}", "".join(c["source"])) for i, c in enumerate(cells) if c["cell_type"] == "markdown"]
    else:
        texts = [(f"{rel}:{i + 1}", line) for i, line in enumerate(path.read_text(encoding="utf-8").splitlines())]
    return [(name, where) for where, text in texts for name in NAME.findall(text)]


def unresolved(path: Path) -> list[str]:
    bad = []
    for name, where in written_names(path):
        try:
            resolve(name)
        except (ImportError, AttributeError) as exc:
            bad.append(f"{where}: {name} ({type(exc).__name__}: {exc})")
    return bad


@pytest.mark.parametrize("path", TEXTS, ids=lambda p: p.name)
def test_every_name_in_the_readme_and_the_guides_resolves(path):
    bad = unresolved(path)
    assert not bad, "names that do not resolve:\n" + "\n".join(bad)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_every_name_in_the_notebooks_markdown_resolves(path):
    bad = unresolved(path)
    assert not bad, "names that do not resolve:\n" + "\n".join(bad)


def test_the_name_pattern_finds_module_attribute_paths():
    # a guard on the pattern itself, so that a typo in it cannot make the tests above vacuous
    text = "`ssprisk.paper.figures.fig_policies`, ssprisk.solve(ssp), ssprisk.rover. and pyssprisk.x"
    assert NAME.findall(text) == ["ssprisk.paper.figures.fig_policies", "ssprisk.solve", "ssprisk.rover"]
    assert sum(len(written_names(p)) for p in TEXTS) > 50
    with pytest.raises(AttributeError):
        resolve("ssprisk.rover.no_such_name")


# -- code blocks -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Block:
    """One fenced block: its language, its code, its line in the file and the section it is in."""

    lang: str
    code: str
    line: int
    section: str

    @property
    def runs(self) -> bool:
        return self.lang == "python" and not self.code.lstrip().startswith(NOT_RUN)


def code_blocks(text: str) -> list[Block]:
    """The fenced blocks of a Markdown text, each with the heading it stands under."""
    blocks, section, fence = [], "", None
    for i, line in enumerate(text.splitlines(), 1):
        if fence is None:
            if line.startswith("```"):
                fence = (line[3:].strip().split(" ")[0], i, [])
            elif m := re.match(r"#{1,6} (.+)", line):
                section = m.group(1).strip()
        elif line.rstrip() == "```":
            blocks.append(Block(fence[0], "\n".join(fence[2]) + "\n", fence[1], section))
            fence = None
        else:
            fence[2].append(line)
    return blocks


def run_blocks(path: Path, cwd: Path) -> list[tuple[Block, dict]]:
    """Run the runnable blocks of ``path`` in order in one namespace, in ``cwd``; each with a
    shallow copy of the namespace after it (what the README's checks below read)."""
    import os

    scope: dict = {"__name__": f"docs:{path.name}"}
    done = []
    here = os.getcwd()
    os.chdir(cwd)
    try:
        for block in code_blocks(path.read_text(encoding="utf-8")):
            if not block.runs:
                continue
            if any(call in block.code for call in STORM_CALLS):
                pytest.importorskip("stormpy", reason=f"{path.name}:{block.line} calls Storm")
            try:
                exec(compile(block.code, f"{path.name}:{block.line}", "exec"), scope)
            except Exception as exc:
                raise AssertionError(f"the block at {path.name}:{block.line} fails: {exc!r}") from exc
            done.append((block, dict(scope)))
    finally:
        os.chdir(here)
    return done


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A scratch folder holding the files the examples load (Storm's coin2-2.nm)."""
    path = tmp_path_factory.mktemp("docs-blocks")
    try:
        from stormpy.examples import files
    except ImportError:
        return path
    shutil.copy(files.prism_mdp_coin_2_2, path / "coin2-2.nm")
    return path


_RUNS: dict[Path, list] = {}
readme_group = pytest.mark.xdist_group("docs-readme")


def ran(path: Path, workdir: Path) -> list[tuple[Block, dict]]:
    if path not in _RUNS:
        _RUNS[path] = run_blocks(path, workdir)
    return _RUNS[path]


@readme_group
@pytest.mark.parametrize("path", TEXTS, ids=lambda p: p.name)
def test_the_python_blocks_of_the_readme_and_the_guides_run(path, workdir):
    blocks = code_blocks(path.read_text(encoding="utf-8"))
    skipped = [b for b in blocks if b.lang == "python" and not b.runs]
    for b in skipped:  # a block that does not run says why, on its first line
        reason = b.code.lstrip()[len(NOT_RUN) :].split("\n", 1)[0].strip()
        assert reason, f"{path.name}:{b.line}: '{NOT_RUN}' without a reason"
    assert len(ran(path, workdir)) == sum(b.runs for b in blocks)


def test_the_block_rule():
    text = "# h\n```python\nx = 1\n```\n\n## two\n```python\n# not run: a cluster\ny\n```\n```bash\n# 2. ls\n```\n"
    blocks = code_blocks(text)
    assert [(b.lang, b.runs, b.section, b.line) for b in blocks] == [
        ("python", True, "h", 2),
        ("python", False, "two", 7),
        ("bash", False, "two", 11),
    ]
    assert code_blocks(text + "```python\nz\n```\n")[-1].section == "two"  # a comment in a block is no heading


def readme_scope(section: str, k: int, workdir: Path) -> dict:
    """The namespace after the ``k``-th python block of the README's section ``section``."""
    runs = [scope for block, scope in ran(ROOT / "README.md", workdir) if block.section == section]
    return runs[k]


@readme_group
def test_readme_example_runs(workdir):
    # the README's "your own MDP" example, as written, with what its comments say
    scope = readme_scope("Your own MDP", 0, workdir)
    sol, ssp = scope["sol"], scope["ssp"]
    assert sol.value_at() == 3.5 and sol.policy.tolist() == [0, 0] and sol.status == "optimal"
    assert not ssprisk.robust_certificate(ssp, "cvar:0.5").finite
    dcp = ssprisk.solve_dcp(ssp, "cvar:0.7")
    assert dcp.status == "optimal" and abs(dcp.value_at() - 3.5) <= dcp.stats.error_bound * 3.5
    ssp = readme_scope("Your own MDP", 1, workdir)["ssp"]
    assert ssprisk.solve(ssp, "e").value_at() == 11
    assert ssprisk.solve(ssp, "cvar:0.7").value_at() == pytest.approx(12.5, rel=1e-12)


@readme_group
def test_readme_constrained_example_runs(workdir):
    # the README's failure section, as written, with what its comments say
    scope = readme_scope("Failure, and the cheapest policy that fails at most δ of the time", 0, workdir)
    sol, ssp = scope["sol"], scope["ssp"]
    assert sol.status == "optimal" and sol.value == pytest.approx(3.25, rel=1e-12)
    assert sol.policy[0] == pytest.approx([0.25, 0.75], abs=1e-12)
    out = ssprisk.outcome_probabilities(ssp, sol.policy).at_start
    assert out["goal"] == pytest.approx(0.95, abs=1e-12) and out["failure"] == pytest.approx(0.05, abs=1e-12)
    front = ssprisk.pareto(ssp).to_frame()
    assert front["P(failure)"].tolist() == pytest.approx([0.0, 0.2])
    assert front["e"].tolist() == pytest.approx([4.0, 1.0])


# -- the site ----------------------------------------------------------------------------------

SITE_BUILD_BUDGET_S = 120  # what the build may take on the suite's 2 cores before the test fails


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site, built from scratch into a temporary folder, every warning an error."""
    for module in ("sphinx", "myst_nb", "numpydoc", "pydata_sphinx_theme"):
        pytest.importorskip(module, reason='the docs extra: pip install -e ".[docs]"')
    out = tmp_path_factory.mktemp("site")
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-E", "-b", "html", "-d", str(out / "doctrees")]
    start = time.perf_counter()
    res = subprocess.run([*cmd, str(DOCS), str(out / "html")], capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    assert res.returncode == 0, res.stdout + res.stderr
    assert elapsed < SITE_BUILD_BUDGET_S, f"the site took {elapsed:.0f} s to build"
    return out / "html"


# one worker builds the site once, and one runs the README once
site_group = pytest.mark.xdist_group("docs-site")


def test_the_readme_says_how_to_build_the_site_and_ci_builds_it():
    readme = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    i = next(k for k, line in enumerate(readme) if line.startswith("# 3."))
    command = readme[i + 1].strip()
    assert command.startswith("python -m sphinx -W ") and command.endswith(" docs docs/_build/html")
    assert command in [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert "/docs/_build/" in (ROOT / ".gitignore").read_text().splitlines()


@site_group
def test_the_index_page_renders(site):
    html = (site / "index.html").read_text(encoding="utf-8")
    assert "<title>" in html and "ssprisk" in html
    for target in ("user_guide.html", "api.html", "notebooks/01_coherent_risk_measures.html"):
        assert f'href="{target}' in html, target


@site_group
def test_a_notebook_page_renders_from_its_stored_outputs(site):
    name = "05_table1_reproduction"
    html = (site / "notebooks" / f"{name}.html").read_text(encoding="utf-8")
    nb = json.loads((NB_DIR / f"{name}.ipynb").read_text(encoding="utf-8"))
    heading = "".join(nb["cells"][0]["source"]).splitlines()[0].lstrip("# ").strip()
    assert heading.split(" ", 1)[1] in html  # the first heading, after its number
    assert 'class="cell_output' in html  # stored outputs are shown
    assert "<img" in html  # and the figures among them
    assert "What we found" in html


@site_group
def test_the_api_reference_documents_every_public_name(site):
    pages = [site / "api.html", site / "subpackages.html", site / "status.html", *sorted((site / "api").glob("*.html"))]
    ids = set()
    for page in pages:
        ids |= set(re.findall(r'id="([^"]+)"', page.read_text(encoding="utf-8")))
    missing = [n for n in ssprisk.__all__ if f"ssprisk.{n}" not in ids and f"module-ssprisk.{n}" not in ids]
    assert not missing, missing
