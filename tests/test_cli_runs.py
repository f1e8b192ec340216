"""The CLI's runs as a user sees them: deterministic data files, a manifest, refusal to
overwrite a complete run, an interrupted rerun that keeps it, and one line (never a
traceback) with a documented exit code for every failure the CLI issue lists."""

import argparse
import hashlib
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas
import pytest

import ssprisk
from conftest import QUICK, default_sigint
from ssprisk.api import solve
from ssprisk.cli import build_parser, main, reproduce_tables
from ssprisk.montecarlo import simulate
from ssprisk.risk import CVaR
from ssprisk.rover import grid as rover_module
from ssprisk.rover.grid import RoverGrid
from ssprisk.runtime import progress as progress_module
from ssprisk.runtime.outputs import MANIFEST, read_manifest, verify_manifest

pytestmark = pytest.mark.xdist_group("two_runs")  # one worker runs the module's second run once

DATA_FILES = ("table1.csv", "table1.md", "sensitivity.csv", "claims.csv", "model_panel.csv", "static_vs_nested.csv",
              "pareto.csv", "safety_points.csv")  # fmt: skip


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, request):
    """Two independent quick runs into fresh folders: the session's shared run (read only) and one of
    this module's own, computed first, so that it runs while another worker computes the shared one.
    The second computes the data files only (``reproduce``'s tables, the step before its figures,
    which are no data files): their bytes are what must not depend on the run."""
    second = tmp_path_factory.mktemp("run1")
    args = build_parser().parse_args([*QUICK, "--out", str(second)])
    reproduce_tables(args, second, args.runs, {})
    return [request.getfixturevalue("quick_run").out, second]


def digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


def run(*argv, **kw):
    return subprocess.run([sys.executable, "-m", "ssprisk", *argv], capture_output=True, text=True, **kw)


def test_two_runs_give_byte_identical_data_files_and_the_timings_go_elsewhere(two_runs):
    a, b = two_runs
    for name in DATA_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    table = pandas.read_csv(a / "table1.csv")
    assert "time_s" not in table and {"J", "J_paper", "fr_exact", "time_paper_s"} <= set(table)
    assert " ms |" not in (a / "table1.md").read_text() and "timings.csv" in (a / "table1.md").read_text()
    times = pandas.read_csv(a / "timings.csv")
    assert list(times.columns[:3]) == ["grid", "risk", "time_s"] and len(times) == len(table)
    assert (times.time_s > 0).all() and (times[["grid", "risk"]] == table[["grid", "risk"]]).all().all()


def test_the_manifest_lists_every_output_with_its_checksum_versions_seeds_and_timings(two_runs):
    out = two_runs[0]
    doc = read_manifest(out)
    listed = set(doc["files"])
    assert listed == {p.name for p in out.iterdir()} - {MANIFEST}
    assert {"table1.csv", "timings.csv", "bounds.png", "bounds.pdf", "policies_10x20.png"} <= listed
    assert {"static_vs_nested.csv", "static_vs_nested.png", "static_vs_nested.pdf"} <= listed
    assert verify_manifest(out) == []
    assert doc["command"] == ["ssprisk", *QUICK, "--out", str(out)]
    assert doc["versions"]["ssprisk"] == ssprisk.__version__ and doc["versions"]["cvxpy"]
    assert doc["seeds"]["table1"] == 2021 and doc["seeds"]["maps"]["10x20"] >= 0
    assert set(doc["timings_s"]) == {"table1", "sensitivity", "model_panel", "static_vs_nested", "safety", "figures",
                                     "total"}  # fmt: skip
    assert {"pareto.csv", "safety_points.csv", "safety_frontier.png"} <= listed
    assert doc["timings_s"]["total"] >= doc["timings_s"]["table1"] > 0


def test_a_rerun_into_a_complete_run_is_refused_without_force(two_runs, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(two_runs[0], out)
    before = digests(out)
    rc = main([*QUICK, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "already holds a complete run" in err and "--force" in err and err.count("\n") == 1
    assert digests(out) == before


def test_an_interrupted_forced_rerun_leaves_the_previous_complete_run_intact(two_runs, tmp_path):
    """SIGINT part-way through ``reproduce --force`` over a complete run: exit 130, one line,
    the manifest still verifies (every previous file intact), no partial or staging file."""
    out = tmp_path / "run"
    shutil.copytree(two_runs[0], out)
    before = digests(out)
    proc = subprocess.Popen(
        [sys.executable, "-m", "ssprisk", *QUICK, "--force", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    time.sleep(5.0)  # past the imports (about 2 s), inside the computation (about 8 s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and err == "ssprisk: interrupted (no partial output file was left)\n"
    assert digests(out) == before and verify_manifest(out) == []


def test_figures_refuses_a_complete_run_and_force_replaces_it(tmp_path, monkeypatch, capsys):
    from ssprisk.paper import figures

    calls = []

    def fake_main(out, **kw):  # the figures themselves are tested elsewhere
        calls.append(kw)
        (out / "f.png").write_bytes(b"png %d" % len(calls))
        return [out / "f.png"]

    monkeypatch.setattr(figures, "main", fake_main)
    assert main(["figures", "--out", str(tmp_path)]) == 0
    assert main(["figures", "--out", str(tmp_path)]) == 2
    assert "already holds a complete run" in capsys.readouterr().err
    assert (tmp_path / "f.png").read_bytes() == b"png 1"
    assert main(["figures", "--out", str(tmp_path), "--force"]) == 0
    assert (tmp_path / "f.png").read_bytes() == b"png 2" and verify_manifest(tmp_path) == []
    assert calls[-1]["progress"] is None


@pytest.mark.parametrize(
    "argv,code,match",
    [
        (["reproduce", "--out", "{file}"], 2, "is a file, not a folder"),
        (["figures", "--out", "{file}"], 2, "is a file, not a folder"),
        (["reproduce", "--out", "/proc/forbidden/x"], 2, "cannot be created"),
        (["solve", "--grid", "4x5", "--plot", "/proc/forbidden/p.png"], 2, "cannot be created"),
        (["solve", "--grid", "100000x100000"], 2, "GB (estimated)"),
        (["solve", "--grid", "10000x10000"], 2, "use a smaller --grid"),
        (["reproduce", "--runs", "1000000000", "--out", "{dir}"], 2, "use fewer --runs"),
        (["solve", "--seed", "-1"], 2, "seed must be a non-negative integer"),
        (["solve", "--grid", "-2x3"], 2, "positive sides"),
        (["solve", "--grid", "10x10", "--risk", "cvar:0.05", "--slip", "0.3"], 1, None),
    ],
)
def test_every_failure_is_one_line_with_its_exit_code_and_no_traceback(argv, code, match, tmp_path):
    (tmp_path / "file").write_text("not a folder")
    argv = [a.format(file=tmp_path / "file", dir=tmp_path / "out") for a in argv]
    t0 = time.perf_counter()
    res = run(*argv, timeout=120)
    assert res.returncode == code and "Traceback" not in res.stderr + res.stdout
    if code == 2:
        assert res.stderr.startswith("ssprisk: error:") and res.stderr.count("\n") == 1 and match in res.stderr
        assert res.stdout == "" and time.perf_counter() - t0 < 60  # refused before any computation
    else:  # an ill-posed solve: says so, and prints no finite value as the answer
        assert "status ill_posed" in res.stdout and "INFINITE values" in res.stdout


def test_every_option_has_help_with_its_default_and_version_prints():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for action in p._actions:
            if isinstance(action, argparse._HelpAction) or not action.option_strings:
                assert not action.option_strings or action.help  # positionals: help, no default
                continue
            assert action.help and "default" in action.help, (name, action.dest)
    res = run("--version")
    assert res.returncode == 0 and res.stdout.strip() == f"ssprisk {ssprisk.__version__}"


def test_the_help_and_the_readme_give_the_same_time_for_quick():
    # How long --quick takes is measured (README: on two machines) and recorded in the
    # manifest, not asserted: a timed test fails on a slower machine (45 s for 200 runs on one).
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "under a minute" in _reproduce_help() and "--quick` takes under a minute" in readme


def _reproduce_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["reproduce"].format_help()


# ---------------------------------------------------------------------------- progress bars
def test_progress_true_draws_bars_on_stderr_and_false_or_a_pipe_draws_none(capsys, monkeypatch):
    grid = RoverGrid(4, 5, seed=1)
    # the 20-cell grid counts as large
    monkeypatch.setattr(progress_module, "ITERATION_MIN_STATES", 10)
    monkeypatch.setattr(rover_module, "ITERATION_MIN_STATES", 10)
    for method in ("newton", "pi", "vi"):
        solve(grid.ssp, CVaR(0.3), method=method, progress=True)
        err = capsys.readouterr().err
        assert "residual" in err and "iter" in err, method
    simulate(grid, [0] * 20, runs=50, seed=0, progress=True)
    assert "Monte Carlo" in capsys.readouterr().err
    RoverGrid(4, 5, seed=1, progress=True)
    assert "building the 4x5 grid" in capsys.readouterr().err
    solve(grid.ssp, CVaR(0.3), progress=False)
    simulate(grid, [0] * 20, runs=50, seed=0, progress=False)
    solve(grid.ssp, CVaR(0.3))  # None: stderr is not a terminal under pytest
    assert capsys.readouterr().err == ""


def test_progress_on_a_small_model_stays_quiet_and_a_bad_value_is_a_type_error(capsys):
    grid = RoverGrid(4, 5, seed=1)
    solve(grid.ssp, CVaR(0.3), progress=True)  # 20 states: below ITERATION_MIN_STATES
    assert capsys.readouterr().err == ""
    for bad in ("yes", 1):
        with pytest.raises(TypeError, match="progress must be None"):
            solve(grid.ssp, CVaR(0.3), progress=bad)
        with pytest.raises(TypeError, match="progress must be None"):
            simulate(grid, [0] * 20, runs=5, progress=bad)


def test_the_dcp_shows_dccp_iterations_and_restores_dccps_logger(capsys):
    import logging

    pytest.importorskip("dccp")  # its import sets its logger's level: compare with the level after it
    logger = logging.getLogger("dccp")
    level, handlers = logger.level, list(logger.handlers)
    sol = solve(RoverGrid(3, 3, seed=0).ssp, CVaR(0.7), method="dcp", progress=True)
    assert sol.converged and "DCCP" in capsys.readouterr().err
    assert logger.level == level and logger.handlers == handlers


def test_table_rows_show_a_bar(capsys):
    from ssprisk.paper.reproduction import table1

    table1(runs=20, paper_runs=10, include_dcp=False, sizes=((4, 5),), risks=(CVaR(0.3),), progress=True)
    assert "Table 1" in capsys.readouterr().err
