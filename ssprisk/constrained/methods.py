"""The methods for linear constraints: the Lagrangian of one (:mod:`~ssprisk.constrained.lagrangian`),
the LP of several (:mod:`~ssprisk.constrained.occupation`), as uncertified candidates.

Used by :func:`ssprisk.solve_constrained` on the model itself and by
:mod:`ssprisk.constrained.budget` on the model augmented with the budget left.
"""

from __future__ import annotations

import numpy as np

from ssprisk.constrained.functionals import Constraint, Functional
from ssprisk.constrained.lagrangian import WeightedSolver, dual_search, meets_bound, mix_at_breakpoint
from ssprisk.constrained.occupation import solve_lp
from ssprisk.constrained.result import Candidate, ConstrainedSettings
from ssprisk.errors import SolverError
from ssprisk.model.mdp import SSP

__all__ = ["solve_linear", "LP_MAX_PAIRS"]

#: ``method="auto"`` takes the LP for one active linear constraint on a model with at most this many
#: available pairs (``SSP.available.sum()``; HiGHS beats the Lagrangian's SSP solves there, whose cost
#: is their per-call overhead: FrozenLake 8x8, 258 pairs, 21 against 56 ms; rover 24x24 with a crash
#: outcome, 2,304 pairs, 75 against 86 ms; 32x32, 4,096 pairs, 196 against 129 ms; 100x100, 9.6
#: against 1.2 s), the Lagrangian above it. An inactive constraint is found first (one SSP solve, as
#: the Lagrangian does); if HiGHS fails on a small model, the Lagrangian answers.
LP_MAX_PAIRS = 2500


def solve_linear(ssp: SSP, f: Functional, cons: list, s: ConstrainedSettings) -> Candidate:
    """:math:`\\min F` subject to linear constraints, by the method ``s.method`` names (``"auto"``: the
    Lagrangian for one constraint on a model with more than :data:`LP_MAX_PAIRS` available pairs,
    the LP otherwise), uncertified (:func:`finish` certifies)."""
    if not cons:  # min F alone: one certified SSP solve
        ws = WeightedSolver(ssp, f, f, s.tol)
        point = ws.at(0.0)
        pi = _one_hot(ssp, point.policy)
        return Candidate(pi, (), point.lower, "unconstrained", solves=ws.solves)
    small = int(ssp.available.sum()) <= LP_MAX_PAIRS
    method = s.method if s.method != "auto" else ("lagrangian" if len(cons) == 1 and not small else "lp")
    cand, lp_error, ws, p0 = None, None, None, None
    if method == "lp" and s.method == "auto" and len(cons) == 1:  # a small model: the LP, else the Lagrangian
        ws = WeightedSolver(ssp, f, cons[0].functional, s.tol)
        p0 = ws.at(0.0)
        if meets_bound(ws, ws.vertex(p0).G, cons[0].bound):  # inactive: the risk-neutral optimum, as the Lagrangian
            return _unconstrained(ws, p0.policy, p0.lower, vertices=1)
        try:
            cand = solve_lp(ssp, f, cons, s.tol)
        except SolverError as exc:  # HiGHS failed: the Lagrangian from the same start; the LP is not tried again
            lp_error, method = exc, "lagrangian"
        else:
            cand.solves += ws.solves
            cand.evaluations += ws.evaluations
            return cand
    if method == "lagrangian":
        if len(cons) != 1:
            raise ValueError(f"method='lagrangian' takes one linear constraint, got {len(cons)}; use method='lp'")
        cand = _lagrangian(ssp, f, cons[0], s, ws=ws, start=p0)
        if cand is not None and cand.policy is None and s.method == "auto":
            (_, lower), con = cand.least[0], cons[0]
            if not lower > con.bound:  # infeasibility not proved: the LP decides
                cand = None
    if cand is None and lp_error is not None:  # neither method has an answer: HiGHS's failure says why
        raise lp_error
    if cand is None:  # the LP, asked for, or the fallback of a degenerate breakpoint or an unproved verdict
        cand = solve_lp(ssp, f, cons, s.tol)
    return cand


def _lagrangian(ssp: SSP, f: Functional, con: Constraint, s: ConstrainedSettings, *, ws=None,
                start=None) -> Candidate | None:  # fmt: skip
    """The Lagrangian's candidate (``ws`` and ``start``: the solver and its solve at multiplier 0, when
    already done)."""
    ws = WeightedSolver(ssp, f, con.functional, s.tol) if ws is None else ws
    search = dual_search(ws, con.bound, start)
    common = {"solves": ws.solves, "vertices": len(search.vertices)}
    if search.infeasible:
        return Candidate(None, (np.inf,), np.inf, "lagrangian", least=[(search.g_min, search.g_min_lower)],
                         evaluations=ws.evaluations, **common)  # fmt: skip
    if search.right is None:  # inactive: the risk-neutral optimum
        return _unconstrained(ws, search.left.policy, search.point.lower, vertices=len(search.vertices))
    mixed = mix_at_breakpoint(ws, search, con.bound)
    if mixed is None:
        return None
    pi, _, _ = mixed
    dual = search.point.lower - search.lam * con.bound
    return Candidate(pi, (search.lam,), dual, "lagrangian", evaluations=ws.evaluations, solves=ws.solves,
                     vertices=len(search.vertices))  # fmt: skip


def _unconstrained(ws: WeightedSolver, policy: np.ndarray, lower: float, *, vertices: int) -> Candidate:
    """The risk-neutral optimum as the answer of an inactive constraint (multiplier 0), with the work done."""
    return Candidate(_one_hot(ws.ssp, policy), (0.0,), lower, "unconstrained", solves=ws.solves,
                     evaluations=ws.evaluations, vertices=vertices)  # fmt: skip


def _one_hot(ssp: SSP, policy: np.ndarray) -> np.ndarray:
    pi = np.zeros((ssp.n_states, ssp.n_actions))
    pi[np.arange(ssp.n_states), policy] = 1.0
    return pi
