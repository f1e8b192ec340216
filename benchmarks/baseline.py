"""The naive baseline of issue #8: semismooth Newton from J = 0 with a fresh sparse LU per step.

This is what one writes first, with the library's public pieces only: at each step the
greedy policy and the worst-case kernel of the current J, then ``scipy.sparse.linalg.spsolve``
(SuperLU) of :math:`(I - Q) J = c`. A singular or non-finite step (J = 0 makes every
CVaR/EVaR kernel improper on rover grids) is replaced by one value-iteration step. No
shortest-path start, no AMG, no inexact solves, no screening or warm starts: the ratios
in RESULTS.md measure those.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse.linalg as spla

import ssprisk
from ssprisk.operators.linalg import restricted_system


def naive_newton(ssp: ssprisk.SSP, risk: ssprisk.RiskMeasure, *, tol: float = 1e-10, max_iter: int = 2000) -> dict:
    """Run the baseline; returns seconds, steps, LU solves, the residual, J(s0) and convergence."""
    t0 = time.perf_counter()
    S = ssp.n_states
    rows = np.arange(S)
    unknown = ~ssp.is_goal
    J = np.zeros(S)
    lu = 0
    res = np.inf
    steps = 0
    for steps in range(1, max_iter + 1):  # noqa: B007 (reported below)
        TJ, pol = ssprisk.operators.bellman_operator(ssp, risk, J)
        res = float(np.abs(TJ - J)[unknown].max() / max(1.0, np.abs(TJ).max()))
        if res <= tol:
            break
        succ, prob = ssp.succ[rows, pol], ssp.prob[rows, pol]
        q = risk.worst_case(J[succ], prob)
        idx, A = restricted_system(succ, q, unknown)
        lu += 1
        with warnings.catch_warnings():
            warnings.simplefilter("error", spla.MatrixRankWarning)
            try:
                x = spla.spsolve(A.tocsc(), ssp.cost[idx, pol[idx]])
            except (spla.MatrixRankWarning, RuntimeError):
                x = None
        if x is None or not np.all(np.isfinite(x)) or np.any(x < -1e-9):
            J = TJ  # singular or meaningless step: one value-iteration step instead
            continue
        J = np.zeros(S)
        J[idx] = x
    return {
        "seconds": time.perf_counter() - t0,
        "steps": steps,
        "lu_solves": lu,
        "residual": res,
        "J(s0)": float(J[ssp.start]),
        "converged": res <= tol,
    }
