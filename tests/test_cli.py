"""Tests of the command line (cli.py): happy paths and error paths."""

import signal
import subprocess
import sys
import time

import pytest

from conftest import default_sigint
from ssprisk import cli
from ssprisk.api import solve
from ssprisk.cli import main
from ssprisk.risk import EVaR
from ssprisk.rover.grid import RoverGrid


def test_solve_happy_path(capsys, tmp_path):
    rc = main(["solve", "--grid", "4x5", "--risk", "cvar:0.3", "--plot", str(tmp_path / "p.png")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "J*(s0) = 16.54" in out and "converged: True" in out and "G" in out
    assert (tmp_path / "p.png").exists() and (tmp_path / "p.pdf").exists()


@pytest.mark.parametrize("method", ["vi", "newton", "dcp"])
def test_solve_methods_agree(capsys, method):
    assert main(["solve", "--grid", "4x5", "--risk", "e", "--method", method]) == 0
    assert "J*(s0) = 8.74949" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,match",
    [
        (["solve", "--risk", "cvar:1.5"], "eps must lie in"),
        (["solve", "--grid", "0x3"], "positive sides"),
        (["solve", "--grid", "ten"], "must look like"),
        (["solve", "--method", "magic"], "invalid choice"),
        (["solve", "--slip", "1.2"], "slip must lie"),
        (["reproduce", "--runs", "-3"], "positive integer"),
        (["solve", "--seed", "-1"], "seed must be a non-negative integer"),
        (["solve", "--grid", "-2x3"], "positive sides"),
        (["solve", "--obstacle-mode", "lava"], "invalid choice"),
        (["solve", "--obstacle-mode", "crash", "--collision-cost", "-1"], "finite number >= 0"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_arguments_one_line_and_exit_2(argv, match, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1 and "Traceback" not in err


def test_demo(capsys):
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "Proposition 2 bound: 2" in out and "3.5" in out and "inf" in out


@pytest.mark.xdist_group("two_runs")  # on the worker that computes the shared quick run: no wait
def test_reproduce_quick_writes_outputs(quick_run):
    tmp_path = quick_run.out
    for name in ("table1.csv", "table1.md", "claims.csv", "sensitivity.csv", "model_panel.csv", "policies_10x10.png",
                 "bounds.pdf", "model_panel.png", "headroom.png"):  # fmt: skip
        assert (tmp_path / name).exists(), name
    md = (tmp_path / "table1.md").read_text()
    assert "J*(s0) paper" in md and "13.25" in md
    assert "wrote" in quick_run.stdout


def test_console_script_module_entry():
    res = subprocess.run([sys.executable, "-m", "ssprisk", "solve", "--grid", "0x3"], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("ssprisk: error:")


@pytest.mark.parametrize(
    "argv,match",
    [
        (["reproduce", "--out", "{file}"], "is a file, not a folder"),
        (["figures", "--out", "{file}"], "is a file, not a folder"),
        (["reproduce", "--out", "/proc/forbidden/x"], "cannot be created"),
        (["solve", "--grid", "4x5", "--plot", "/proc/forbidden/p.png"], "cannot be created"),
    ],
)
def test_output_paths_are_checked_before_any_computation(argv, match, tmp_path, capsys, monkeypatch):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    monkeypatch.setattr(cli, "table1", None)  # reproduce would fail loudly had it started computing
    monkeypatch.setattr("ssprisk.cli._solve.solve", None)
    assert main([a.format(file=afile) for a in argv]) == 2
    out, err = capsys.readouterr()
    assert match in err and err.count("\n") == 1 and "Traceback" not in err and out == ""
    assert afile.read_text() == "keep me"


def test_an_ill_posed_solve_exits_1_and_says_why(capsys):
    assert main(["solve", "--grid", "10x10", "--risk", "cvar:0.05", "--slip", "0.3"]) == 1
    out = capsys.readouterr().out
    assert "J*(s0) = inf (status ill_posed" in out and "INFINITE values" in out
    grid = out.split("robust certificate:")[1].splitlines()[1:11]
    assert "[∞]" in grid[-1] and "→" not in "".join(grid[1:]) and "∞ an infinite value" in out


def test_an_unconverged_solve_exits_1_and_prints_no_value_as_the_answer(capsys, monkeypatch):
    monkeypatch.setattr("ssprisk.cli._solve.solve", lambda ssp, risk, **kw: solve(ssp, risk, max_iter=3, **kw))
    assert main(["solve", "--grid", "4x5", "--risk", "e", "--method", "vi"]) == 1
    out = capsys.readouterr().out
    assert "NOT SOLVED (status max_iter)" in out and "J*(s0) = " not in out


def test_ctrl_c_during_reproduce_is_one_line_exit_130_and_leaves_no_partial_file(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "ssprisk", "reproduce", "--quick", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    time.sleep(6.0)  # past the imports, inside the computation (a quick run takes 20-50 s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and err == "ssprisk: interrupted (no partial output file was left)\n"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--obstacle-mode", "crash"], "--collision-cost goes with"),
        (["--collision-cost", "5"], "--collision-cost goes with"),
        (["--obstacle-mode", "wall", "--collision-cost", "0"], "collision_cost > 0"),
    ],
)
def test_obstacle_modes_need_a_collision_cost_and_only_they(argv, match, capsys):
    rc = main(["solve", "--grid", "4x5", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and match in err


def test_solve_under_another_model_is_the_librarys_solve(capsys):
    rc = main(["solve", "--grid", "10x10", "--risk", "evar:0.3", "--obstacle-mode", "crash", "--collision-cost", "100"])
    out = capsys.readouterr().out
    grid = RoverGrid(10, 10, seed=2021, n_uncertain=4, obstacle_mode="crash", collision_cost=100.0)
    J = solve(grid.ssp, EVaR(0.3)).value_at()
    assert rc == 0 and "crash obstacles (C=100)" in out and f"J*(s0) = {J:.10g}" in out
    assert 100 < J < 200  # a crash costs 100; the risk-averse policy crashes soon (notebook 07)


def test_running_out_of_memory_midway_is_one_line_and_exit_1(capsys, monkeypatch):
    """A request under the estimate that still runs out (numpy's _ArrayMemoryError is a MemoryError)."""

    def oom(*args, **kwargs):
        raise MemoryError("Unable to allocate 67.1 GiB for an array")

    monkeypatch.setattr("ssprisk.cli._solve.solve", oom)
    assert main(["solve", "--grid", "30x30"]) == 1
    err = capsys.readouterr().err
    assert err == "ssprisk: error: out of memory; try a smaller --grid or fewer --runs\n"
