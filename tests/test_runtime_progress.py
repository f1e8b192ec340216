"""Progress of long solves without a terminal: INFO lines on the "ssprisk" logger (ssprisk.runtime.progress)."""

import logging

from ssprisk import CVaR, solve
from ssprisk.rover.grid import RoverGrid
from ssprisk.runtime import progress as progress_module


def _lines(caplog):
    return [r.getMessage() for r in caplog.records if r.name == "ssprisk"]


def test_a_large_solve_without_a_terminal_logs_its_iterations_and_nothing_on_stderr(caplog, capsys, monkeypatch):
    grid = RoverGrid(4, 5, seed=1)
    monkeypatch.setattr(progress_module, "ITERATION_MIN_STATES", 10)  # the 20-cell grid counts as large
    monkeypatch.setattr(progress_module, "LOG_INTERVAL", 0.0)  # a line at every iteration
    with caplog.at_level(logging.INFO, logger="ssprisk"):
        for method in ("newton", "pi", "vi"):
            caplog.clear()
            sol = solve(grid.ssp, CVaR(0.3), method=method)  # progress=None; stderr is captured, no terminal
            lines = _lines(caplog)
            steps = [line for line in lines if ": iteration " in line]
            assert steps and all("residual" in line for line in steps), method
            assert [int(line.split("iteration ")[1].split(",")[0]) for line in steps] == list(range(1, len(steps) + 1))
            assert len(steps) >= sol.n_iter
            name = steps[0].split(": iteration ")[0]  # the solver's name, e.g. "policy iteration"
            assert all(line.startswith(f"{name}: ") for line in lines), method
            assert lines[-1].startswith(f"{name}: done, {len(steps)} iterations in "), method
    assert capsys.readouterr().err == ""  # no bar drawn


def test_progress_false_small_models_and_short_solves_log_nothing(caplog, monkeypatch):
    grid = RoverGrid(4, 5, seed=1)
    with caplog.at_level(logging.INFO, logger="ssprisk"):
        solve(grid.ssp, CVaR(0.3))  # 20 states, below ITERATION_MIN_STATES
        monkeypatch.setattr(progress_module, "ITERATION_MIN_STATES", 10)
        solve(grid.ssp, CVaR(0.3))  # large, but done well within LOG_INTERVAL
        monkeypatch.setattr(progress_module, "LOG_INTERVAL", 0.0)
        solve(grid.ssp, CVaR(0.3), progress=False)
    assert _lines(caplog) == []


def test_the_command_line_shows_the_progress_lines_in_a_batch_log(capsys, monkeypatch):
    """``ssprisk solve`` with stderr not a terminal (captured here, as in a batch job's log)
    writes the solver's progress lines to stderr, timestamped."""
    from ssprisk.cli import main

    monkeypatch.setattr(progress_module, "ITERATION_MIN_STATES", 10)
    monkeypatch.setattr(progress_module, "LOG_INTERVAL", 0.0)
    assert main(["solve", "--grid", "4x5", "--risk", "cvar:0.3"]) == 0
    err = capsys.readouterr().err.splitlines()
    steps = [line for line in err if ": iteration " in line]
    assert steps and all(" ssprisk: " in line and "residual" in line for line in steps)
    logger = logging.getLogger("ssprisk")  # the command took its handler back
    assert not logger.handlers and logger.level == logging.NOTSET
