"""The certificate of every constrained answer: the policy evaluated exactly, the dual bound.

See :mod:`ssprisk.constrained.solve` for the argument; :func:`finish` turns a method's
:class:`~ssprisk.constrained.result.Candidate` into the :class:`ConstrainedSolution` (or the
errors ``on_failure="raise"`` asks for), in one place for the Lagrangian, the LP and the
budget-augmented models.
"""

from __future__ import annotations

import time

import numpy as np

from ssprisk.constrained.functionals import Constraint, Functional, constraint_slack, outcome_probability
from ssprisk.constrained.lagrangian import value_floor
from ssprisk.constrained.result import (
    Candidate,
    ConstrainedSettings,
    ConstrainedSolution,
    ConstrainedStats,
    ConstraintValue,
)
from ssprisk.errors import ConvergenceError, InfeasibleError
from ssprisk.model.mdp import SSP
from ssprisk.operators.additive import evaluate_linear
from ssprisk.status import INFEASIBLE, OPTIMAL, OPTIMAL_INACCURATE

__all__ = ["certify_policy", "finish", "slack_of"]


def slack_of(c: Constraint, tol: float) -> float:
    """How far a constraint may exceed its bound as evaluated
    (:func:`ssprisk.constrained.functionals.constraint_slack`)."""
    kind = c.functional.kind if c.functional is not None else "expectation"
    return constraint_slack(kind, c.bound, tol)


def certify_policy(ssp: SSP, pi: np.ndarray, f: Functional, cons, tol: float):
    """The exact objective and constraint values of ``pi`` from the start, with their certified
    errors: ``(F, F_error, [ConstraintValue], outcomes)``."""
    outs = [outcome_probability(ssp, name) for name in ssp.outcome_names]
    ev = evaluate_linear(ssp, pi, [f.cost, *(c.functional.cost for c in cons), *(o.cost for o in outs)])
    s0, k = ssp.start, len(cons)
    vals, errs = ev.values[:, s0], ev.bounds
    rows = [ConstraintValue(c.spec, c.bound, float(vals[1 + i]), float(errs[1 + i]),
                            bool(vals[1 + i] >= c.bound - slack_of(c, tol)),
                            holds=bool(vals[1 + i] + errs[1 + i] <= c.bound + slack_of(c, tol)))
            for i, c in enumerate(cons)]  # fmt: skip
    outcomes = {o.name[2:-1]: float(v) for o, v in zip(outs, vals[1 + k :], strict=True)}
    if not ev.proper[s0]:
        return np.inf, np.inf, rows, outcomes
    return float(vals[0]), float(errs[0]), rows, outcomes


def finish(ssp: SSP, measure, f: Functional, cons: list, cand: Candidate, s: ConstrainedSettings, t0: float,
           **extra) -> ConstrainedSolution:  # fmt: skip
    """The certified :class:`ConstrainedSolution` of a method's candidate (see the module)."""
    J = np.full(ssp.n_states, np.nan)
    labels = {"state_labels": ssp.state_labels, "action_labels": ssp.action_labels}
    stats = {"solves": cand.solves, "evaluations": cand.evaluations + 1, "vertices": cand.vertices,
             "lp_status": cand.lp_status, **extra.pop("stats", {})}  # fmt: skip
    if cand.policy is None:
        J[ssp.start] = np.inf  # no policy meets the bounds: the constrained minimum is +inf
        rows = tuple(ConstraintValue(c.spec, c.bound, np.nan, np.inf, False, float(found), float(lower), holds=False)
                     for c, (found, lower) in zip(cons, cand.least, strict=True))  # fmt: skip
        broken = [f"{r.spec} <= {r.bound:g}: the least any policy attains is {r.least:.6g}"
                  + (" (certified)" if r.least_lower > r.bound else f" (certified only >= {r.least_lower:.6g})")
                  for r in rows if r.least > r.bound]  # fmt: skip
        jointly = f"jointly ({cand.farkas}: certified)" if cand.farkas is not None else "jointly (the LP is infeasible)"
        msg = "no proper policy meets the constraints: " + ("; ".join(broken) or jointly)
        sol = ConstrainedSolution(J=J, policy=None, status=INFEASIBLE, risk=measure, message=msg,
                                  stats=ConstrainedStats(**stats), settings=s, wall_time=time.perf_counter() - t0,
                                  start=ssp.start, constraints=rows, method=cand.method, **labels, **extra)  # fmt: skip
        if s.on_failure == "raise":
            raise InfeasibleError(f"solve_constrained: {msg}", solution=sol)
        return sol
    F, F_err, rows, outcomes = certify_policy(ssp, cand.policy, f, cons, s.tol)
    J[ssp.start] = F
    floor = value_floor(ssp, f.cost)
    gap = (F + F_err - cand.dual_bound) / max(abs(F), floor) if np.isfinite(cand.dual_bound) else np.inf
    # a feasible policy costs at least the dual bound: one below it (beyond its error and tol) means
    # an inconsistency in the method, never an answer to certify
    consistent = np.isfinite(F) and (F + F_err) / max(abs(F), floor) >= cand.dual_bound / max(abs(F), floor) - s.tol
    gap = max(gap, 0.0)
    feasible = all(r.holds for r in rows)
    status = OPTIMAL if feasible and consistent and gap <= s.tol else OPTIMAL_INACCURATE
    randomized = tuple(int(x) for x in np.flatnonzero(np.count_nonzero(cand.policy > 0, axis=1) > 1))
    stats = ConstrainedStats(error_bound=float(gap), randomized_states=randomized, **stats)
    parts = [f"{r.spec} = {r.value:.10g} (bound {r.bound:g}{', active' if r.active else ''})" for r in rows]
    parts.insert(0, f"{measure.name} = {F:.12g}, within {gap:.1e} of the dual bound {cand.dual_bound:.12g}")
    msg = "; ".join(parts) + (f"; randomizes at state(s) {list(randomized)}" if randomized else "")
    if not feasible:
        msg += "; a constraint is violated beyond tol as evaluated"
    if not consistent:
        msg += "; the policy's value lies below the dual bound (an inconsistency: please report it)"
    sol = ConstrainedSolution(J=J, policy=cand.policy, status=status, risk=measure, message=msg, stats=stats,
                              settings=s, wall_time=time.perf_counter() - t0, start=ssp.start, constraints=tuple(rows),
                              dual_bound=float(cand.dual_bound), multipliers=cand.multipliers, outcomes=outcomes,
                              method=cand.method, **labels, **extra)  # fmt: skip
    if status != OPTIMAL and s.on_failure == "raise":
        raise ConvergenceError(f"solve_constrained: not certified to tol={s.tol:g}: {msg}", status=status,
                               solution=sol)  # fmt: skip
    return sol
