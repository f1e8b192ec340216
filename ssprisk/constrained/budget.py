r"""VaR and CVaR of the total cost in constrained planning, exact on the model augmented with the budget left.

With every step cost on a grid (integer units of :math:`1/\kappa`, :mod:`ssprisk.static.grid`),
a budget of :math:`t` units makes the total cost's tail linear (Bäuerle & Ott 2011; Křetínský &
Meggendorfer 2018 for CVaR constraints). The *augmented model* has the states :math:`(s, l)`,
:math:`l = 0, \dots, T` units left, and a *spent* layer :math:`(s, \bot)`: a step of :math:`c`
units from :math:`(s, l)` goes to :math:`(s', l - c)` while :math:`l - c \ge 0`, else to
:math:`(s', \bot)` paying the *excess* :math:`(c - l)/\kappa`; from :math:`(s, \bot)` every cost is
excess. Started at :math:`(s_0, t)`, a policy's expected excess is :math:`E[(C - t/\kappa)^+]`
and its probability of entering the spent layer is :math:`P(C > t/\kappa)`, both expected totals
of additive costs, hence linear in its occupation measure; so are :math:`E[C]` and the outcome
probabilities, lifted to the copies of each state. Therefore:

* :math:`\mathrm{VaR}_\varepsilon(C) \le b \iff P(C > b) \le \varepsilon`: one linear constraint
  from :math:`(s_0, \lfloor b\kappa \rfloor)`;
* :math:`\mathrm{CVaR}_\varepsilon(C) \le D \iff \exists t:\ t/\kappa + E[(C - t/\kappa)^+]/
  \varepsilon \le D` (Rockafellar–Uryasev), and on the grid the minimizing threshold of any
  policy, randomized or not, is a grid point (the cost takes grid values, so the objective is
  piecewise linear between them): the constrained optimum is the least, over
  :math:`t = 0, \dots, \lfloor D\kappa \rfloor`, of the problems with the linear constraint
  :math:`E[(C - t/\kappa)^+] \le \varepsilon (D - t/\kappa)` from :math:`(s_0, t)`;
* the objective :math:`\min \mathrm{CVaR}_\varepsilon(C)` subject to linear constraints is
  :math:`\min_t t/\kappa + \mathrm{OPT}_t/\varepsilon`, :math:`\mathrm{OPT}_t` the least expected
  excess from :math:`(s_0, t)`; the thresholds run from 0 while :math:`t/\kappa` stays below the
  best value found (each term is at least :math:`t/\kappa`), up to :math:`E^*/\varepsilon` with
  :math:`E^*` the constrained minimum of the expectation (:math:`\mathrm{CVaR}_\varepsilon(C) \le
  E[C]/\varepsilon` for :math:`C \ge 0`).

Each problem is solved and certified like the linear ones (:func:`ssprisk.constrained.certify.
finish`, on the augmented model); the dual bound of the whole is the least of the thresholds' dual
bounds. The optimal policy acts on (state, budget left): a :class:`~ssprisk.StaticPolicy` whose
randomized (level, state) pairs are listed in ``mixing``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ssprisk.api import solve
from ssprisk.constrained.certify import certify_policy, finish, slack_of
from ssprisk.constrained.functionals import Constraint, Functional, expected_cost
from ssprisk.constrained.lagrangian import WeightedSolver, value_floor
from ssprisk.constrained.methods import solve_linear
from ssprisk.constrained.result import ConstrainedSolution, ConstrainedStats, ConstraintValue
from ssprisk.errors import ConvergenceError, InfeasibleError
from ssprisk.model.mdp import SSP
from ssprisk.risk import CVaR, Expectation, VaR
from ssprisk.static.distribution import StaticPolicy
from ssprisk.static.evaluate import evaluate_static
from ssprisk.static.grid import MAX_BUDGET_BYTES, choose_scale, cost_floor, grid_units, step_costs
from ssprisk.static.solve import solve_static
from ssprisk.status import ILL_POSED, INFEASIBLE, OPTIMAL, OPTIMAL_INACCURATE

__all__ = ["BudgetModel", "augment", "budget_scale", "solve_on_budget", "budget_policy", "infeasible_answer"]


@dataclass(frozen=True)
class BudgetModel:
    r"""The model augmented with the budget left (see the module docstring).

    Attributes
    ----------
    ssp : SSP
        States ``level * S + s`` for levels ``0 .. T`` (units left) and ``(T + 1) * S + s`` for the
        spent layer; the terminal copies of each outcome are the outcome's states.
    levels : int
        ``T + 1``.
    scale : float
        :math:`\kappa`: a cost of ``c`` is ``c * scale`` units.
    n_states : int
        ``S`` of the original model.
    excess, over : ndarray of shape (n_aug, A)
        The expected excess (cost units) and the probability of going over the budget of each
        augmented pair's step.
    """

    ssp: SSP
    levels: int
    scale: float
    n_states: int
    excess: np.ndarray
    over: np.ndarray

    def state(self, s: int, level: int | None) -> int:
        """The augmented index of ``s`` with ``level`` units left (None: spent)."""
        return (self.levels if level is None else level) * self.n_states + int(s)

    def lift(self, cost: np.ndarray) -> np.ndarray:
        """A cost of shape (S, A) on every copy of its state, shape (n_aug, A)."""
        return np.tile(np.asarray(cost, dtype=float), (self.levels + 1, 1))


def budget_scale(ssp: SSP, cost_scale, J_E: np.ndarray, eps: float, max_bytes: int, max_levels: int,
                 spec: str) -> float:  # fmt: skip
    """The grid of the augmented model: ``cost_scale``, or the one :func:`ssprisk.static.grid.choose_scale`
    finds (integer costs, fractions); costs off any grid are a ValueError naming ``spec``."""
    off, scale = choose_scale(ssp, cost_scale, J_E, eps, max_bytes, max_levels)
    if off:
        raise ValueError(f"{spec}: VaR and CVaR of the total cost are exact on a cost grid, and these "
                         "step costs are on none (not fractions with small denominators); pass cost_scale= such "
                         "that every cost times it is an integer, or round the costs")  # fmt: skip
    return float(scale)


def augment(ssp: SSP, scale: float, T: int) -> BudgetModel:
    """The augmented model with levels ``0 .. T`` and the spent layer (see the module docstring)."""
    S, A, K = ssp.n_states, ssp.n_actions, ssp.n_successors
    if T < 0:
        raise ValueError(f"a budget needs T >= 0 units, got {T}")
    succ, prob = ssp.succ, ssp.prob
    units = grid_units(step_costs(ssp) * scale).astype(np.int64)  # (S, A, K), checked on the grid by the caller
    L = T + 1
    n = (L + 1) * S
    a_succ = np.empty((n, A, K), dtype=np.int64)
    a_prob = np.broadcast_to(prob, (L + 1, S, A, K)).reshape(n, A, K).copy()
    excess = np.zeros((n, A, K))
    over = np.zeros((n, A, K))
    for level in range(L):
        left = level - units
        spent = left < 0
        block = slice(level * S, (level + 1) * S)
        a_succ[block] = np.where(spent, L * S + succ, np.maximum(left, 0) * S + succ)
        excess[block] = np.where(spent, -left / scale, 0.0)
        over[block] = spent
    a_succ[L * S :] = L * S + succ
    excess[L * S :] = units / scale
    terminal = np.tile(ssp.is_goal, L + 1)
    own = np.arange(n)
    a_succ[terminal] = own[terminal][:, None, None]
    a_prob[terminal] = 0.0
    a_prob[terminal, :, 0] = 1.0
    excess[terminal] = over[terminal] = 0.0
    cost = np.zeros((n, A))  # the costs are the functionals' (WeightedSolver solves with_costs)
    outcomes = {name: (idx[None, :] + S * np.arange(L + 1)[:, None]).ravel() for name, idx in ssp.outcomes.items()}
    goal = outcomes.pop("goal")
    start = T * S + ssp.start  # the full budget; other thresholds start lower (SSP.with_start)
    model = SSP(a_succ, a_prob, cost, goal=goal if goal.size else None, start=start, outcomes=outcomes,
                available=np.tile(ssp.available, (L + 1, 1)))  # fmt: skip
    # the expected excess and over-budget mass of each pair, in the model's own (canonical) layout
    ex = (a_prob * excess).sum(axis=2)
    ov = (a_prob * over).sum(axis=2)
    return BudgetModel(model, L, float(scale), S, np.where(terminal[:, None], 0.0, ex),
                       np.where(terminal[:, None], 0.0, ov))  # fmt: skip


def lifted(model: BudgetModel, c: Constraint) -> Constraint:
    """A linear constraint of the original model on the augmented one."""
    f = c.functional
    return Constraint(c.spec, c.bound, Functional(f.name, f.kind, _free(model, model.lift(f.cost))))


def _free(model: BudgetModel, cost: np.ndarray) -> np.ndarray:
    out = np.where(model.ssp.available, cost, 0.0)
    out[model.ssp.is_goal] = 0.0
    return out


def excess_functional(model: BudgetModel, name: str) -> Functional:
    """:math:`E[(C - t/\\kappa)^+]` from :math:`(s_0, t)`, in cost units."""
    return Functional(name, "expectation", _free(model, model.excess))


def over_functional(model: BudgetModel, name: str) -> Functional:
    """:math:`P(C > t/\\kappa)` from :math:`(s_0, t)`."""
    return Functional(name, "probability", _free(model, model.over))


def expected_values(ssp: SSP) -> np.ndarray:
    """The certified risk-neutral values (their finite states bound the budget's range)."""
    return solve(ssp, "e", on_failure="return").J


def _tail_constraint(cons: list):
    """The VaR/CVaR constraint of ``cons`` (at most one) and the linear ones."""
    tail = [c for c in cons if not c.linear]
    if len(tail) > 1:
        raise ValueError(f"at most one VaR or CVaR constraint at a time (each needs its own budget), got "
                         f"{[c.spec for c in tail]}")  # fmt: skip
    return (tail[0] if tail else None), [c for c in cons if c.linear]


def solve_on_budget(ssp: SSP, measure, cons: list, s, t0: float):
    """:func:`ssprisk.solve_constrained` with a VaR/CVaR constraint or the CVaR objective (see the module)."""
    tail, linear = _tail_constraint(cons)
    if not isinstance(measure, Expectation | CVaR):
        raise ValueError(f"the objective must be 'e' or static 'cvar:EPS', got {measure.spec!r}")
    if isinstance(measure, CVaR) and tail is not None:
        raise ValueError(f"a CVaR objective with the constraint {tail.spec!r}: one VaR/CVaR at a time (each needs "
                         "its own budget); bound the probabilities and expectations instead")  # fmt: skip
    J_E = expected_values(ssp)
    if isinstance(measure, CVaR) and measure.eps == 1.0:  # CVaR_1 is the expectation
        measure = Expectation()
    if isinstance(measure, Expectation) and tail is None:
        f = expected_cost(ssp)
        return finish(ssp, measure, f, linear, solve_linear(ssp, f, linear, s), s, t0)
    eps = measure.eps if tail is None else tail.risk.eps
    spec = f"the objective {measure.spec!r}" if tail is None else f"constraint {tail.spec!r}"
    scale = budget_scale(ssp, s.cost_scale, J_E, eps, MAX_BUDGET_BYTES, s.max_levels, spec)
    if tail is None:
        return _cvar_objective(ssp, measure, linear, scale, s, t0)
    return _tail_bounded(ssp, measure, tail, linear, scale, s, t0, next(i for i, c in enumerate(cons) if c is tail))


@dataclass(frozen=True)
class _Threshold:
    """One threshold's problem on the augmented model: its start, objective and constraints, and
    how its value maps to the whole's (``offset + weight * value``)."""

    t: int
    ssp: SSP
    f: Functional
    cons: list
    offset: float
    weight: float
    floor: float = -np.inf  # a certified lower bound on the threshold's value, if known


def _scan(problems, s, stop=None):
    """Solve each threshold's problem: ``(best problem, its candidate, the least dual bound of the
    whole, [solves, evaluations, the best value's certified error])``; ``stop(problem, best value)``
    ends the scan (every later value is at least the problem's ``offset``)."""
    best, best_cand, best_value, dual, work = None, None, np.inf, np.inf, [0, 0, 0.0]
    mu = None  # the multipliers of the last threshold solved: a neighbour's are a good guess
    for p in problems:
        if stop is not None and stop(p, best_value):
            dual = min(dual, p.offset)
            break
        if p.floor >= best_value:  # cannot improve on the best found: its floor is a lower bound
            dual = min(dual, p.floor)
            continue
        if mu is not None and np.isfinite(best_value):
            # weak duality at the neighbour's multipliers, one solve: a certified lower bound on this
            # threshold's optimum; at or above the best value found, the threshold cannot improve on it
            lower = p.offset + p.weight * _dual_value(p, mu, s.tol)
            work[0] += 1
            if lower >= best_value:
                dual = min(dual, lower)
                continue
        cand = solve_linear(p.ssp, p.f, p.cons, s)
        work[0] += cand.solves
        work[1] += cand.evaluations
        if cand.policy is None:
            if not all(lo > c.bound for (_, lo), c in zip(cand.least, p.cons, strict=True)):
                dual = -np.inf  # not proved infeasible: no lower bound on this threshold's optimum
            continue
        mu = cand.multipliers
        F, F_err = certify_policy(p.ssp, cand.policy, p.f, p.cons, s.tol)[:2]
        dual = min(dual, p.offset + p.weight * cand.dual_bound)
        if p.offset + p.weight * F < best_value:
            best, best_cand, best_value = p, cand, p.offset + p.weight * F
            work[2] = p.weight * F_err  # the certified error of the best value
    return best, best_cand, dual, work


def _dual_value(p: _Threshold, mu, tol: float) -> float:
    r""":math:`\min_\pi F + \sum_i \mu_i (G_i - d_i)` on the threshold's model, certified from below
    (weak duality: at most its constrained optimum, for any :math:`\mu \ge 0`)."""
    mu = np.maximum(np.asarray(mu, dtype=float), 0.0)
    if mu.size != len(p.cons) or not np.all(np.isfinite(mu)):
        return -np.inf
    g = sum((m * c.functional.cost for m, c in zip(mu, p.cons, strict=True)), np.zeros_like(p.f.cost))
    point = WeightedSolver(p.ssp, p.f, Functional("dual", "expectation", g), tol).at(1.0)
    return point.lower - float(mu @ np.array([c.bound for c in p.cons])) if point.certified else -np.inf


def _tail_bounded(ssp: SSP, measure, tail: Constraint, linear: list, scale: float, s, t0: float, tail_at: int):
    """min E[C] subject to a VaR or CVaR bound and linear constraints (see the module)."""
    eps, D = tail.risk.eps, tail.bound
    T = max(int(np.floor(D * scale * (1 + 1e-12))), 0) if D >= 0 else -1
    given = [*linear[:tail_at], tail, *linear[tail_at:]]
    if T < 0:  # a negative bound on a non-negative cost
        return _infeasible(ssp, measure, given, s, t0, f"{tail.spec} <= {D:g} < 0")
    early = _without_the_scan(ssp, measure, tail, linear, scale, s, t0, tail_at)
    if early is not None:
        return _reraise(early, s)
    model = augment(ssp, scale, T)
    f = Functional("e", "expectation", _free(model, model.lift(expected_cost(ssp).cost)))
    lin = [lifted(model, c) for c in linear]
    if isinstance(tail.risk, VaR):  # VaR <= D  <=>  P(C > D) <= eps, from the full budget
        m = model.ssp.with_start(model.state(ssp.start, T))
        problems = [_Threshold(T, m, f, [*lin, Constraint(f"P(C > {D:g})", eps, over_functional(model, "over"))],
                               0.0, 1.0)]  # fmt: skip
    else:  # CVaR <= D  <=>  some t: E[(C - t)^+] <= eps (D - t)
        excess = excess_functional(model, "excess")
        least = _least_from_every_threshold(model, ssp.start, excess, T, s.tol)
        problems = [_Threshold(t, model.ssp.with_start(model.state(ssp.start, t)), f,
                               [*lin, Constraint(tail.spec, eps * (D - t / scale), excess)], 0.0, 1.0)
                    for t in range(T + 1) if least[t] <= eps * (D - t / scale)]  # fmt: skip
    best, cand, dual, work = _scan(problems, s)
    if isinstance(tail.risk, CVaR):
        work[0] += 1  # the least excess from every threshold
    return _budget_answer(ssp, measure, model, best, cand, dual, work, tail, linear, s, t0, tail_at)


def _least_from_every_threshold(model: BudgetModel, start: int, excess: Functional, T: int, tol: float) -> np.ndarray:
    r"""Certified lower bounds on :math:`\min_\pi E[(C - t/\kappa)^+]` from :math:`(s_0, t)`,
    :math:`t = 0, \dots, T`: one solve of the augmented model with the excess as its cost, whose
    states :math:`(s_0, t)` are every threshold's start. A threshold whose least excess is above its
    bound :math:`\varepsilon (D - t/\kappa)` admits no policy (the CVaR bound fails from it), so
    the scan skips it (-inf where the solve certifies nothing: that threshold is scanned)."""
    sol = solve(model.ssp.with_costs(excess.cost), "e", tol=tol, on_failure="return")
    J = np.asarray(sol.J, dtype=float)[[model.state(start, t) for t in range(T + 1)]]
    err = float(sol.stats.error_bound)
    if sol.status not in (OPTIMAL, ILL_POSED) or not np.isfinite(err):
        return np.full(T + 1, -np.inf)
    floor = value_floor(model.ssp, excess.cost)
    return np.where(np.isfinite(J), J - err * (np.abs(J) + floor), np.inf)


def _without_the_scan(ssp: SSP, measure, tail: Constraint, linear: list, scale: float, s, t0: float, tail_at: int):
    """The answer when the thresholds need not be scanned, else None (the caller re-raises):

    * the optimum of the *relaxed* problem (the tail bound dropped) is a stationary policy; if its
      tail measure, from its exact cost distribution (:func:`ssprisk.evaluate_static`), is within
      the bound, it is optimal for the whole (its value is a lower bound on it), with the relaxed
      problem's certificate; if the relaxed problem is infeasible, so is the whole;
    * if the least tail measure of any policy (:func:`ssprisk.solve_static`, certified) exceeds
      the bound, no policy meets it.
    """
    quiet = dataclasses.replace(s, on_failure="return")
    f0 = expected_cost(ssp)
    relaxed = finish(ssp, measure, f0, linear, solve_linear(ssp, f0, linear, s), quiet, t0)
    if relaxed.status == INFEASIBLE:
        rows = list(relaxed.constraints)
        rows.insert(tail_at, ConstraintValue(tail.spec, tail.bound, np.nan, np.inf, False, holds=False))
        return dataclasses.replace(relaxed, constraints=tuple(rows), settings=s, wall_time=time.perf_counter() - t0)
    slack = slack_of(tail, s.tol)
    if relaxed.status == OPTIMAL:
        ev = evaluate_static(ssp, tail.risk, relaxed.policy, cost_scale=scale, tol=s.tol, on_failure="return")
        lo, hi = ev.stats.bracket if ev.stats.bracket is not None else (ev.value, ev.value)
        if ev.status == OPTIMAL and hi <= tail.bound + slack:
            row = ConstraintValue(tail.spec, tail.bound, float(hi), max(float(hi - lo), 0.0),
                                  bool(hi >= tail.bound - slack), holds=True)  # fmt: skip
            rows, mult = list(relaxed.constraints), list(relaxed.multipliers)
            rows.insert(tail_at, row)
            mult.insert(tail_at, 0.0)  # a bound the relaxed optimum meets costs nothing
            msg = (f"{relaxed.message}; {tail.spec} = {float(hi):.10g} (bound {tail.bound:g}), met by the optimum "
                   "without it")  # fmt: skip
            return dataclasses.replace(relaxed, constraints=tuple(rows), multipliers=tuple(mult), message=msg,
                                       settings=s, wall_time=time.perf_counter() - t0)  # fmt: skip
    least = solve_static(ssp, tail.risk, cost_scale=scale, tol=s.tol, on_failure="return")
    lower = _certified_lower(least, cost_floor(ssp))
    if lower > tail.bound + slack:
        why = (f"{tail.spec} <= {tail.bound:g}, and the least {tail.risk.name} of any policy is {least.value:.10g} "
               f"(certified >= {lower:.10g}, by solve_static)")  # fmt: skip
        sol = _infeasible(ssp, measure, [*linear[:tail_at], tail, *linear[tail_at:]], quiet, t0, why)
        rows = list(sol.constraints)
        rows[tail_at] = dataclasses.replace(rows[tail_at], least=float(least.value), least_lower=float(lower))
        return dataclasses.replace(sol, constraints=tuple(rows), settings=s)
    return None


def _certified_lower(sol, floor: float) -> float:
    """A certified lower bound on a :func:`ssprisk.solve_static` answer's exact value (-inf: none);
    its ``error_bound`` is relative to ``max(|value|, floor)``, ``floor`` the least positive step cost."""
    if sol.stats.bracket is not None:
        return float(sol.stats.bracket[0])
    if sol.status != OPTIMAL or not np.isfinite(sol.error_bound):
        return -np.inf
    return float(sol.value) - float(sol.error_bound) * max(abs(float(sol.value)), floor)


def _cvar_objective(ssp: SSP, measure: CVaR, linear: list, scale: float, s, t0: float):
    """min CVaR_eps(C) subject to linear constraints: the thresholds scanned (see the module)."""
    eps = measure.eps
    f0 = expected_cost(ssp)
    quiet = dataclasses.replace(s, on_failure="return")
    e_best = finish(ssp, Expectation(), f0, linear, solve_linear(ssp, f0, linear, s), quiet, t0)
    if e_best.status == INFEASIBLE:  # the same constraints: no policy at all
        return _reraise(dataclasses.replace(e_best, risk=measure), s)
    # the expectation's constrained optimum meets the constraints: its CVaR bounds the optimum, and no
    # threshold at or above it can win (each threshold's value is at least t / kappa)
    ev = evaluate_static(ssp, measure, e_best.policy, cost_scale=scale, tol=s.tol, on_failure="return")
    U = float(ev.stats.bracket[1]) if ev.stats.bracket is not None else float(ev.value)
    if not np.isfinite(U):
        U = e_best.value / eps  # CVaR_eps(C) <= E[C] / eps for C >= 0
    T = int(np.floor(U * scale * (1 + 1e-12)))
    if T + 1 > s.max_levels:
        raise ValueError(f"solve_constrained: CVaR_{eps:g} needs {T + 1} budget levels on the cost grid 1/{scale:g} "
                         f"(the thresholds up to {U:.6g}), above max_levels={s.max_levels}; pass a coarser "
                         "cost_scale or a larger max_levels")  # fmt: skip
    model = augment(ssp, scale, T)
    g = excess_functional(model, "excess")
    lin = [lifted(model, c) for c in linear]
    least = _least_from_every_threshold(model, ssp.start, g, T, s.tol)  # t/kappa + least/eps: a floor per threshold
    # the incumbent's own VaR threshold first: its value is at most U, so the scan prunes from the start
    first = ev.var_threshold if np.isfinite(ev.var_threshold) else _var_units(ssp, measure, e_best.policy, scale, s)
    first = min(max(int(np.rint(first * scale)), 0), T)
    order = [first, *(t for t in range(T + 1) if t != first)]
    problems = (_Threshold(t, model.ssp.with_start(model.state(ssp.start, t)), g, lin, t / scale, 1.0 / eps,
                           t / scale + least[t] / eps) for t in order)  # fmt: skip
    best, cand, dual, work = _scan(problems, s, stop=lambda p, v: p.t != first and p.offset >= v)
    work[0] += 1  # the least excess from every threshold
    return _budget_answer(ssp, measure, model, best, cand, dual, work, None, linear, s, t0)


def _var_units(ssp: SSP, measure: CVaR, policy, scale: float, s) -> float:
    """The VaR at the level of ``measure`` of a stationary policy (cost units): CVaR's threshold."""
    return float(evaluate_static(ssp, VaR(measure.eps), policy, cost_scale=scale, tol=s.tol, on_failure="return").value)


def _budget_answer(ssp, measure, model, best, cand, dual, work, tail, linear, s, t0, tail_at=0):
    """The answer on the original model from the best threshold's (certified on the augmented model);
    ``tail_at``: the position the tail constraint was given at among the constraints."""
    quiet = dataclasses.replace(s, on_failure="return")
    given = linear if tail is None else [*linear[:tail_at], tail, *linear[tail_at:]]
    if best is None:
        why = "no threshold of the budget admits a policy"
        if tail is None:
            return _infeasible(ssp, measure, given, s, t0, why)
        # the least value of the tail measure alone, for the message and the row
        least = solve_static(ssp, tail.risk, cost_scale=model.scale, on_failure="return")
        lower = _certified_lower(least, cost_floor(ssp))
        why += f" (the least {tail.risk.name} of any policy is {least.value:.6g}, by solve_static)"
        sol = _infeasible(ssp, measure, given, quiet, t0, why)
        rows = list(sol.constraints)
        rows[tail_at] = dataclasses.replace(rows[tail_at], least=float(least.value), least_lower=float(lower))
        return _reraise(dataclasses.replace(sol, constraints=tuple(rows), settings=s), s)
    aug = finish(best.ssp, measure, best.f, best.cons, cand, quiet, t0)
    value, err = best.offset + best.weight * aug.value, work[2]
    floor = value_floor(ssp, expected_cost(ssp).cost)
    gap = max((value + err - dual) / max(abs(value), floor), 0.0) if np.isfinite(dual) else np.inf
    rows = list(aug.constraints)
    policy = budget_policy(model, aug.policy, best.t)
    if tail is not None:
        last = rows.pop()
        if isinstance(tail.risk, CVaR):
            rows.append(_cvar_row(ssp, tail, policy, best.t / model.scale + last.value / tail.risk.eps,
                                  last.error / tail.risk.eps, s))  # fmt: skip
        else:  # VaR <= b is solved as P(C > b) <= eps; its row reports the VaR itself
            rows.append(_var_row(ssp, tail, policy, last, s))
        rows.insert(tail_at, rows.pop())  # back where it was given
    # the rule of finish (ConstraintValue.holds): the linear rows come from finish, the tail row from its own
    feasible = aug.status != INFEASIBLE and all(r.holds for r in rows)
    status = OPTIMAL if aug.status == OPTIMAL and feasible and gap <= s.tol else OPTIMAL_INACCURATE
    J = np.full(ssp.n_states, np.nan)
    J[ssp.start] = value
    mixed = tuple(sorted({st for _, st in policy.mixing}))  # the model's states, not the augmented ones
    stats = ConstrainedStats(error_bound=float(gap), solves=work[0], evaluations=work[1], randomized_states=mixed,
                             lp_status=aug.stats.lp_status, levels=model.levels)  # fmt: skip
    msg = (
        f"{measure.name} = {value:.12g} at the budget threshold {best.t / model.scale:g} (within {gap:.1e} of "
        f"the dual bound {dual:.12g}); " + "; ".join(f"{r.spec} = {r.value:.10g} (bound {r.bound:g})" for r in rows)
    )
    sol = dataclasses.replace(aug, J=J, policy=policy, status=status, risk=measure, message=msg, stats=stats,
                              settings=s, start=ssp.start, constraints=tuple(rows), dual_bound=float(dual),
                              state_labels=ssp.state_labels, action_labels=ssp.action_labels)  # fmt: skip
    return _reraise(sol, s)


def _cvar_row(ssp: SSP, tail: Constraint, policy: StaticPolicy, ru: float, ru_error: float, s) -> ConstraintValue:
    """The CVaR constraint's row: the policy's CVaR from its exact cost distribution
    (:func:`ssprisk.evaluate_static`), held within the certified Rockafellar-Uryasev bound ``ru`` at
    its threshold (what the solve bounded by ``tail.bound``)."""
    ev = evaluate_static(ssp, tail.risk, policy, tol=s.tol, on_failure="return")
    lo, hi = ev.stats.bracket if ev.stats.bracket is not None else (ev.value, ev.value)
    value = min(float(hi), ru + ru_error)  # both are upper bounds; the RU one is what the bound holds
    error = max(value - float(lo), 0.0)
    slack = slack_of(tail, s.tol)
    return ConstraintValue(tail.spec, tail.bound, value, error, bool(value >= tail.bound - slack),
                           holds=bool(value <= tail.bound + slack))  # fmt: skip


def _var_row(ssp: SSP, tail: Constraint, policy: StaticPolicy, over: ConstraintValue, s) -> ConstraintValue:
    """The VaR constraint's row: the policy's VaR from its exact cost distribution
    (:func:`ssprisk.evaluate_static`). The solve bounded ``over``, :math:`P(C > b) \\le \\varepsilon`,
    which is :math:`\\mathrm{VaR}_\\varepsilon(C) \\le b` (VaR the least x with
    :math:`P(C > x) \\le \\varepsilon`); the row is active when that probability is at its bound."""
    ev = evaluate_static(ssp, tail.risk, policy, tol=s.tol, on_failure="return")
    lo, hi = ev.stats.bracket if ev.stats.bracket is not None else (ev.value, ev.value)
    value = float(hi)
    return ConstraintValue(tail.spec, tail.bound, value, max(value - float(lo), 0.0), bool(over.active),
                           holds=bool(value <= tail.bound + slack_of(tail, s.tol)))  # fmt: skip


def _reraise(sol, s):
    if s.on_failure == "raise" and sol.status != OPTIMAL:
        if sol.status == INFEASIBLE:
            raise InfeasibleError(f"solve_constrained: {sol.message}", solution=sol)
        raise ConvergenceError(f"solve_constrained: not certified to tol={s.tol:g}: {sol.message}",
                               status=sol.status, solution=sol)  # fmt: skip
    return sol


def infeasible_answer(ssp, measure, cons, s, t0, why: str, method: str = "budget"):
    """The ``infeasible`` answer (raised as :class:`~ssprisk.InfeasibleError` when ``s`` says so)."""
    return _infeasible(ssp, measure, cons, s, t0, why, method)


def _infeasible(ssp, measure, cons, s, t0, why: str, method: str = "budget"):
    J = np.full(ssp.n_states, np.inf)
    rows = tuple(ConstraintValue(c.spec, c.bound, np.nan, np.inf, False, holds=False) for c in cons)
    sol = ConstrainedSolution(J=J, policy=None, status=INFEASIBLE, risk=measure, message=f"no policy: {why}",
                              settings=s, wall_time=time.perf_counter() - t0, start=ssp.start, constraints=rows,
                              method=method,
                              state_labels=ssp.state_labels, action_labels=ssp.action_labels)  # fmt: skip
    return _reraise(sol, s)


def budget_policy(model: BudgetModel, pi: np.ndarray, t: int) -> StaticPolicy:
    """The augmented model's randomized policy as a budget-dependent :class:`~ssprisk.StaticPolicy`
    started with ``t`` units: ``table[l]`` the action with ``l`` units left, ``fallback`` once the
    budget is spent, and the randomized (level, state) pairs in ``mixing``."""
    S, L = model.n_states, model.levels
    pi = np.asarray(pi).reshape(L + 1, S, -1)
    actions = np.argmax(pi, axis=2)
    mixed = np.argwhere(np.count_nonzero(pi > 0, axis=2) > 1)
    mixing = {(int(level) if level < L else -1, int(s)): tuple(float(x) for x in pi[level, s])
              for level, s in mixed}  # fmt: skip
    return StaticPolicy(actions[: t + 1].astype(np.int32), int(t), actions[L].astype(np.int64), model.scale,
                        mixing=mixing)  # fmt: skip
