r"""The linear program over occupation measures of the proper policies, solved by HiGHS.

For a policy :math:`\pi` that ends with probability 1, its *occupation measure* :math:`x(s, a) =
E^\pi[\#\{t : s_t = s, a_t = a\}]` is finite and satisfies the flow equations on the transient
states :math:`X`,

.. math::
    \sum_a x(s, a) - \sum_{s', a'} T(s \mid s', a')\, x(s', a') = \mathbf 1\{s = s_0\},
    \qquad x \ge 0;

conversely every finite solution is the occupation measure of the stationary policy
:math:`\pi(a \mid s) \propto x(s, a)` (on the states it visits), and a finite :math:`x` sums to
an absorbed mass of 1: the policy is proper where it goes (Altman 1999, Thm. 8.1; a policy that
cycles forever has an infinite occupation, so schedulers that never finish, which Storm's
multi-objective queries admit on zero-cost cycles, are not candidates here). Expected totals of
additive costs are linear in :math:`x`: :math:`F = \sum \bar f\, x`, :math:`G_i = \sum \bar g_i\,
x`. So

.. math::  \min_x \bar f^\top x \quad\text{s.t. flow}, \quad \bar g_i^\top x \le d_i, \quad x \ge 0

is the constrained problem; a basic optimal solution randomizes at no more states than there are
active constraints. Only the pairs a proper policy can use enter (available, at a state with a
finite expected cost to the end, every successor too: :func:`ssprisk.static.grid.usable`).

HiGHS (through :func:`scipy.optimize.linprog`) solves it; its answer is not trusted: the policy
is evaluated exactly and the constraints' duals :math:`\mu` give a dual bound by weak duality
through a certified SSP solve (:func:`ssprisk.constrained.solve.finish`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ssprisk.api import solve
from ssprisk.constrained.bounds import least_value
from ssprisk.constrained.functionals import Functional, constraint_slack
from ssprisk.constrained.lagrangian import WeightedSolver
from ssprisk.constrained.result import Candidate
from ssprisk.errors import SolverError
from ssprisk.model.mdp import SSP
from ssprisk.model.policies import usable_policy
from ssprisk.static.grid import usable

__all__ = ["occupation_lp", "solve_lp", "joint_infeasibility", "Farkas"]

#: HiGHS's tolerances, tighter than its defaults (1e-7): the certificate asks for ``tol`` = 1e-8.
HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}

#: The states whose occupation is below this (relative to the largest) are treated as unvisited:
#: their action comes from the risk-neutral optimum, which changes no value from the start.
VISIT_RTOL = 1e-12


def occupation_lp(ssp: SSP, J_E: np.ndarray):
    """The flow equations of the module: ``(pairs, A_eq, b_eq)``, the usable pairs ``s * A + a``
    (shape (n,)), the matrix of shape (|X|, n) and the start's unit right-hand side."""
    S, A = ssp.n_states, ssp.n_actions
    use = usable(ssp, J_E) & ~ssp.is_goal[:, None]
    X = np.isfinite(J_E) & ~ssp.is_goal
    pairs = np.flatnonzero(use.ravel())
    xid = np.full(S, -1)
    xid[X] = np.arange(int(X.sum()))
    succ, prob = ssp.pair_rows(pairs)
    inside = (prob > 0) & X[succ]
    r, k = np.nonzero(inside)
    rows = np.concatenate([xid[pairs // A], xid[succ[r, k]]])
    cols = np.concatenate([np.arange(pairs.size), r])
    vals = np.concatenate([np.ones(pairs.size), -prob[r, k]])
    A_eq = sp.csc_array((vals, (rows, cols)), shape=(int(X.sum()), pairs.size))
    A_eq.sum_duplicates()
    b_eq = np.zeros(A_eq.shape[0])
    b_eq[xid[ssp.start]] = 1.0
    return pairs, A_eq, b_eq


def solve_lp(ssp: SSP, f: Functional, cons: list, tol: float):
    """The LP of the module by HiGHS, as a :class:`~ssprisk.constrained.solve.Candidate` (its dual
    bound certified by an SSP solve at the LP's multipliers)."""
    from scipy.optimize import linprog  # HiGHS: loads on first use

    sol_e = solve(ssp, "e", on_failure="return")
    pairs, A_eq, b_eq = occupation_lp(ssp, sol_e.J)
    S, A = ssp.n_states, ssp.n_actions
    G = np.stack([c.functional.cost.ravel()[pairs] for c in cons])
    d = np.array([c.bound for c in cons])
    c = f.cost.ravel()[pairs]
    res = linprog(c, A_ub=G, b_ub=d, A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs", options=HIGHS_OPTIONS)
    if res.status not in (0, 2):  # HiGHS gave up at the tight tolerances: its defaults, then our own verdict
        res = linprog(c, A_ub=G, b_ub=d, A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    if res.status != 0 or res.x is None:
        least = [least_value(ssp, c.functional.cost, sol_e.J, c.bound, tol)[:2] for c in cons]  # each alone
        if any(found > c.bound for (found, _), c in zip(least, cons, strict=True)):
            return Candidate(None, (np.inf,) * len(cons), np.inf, "lp", least=least, lp_status=res.message)
        if res.status == 2:  # each alone can be met: infeasible jointly, if a Farkas certificate proves it
            farkas = joint_infeasibility(ssp, cons, pairs, A_eq, b_eq, G, d, sol_e.J, tol)
            if farkas.proved:
                return Candidate(None, (np.inf,) * len(cons), np.inf, "lp", least=least, lp_status=res.message,
                                 farkas=farkas)  # fmt: skip
            raise SolverError(f"HiGHS calls the occupation LP infeasible, but no certificate proves it ({farkas}); "
                              "each constraint alone can be met, so the bounds may be met only at their limits: "
                              "loosen one by tol")  # fmt: skip
        raise SolverError(f"HiGHS did not solve the occupation LP ({res.message}); each constraint alone is "
                          f"feasible (least values {least}): try method='lagrangian' for one constraint")  # fmt: skip
    x = np.zeros(S * A)
    x[pairs] = np.maximum(res.x, 0.0)
    x = x.reshape(S, A)
    visits = x.sum(axis=1)
    pi = np.zeros((S, A))
    pi[np.arange(S), usable_policy(ssp, sol_e.policy)] = 1.0  # the states the LP does not visit
    seen = visits > VISIT_RTOL * max(float(visits.max()), 1.0)
    pi[seen] = x[seen] / visits[seen, None]
    pi[seen] = np.where(pi[seen] > VISIT_RTOL, pi[seen], 0.0)
    pi[seen] /= pi[seen].sum(axis=1, keepdims=True)
    mu = np.maximum(-np.asarray(res.ineqlin.marginals, dtype=float), 0.0)
    dual, solves = _dual_bound(ssp, f, cons, mu, tol)
    return Candidate(pi, mu, dual, "lp", solves=solves + 1, lp_status=res.message)


@dataclass(frozen=True)
class Farkas:
    r"""A certificate that no proper policy meets the bounds jointly: weights :math:`\lambda \ge 0`
    with :math:`\min_\pi \sum_i \lambda_i G_i(\pi) \ge` ``lower`` :math:`> \sum_i \lambda_i d_i`
    = ``rhs`` (a policy meeting every bound would have :math:`\sum_i \lambda_i G_i \le \sum_i
    \lambda_i d_i`); ``proved`` when ``lower`` exceeds ``rhs`` beyond the bounds' slack."""

    weights: tuple
    lower: float
    rhs: float
    proved: bool
    slack: float = 0.0
    phase_one: str = ""

    def __str__(self) -> str:
        if self.phase_one:
            return f"the phase-one LP gave no weights: HiGHS: {self.phase_one}"
        w = ", ".join(f"{x:.6g}" for x in self.weights)
        rel = ">" if self.proved else "is not certified above"
        bound = f"{self.rhs:.10g}" + (f" + slack {self.slack:.2g}" if self.slack else "")
        return f"with weights ({w}), the least weighted sum of any policy, {self.lower:.10g}, {rel} {bound}"


def joint_infeasibility(ssp: SSP, cons: list, pairs, A_eq, b_eq, G, d, J_E, tol: float) -> Farkas:
    r"""The weights of a :class:`Farkas` certificate, from the duals of the phase-one LP
    :math:`\min_{x, t \ge 0} \sum_i t_i` s.t. the flow equations and :math:`G x - t \le d`: its
    optimum is :math:`\min_x \lambda^\top (G x - d)` at its duals :math:`\lambda \in [0, 1]^m`
    (LP duality), positive when the bounds cannot be met jointly; the least weighted sum
    :math:`\min_\pi \lambda^\top G(\pi)` is then bounded from below by a certified SSP solve
    (:func:`ssprisk.constrained.bounds.least_value`), which does not trust HiGHS."""
    from scipy.optimize import linprog

    m, n = G.shape
    c = np.concatenate([np.zeros(n), np.ones(m)])
    A_ub = sp.hstack([sp.csr_array(G), -sp.eye_array(m)], format="csc")
    A_eq1 = sp.hstack([A_eq, sp.csc_array((A_eq.shape[0], m))], format="csc")
    res = linprog(c, A_ub=A_ub, b_ub=d, A_eq=A_eq1, b_eq=b_eq, bounds=(0, None), method="highs",
                  options=HIGHS_OPTIONS)  # fmt: skip
    if res.status != 0:
        return Farkas((np.nan,) * m, -np.inf, np.nan, False, phase_one=str(res.message))
    lam = np.clip(-np.asarray(res.ineqlin.marginals, dtype=float), 0.0, None)
    cost = sum(w * con.functional.cost for w, con in zip(lam, cons, strict=True))
    rhs = float(lam @ d)
    slack = sum(w * constraint_slack(con.functional.kind, con.bound, tol) for w, con in zip(lam, cons, strict=True))
    _, lower, _ = least_value(ssp, cost, J_E, rhs + slack, tol)
    return Farkas(tuple(float(w) for w in lam), float(lower), rhs, bool(lower > rhs + slack), float(slack))


def _dual_bound(ssp: SSP, f: Functional, cons: list, mu: np.ndarray, tol: float) -> tuple[float, int]:
    r""":math:`\min_\pi F + \sum_i \mu_i G_i - \sum_i \mu_i d_i` from a certified solve (weak duality)."""
    combined = Functional("lagrangian", "expectation", f.cost + sum(m * c.functional.cost for m, c in
                                                                    zip(mu, cons, strict=True)))  # fmt: skip
    ws = WeightedSolver(ssp, combined, combined, tol)
    point = ws.at(0.0)
    return point.lower - float(mu @ np.array([c.bound for c in cons])), ws.solves
