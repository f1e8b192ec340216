"""Shared test configuration and fixtures.

hypothesis runs derandomized, so every CI run tests the same examples. The lists of risk
measures and the small helpers below are shared by several test files (import them with
``from conftest import ...``; pytest puts this folder on the path).
"""

import contextlib
import fcntl
import io
import os
import signal
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import settings

from ssprisk import SSP, CVaR, EVaR, Expectation, MeanSemideviation, WorstCase
from ssprisk.cli import main
from ssprisk.model.examples import one_state_example, random_ssp
from ssprisk.rover.grid import paper_grid

settings.register_profile("ssprisk", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("ssprisk")

#: The measures the solver tests run on (every kind of envelope, two levels each).
RISKS = [Expectation(), CVaR(0.3), CVaR(0.7), EVaR(0.3), EVaR(0.7), MeanSemideviation(0.5), MeanSemideviation(1.0)]
RISK_IDS = [r.name for r in RISKS]

#: Every measure with its limiting parameters, for the risk-measure tests.
ALL_MEASURES = [
    Expectation(),
    CVaR(0.3),
    CVaR(0.7),
    CVaR(1.0),
    EVaR(0.3),
    EVaR(0.7),
    EVaR(1.0),
    WorstCase(),
    MeanSemideviation(0.0),
    MeanSemideviation(0.5),
    MeanSemideviation(1.0),
]


def rel_err(a, b) -> float:
    """max |a - b| relative to max(1, max |b|)."""
    return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))


@pytest.fixture
def one_state():
    """The one-state counterexample to Proposition 2 (cost 1, self-loop 0.5, goal 0.5)."""
    return one_state_example()


@pytest.fixture(scope="session")
def rover4x5():
    """The 4x5 rover grid of Table 1."""
    return paper_grid(4, 5)


def varied_widths(seed: int, available=None):
    """``ssprisk.model.examples.random_ssp(25, 3, 4)`` where one pair spreads over 16 successors, so the
    others are padded 4x and the SSP groups its pairs by atom width (``SSP.atom_buckets``)."""
    base = random_ssp(25, 3, 4, seed=seed)
    succ, prob = np.zeros((25, 3, 16), int), np.zeros((25, 3, 16))
    succ[:, :, :4], prob[:, :, :4] = base.succ, base.prob
    succ[0, 0], prob[0, 0] = np.arange(1, 17), 1 / 16
    return SSP(succ, prob, base.cost, base.goal, base.start, available=available)


def default_sigint():
    """``preexec_fn`` of a child that must see SIGINT: a suite started with SIGINT ignored (a
    background job of a script, ``(trap '' INT; ...)``) would pass SIG_IGN on to the child,
    and Python installs its KeyboardInterrupt handler only where SIGINT is not ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


#: The command line of the shared quick run.
QUICK = ["reproduce", "--quick", "--runs", "200"]


class QuickRun(NamedTuple):
    out: Path
    stdout: str


@pytest.fixture(scope="session")
def quick_run(tmp_path_factory) -> QuickRun:
    """One ``ssprisk reproduce --quick --runs 200`` for the whole test session, computed by the
    first worker that asks for it and read by the others (a file lock orders them). Read only:
    a test that changes the folder works on a copy."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # shared by this session's workers
    out, done = root / "quick_run", root / "quick_run.stdout"
    with open(root / "quick_run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                assert main([*QUICK, "--out", str(out)]) == 0
            done.write_text(buf.getvalue(), encoding="utf-8")
    return QuickRun(out, done.read_text(encoding="utf-8"))


@pytest.fixture
def close_figures():
    """Close every pyplot figure a test leaves open (the figure tests' modules use it; matplotlib
    itself is not imported here: most tests never load it)."""
    yield
    plt = sys.modules.get("matplotlib.pyplot")
    if plt is not None:
        plt.close("all")
