r"""One linear constraint by its Lagrangian dual: exact breakpoints, one randomized state, certified.

The problem :math:`\min_\pi F(\pi)` subject to :math:`G(\pi) \le d`, with :math:`F, G` expected
totals of additive costs :math:`f, g` (:class:`~ssprisk.constrained.functionals.Functional`) and
the minimum over the proper policies (reaching the terminal set with probability 1), is a linear
program over occupation measures; strong duality holds (Altman 1999, Thm. 8.1 for transient
models), so its value is

.. math::
    \max_{\lambda \ge 0}\; \varphi(\lambda) - \lambda d, \qquad
    \varphi(\lambda) = \min_\pi F(\pi) + \lambda G(\pi) = V_\lambda(s_0),

:math:`V_\lambda` the value of the ordinary SSP with costs :math:`f + \lambda g`. :math:`\varphi`
is concave and piecewise linear: the lower envelope of the lines :math:`F(\mu) + \lambda G(\mu)`
of the deterministic stationary policies. The optimal :math:`\lambda^*` is the breakpoint where
the optimal policies switch from :math:`G > d` to :math:`G \le d`.

**The breakpoint, exactly** (the dichotomic search of Eisner & Severance, 1976). Start from the
risk-neutral optimum :math:`\mu_L` (:math:`\lambda = 0`; if :math:`G(\mu_L) \le d` it is the
answer) and a policy :math:`\mu_R` with :math:`G(\mu_R) \le d` (the minimizer of :math:`G`; if
its :math:`G` exceeds :math:`d`, no policy is feasible). Their lines meet at :math:`\lambda_c =
(F_R - F_L)/(G_L - G_R)`; solve the SSP there. If :math:`V_{\lambda_c}` lies on both lines,
:math:`\lambda_c = \lambda^*`; otherwise its policy is a new vertex of the envelope and replaces
:math:`\mu_L` or :math:`\mu_R` by the sign of :math:`G - d`. Each step finds a new vertex, so the
search ends after at most as many SSP solves as the envelope has vertices between the two.

**One randomized state.** At :math:`\lambda^*` both :math:`\mu_L` and :math:`\mu_R` are optimal,
hence greedy for :math:`V_{\lambda^*}` on the states they visit; completed by greedy actions
elsewhere, they stay optimal, and so does every *hybrid* that takes :math:`\mu_R`'s action at some
of the states where they differ and :math:`\mu_L`'s at the others (each is greedy: Bertsekas,
*Dynamic Programming*, Prop. 2.1.2, when it is proper, which is checked). Along the hybrids
that switch one state at a time, :math:`G` falls from above :math:`d` to below it: bisection finds
two consecutive hybrids on either side, which differ at one state :math:`s`. Mixing their actions
there with weight :math:`w`, :math:`G(w) = (A + Bw)/(1 + Cw)` (the chain changes in one row: a
rank-one update, by Sherman–Morrison), so three evaluations give :math:`w` with :math:`G(w) = d`
exactly; and since every such policy is optimal at :math:`\lambda^*`, :math:`F(w) = V_{\lambda^*}
(s_0) - \lambda^* d`, the dual value: zero gap. A basic optimal solution of the LP randomizes at
one state per active constraint, as this one does.

**Certified.** The returned policy is evaluated exactly (:func:`ssprisk.operators.additive.
evaluate_linear`), and the dual bound :math:`\varphi(\lambda^*) - \lambda^* d` is computed from the
certified lower bound of :math:`V_{\lambda^*}(s_0)` (weak duality holds for every
:math:`\lambda \ge 0`, so the bound is rigorous whatever :math:`\lambda^*`'s own round-off).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssprisk.api import solve
from ssprisk.constrained.bounds import least_value
from ssprisk.constrained.functionals import Functional, constraint_slack
from ssprisk.model.mdp import SSP
from ssprisk.model.policies import usable_policy
from ssprisk.operators.additive import evaluate_linear
from ssprisk.status import CONVERGED, ILL_POSED

__all__ = ["Vertex", "WeightedSolver", "DualSearch", "dual_search", "mix_at_breakpoint", "value_floor", "meets_bound"]

#: The search for a multiplier with G <= d multiplies it by GROWTH at most GROWTH_STEPS times (from
#: the scale F/G of the risk-neutral optimum up to 16^8 ~ 4e9 times it), then solves G alone.
GROWTH, GROWTH_STEPS = 16.0, 8

#: A solve starts from the policy of a multiplier within this log-ratio of its own (Newton evaluates
#: it first: from a far policy that costs more than a cold start).
WARM_LOG_RATIO = 0.25

#: The dichotomic search stops after this many SSP solves (each finds a new vertex of the envelope;
#: rover 300x300 has a few dozen between the risk-neutral and the safest policy).
MAX_SOLVES = 400


def value_floor(ssp: SSP, cost: np.ndarray) -> float:
    """The smallest positive expected step cost, 1.0 if none: certified errors are relative to
    ``max(|value|, floor)`` (as :data:`ssprisk.status.OPTIMAL` says)."""
    positive = cost[ssp.available & (cost > 0)]
    return float(positive.min()) if positive.size else 1.0


@dataclass(frozen=True)
class Vertex:
    """A deterministic policy with its exact objective ``F`` and constraint ``G`` (from the start)
    and their certified absolute errors; ``lam`` is a multiplier at which it is optimal."""

    policy: np.ndarray = field(repr=False)
    F: float
    G: float
    F_error: float
    G_error: float
    lam: float


@dataclass(frozen=True)
class DualPoint:
    """The SSP with costs ``f + lam * g`` solved: its values, policy and the certified lower bound
    ``lower`` of its value at the start; ``certified`` when the solve was."""

    lam: float
    J: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)
    lower: float
    certified: bool


class WeightedSolver:
    """:math:`\\min_\\pi F + \\lambda G` for several :math:`\\lambda` on one model, warm-started from the
    last policy; counts the solves and the evaluations."""

    def __init__(self, ssp: SSP, f: Functional, g: Functional, tol: float):
        self.ssp, self.f, self.g, self.tol = ssp, f, g, tol
        self.solves = self.evaluations = 0

    def at(self, lam: float, policy0=None, a: float = 1.0) -> DualPoint:
        """The SSP with costs ``a f + lam g`` solved and certified (``a = 0, lam = 1``: ``G`` alone)."""
        cost = a * self.f.cost + lam * self.g.cost
        model = self.ssp.with_costs(cost)
        opts = {"tol": self.tol, "on_failure": "return"}
        if policy0 is not None:  # Newton from a nearby multiplier's policy (evaluated first)
            opts["policy0"] = policy0
        sol = solve(model, "e", **opts)
        self.solves += 1
        J0 = float(sol.J[self.ssp.start])
        err = sol.stats.error_bound
        lower = J0 - err * (abs(J0) + value_floor(self.ssp, cost)) if np.isfinite(err) else -np.inf
        ok = sol.status in CONVERGED or (sol.status == ILL_POSED and np.isfinite(J0))
        return DualPoint(lam, sol.J, usable_policy(self.ssp, sol.policy), lower, ok)

    def vertex(self, point: DualPoint) -> Vertex:
        """The exact ``F`` and ``G`` of the point's policy."""
        ev = evaluate_linear(self.ssp, point.policy, [self.f.cost, self.g.cost])
        self.evaluations += 1
        s0 = self.ssp.start
        return Vertex(point.policy, float(ev.values[0, s0]), float(ev.values[1, s0]), float(ev.bounds[0]),
                      float(ev.bounds[1]), point.lam)  # fmt: skip


@dataclass(frozen=True)
class DualSearch:
    """The result of :func:`dual_search`: ``left`` (:math:`G > d`) and ``right`` (:math:`G \\le d`)
    vertices optimal at ``lam`` (the breakpoint), the solve there (``point``); or ``left`` alone
    when the constraint is inactive (``right`` None, ``lam`` 0); or ``infeasible``, with the least
    :math:`G` found (``g_min``, exactly evaluated) and a certified lower bound on the least :math:`G`
    of any policy (``g_min_lower``)."""

    left: Vertex | None
    right: Vertex | None
    lam: float
    point: DualPoint | None
    infeasible: bool = False
    g_min: float = np.nan
    g_min_lower: float = np.nan
    vertices: tuple = ()


def _slack(line: float, floor: float, tol: float) -> float:
    return tol * max(abs(line), floor)


def meets_bound(ws: WeightedSolver, G: float, d: float) -> bool:
    """Whether a constraint value meets its bound ``d`` to the tolerance of the solve, the rule of
    :func:`ssprisk.constrained.functionals.constraint_slack` (a least value written as a literal,
    0.18811 for 0.18811000000000003, is met)."""
    return bool(G <= d + constraint_slack(ws.g.kind, d, ws.tol))


def _right_end(ws: WeightedSolver, left: Vertex, d: float, seen: list, J_E: np.ndarray):
    """A vertex with :math:`G \\le d`: the optimum of growing multipliers (from the scale
    :math:`F/G` of the risk-neutral optimum, times :data:`GROWTH` each time), and, if none has
    :math:`G \\le d`, the minimizer of :math:`G` alone (:func:`ssprisk.constrained.bounds.least_value`).
    Returns ``(left, right, None)``, or ``(left, None, (found, lower))`` when even that minimizer
    has :math:`G > d`."""
    lam = max(left.F, value_floor(ws.ssp, ws.f.cost)) / max(left.G, np.finfo(float).tiny)
    for _ in range(GROWTH_STEPS):
        v = ws.vertex(ws.at(lam))  # far from the last multiplier: a cold start is faster
        seen.append(v)
        if meets_bound(ws, v.G, d):
            return left, v, None
        left, lam = v, lam * GROWTH
    found, lower, policy = least_value(ws.ssp, ws.g.cost, J_E, d, ws.tol)
    ws.solves += 1
    v = ws.vertex(DualPoint(np.inf, J_E, policy, np.nan, False))
    seen.append(v)
    return (left, v, None) if meets_bound(ws, v.G, d) else (left, None, (found, lower))


def dual_search(ws: WeightedSolver, d: float, start: DualPoint | None = None) -> DualSearch:
    """The breakpoint :math:`\\lambda^*` of the module docstring, by the dichotomic search."""
    p0 = start if start is not None else ws.at(0.0)
    left = ws.vertex(p0)
    if meets_bound(ws, left.G, d):  # the risk-neutral optimum is feasible: the constraint is inactive
        return DualSearch(left, None, 0.0, p0, vertices=(left,))
    seen = [left]
    left, right, least = _right_end(ws, left, d, seen, p0.J)
    if right is None:  # even the least G found exceeds d: infeasible (proved when its lower bound exceeds d)
        return DualSearch(left, None, np.inf, None, True, least[0], least[1], tuple(seen))
    floor = value_floor(ws.ssp, ws.f.cost + ws.g.cost)
    lam, point = 0.0, None
    for _ in range(MAX_SOLVES):
        lam = max((right.F - left.F) / (left.G - right.G), 0.0)
        near = min((left, right), key=lambda v: abs(np.log(max(lam, 1e-300) / max(v.lam, 1e-300))))
        warm = near.policy if abs(np.log(max(lam, 1e-300) / max(near.lam, 1e-300))) < WARM_LOG_RATIO else None
        point = ws.at(lam, policy0=warm)
        line = left.F + lam * left.G
        if float(point.J[ws.ssp.start]) >= line - _slack(line, floor, ws.tol):
            break  # both lines touch the envelope at lam: the breakpoint
        v = ws.vertex(point)
        if any(np.array_equal(v.policy, u.policy) for u in (left, right)):
            break  # no new vertex within round-off
        seen.append(v)
        if meets_bound(ws, v.G, d):
            right = v
        else:
            left = v
    return DualSearch(left, right, lam, point, vertices=tuple(seen))


def greedy_completion(ws: WeightedSolver, point: DualPoint, policy: np.ndarray) -> np.ndarray:
    """``policy`` where its action is greedy for the values of ``point`` (within the solve's
    tolerance), the point's own optimal action elsewhere."""
    ssp = ws.ssp
    S = ssp.n_states
    cost = ws.f.cost + point.lam * ws.g.cost if np.isfinite(point.lam) else ws.g.cost
    J = np.where(np.isfinite(point.J), point.J, 0.0)
    pairs = np.arange(S) * ssp.n_actions + policy
    succ, prob = ssp.pair_rows(pairs)
    q = cost[np.arange(S), policy] + (prob * J[succ]).sum(axis=1)
    slack = 10 * ws.tol * np.maximum(np.abs(J), value_floor(ssp, cost))
    keep = (q <= J + slack) & ssp.available[np.arange(S), policy]
    return np.where(keep | ssp.is_goal, policy, point.policy)


def mix_at_breakpoint(ws: WeightedSolver, search: DualSearch, d: float):
    """The optimal randomized policy at the breakpoint: ``(pi of shape (S, A), state, weight)``
    with one randomized state (see the module docstring), or None when a hybrid is improper."""
    ssp = ws.ssp
    lo = greedy_completion(ws, search.point, search.left.policy)
    hi = greedy_completion(ws, search.point, search.right.policy)
    differ = np.flatnonzero(lo != hi)

    def hybrid(k: int) -> np.ndarray:
        pol = lo.copy()
        pol[differ[:k]] = hi[differ[:k]]
        return pol

    def G_of(pi) -> float | None:
        ev = evaluate_linear(ssp, pi, [ws.g.cost])
        ws.evaluations += 1
        return float(ev.values[0, ssp.start]) if ev.proper[ssp.start] else None

    a, b = 0, differ.size
    Ga, Gb = G_of(hybrid(a)), G_of(hybrid(b))
    if Ga is not None and Gb is not None and d < Gb and meets_bound(ws, Gb, d):  # the right end meets d to tol
        pure = np.zeros((ssp.n_states, ssp.n_actions))
        pure[np.arange(ssp.n_states), hybrid(b)] = 1.0
        return pure, -1, 1.0
    if Ga is None or Gb is None or not Ga > d >= Gb:
        return None
    while b - a > 1:  # G(hybrid(a)) > d >= G(hybrid(b))
        m = (a + b) // 2
        Gm = G_of(hybrid(m))
        if Gm is None:
            return None
        a, Ga, b, Gb = (m, Gm, b, Gb) if Gm > d else (a, Ga, m, Gm)
    s = int(differ[a])
    base = np.zeros((ssp.n_states, ssp.n_actions))
    base[np.arange(ssp.n_states), hybrid(a)] = 1.0

    def mixed(w: float) -> np.ndarray:
        pi = base.copy()
        pi[s] = 0.0
        pi[s, lo[s]] += 1.0 - w
        pi[s, hi[s]] += w
        return pi

    Gh = G_of(mixed(0.5))
    if Gh is None:  # cannot happen (every state keeps hybrid(a)'s path to the end), but never guess
        return None
    w = _fractional_root(Ga, Gb, Gh, d)
    return mixed(w), s, w


def _fractional_root(G0: float, G1: float, Gh: float, d: float) -> float:
    """The weight ``w`` in [0, 1] with ``G(w) = d`` for ``G(w) = (A + Bw)/(1 + Cw)`` through the
    points ``G(0) = G0 > d >= G(1) = G1`` and ``G(1/2) = Gh``; if a point is off the family (round-off
    at a degenerate fit), the linear interpolation, which errs on the feasible side when G is convex."""
    A = G0
    denom = Gh - G1
    if denom != 0.0:
        C = (G1 + A - 2.0 * Gh) / denom
        B = G1 - A + G1 * C
        if B - C * d != 0.0:
            w = (d - A) / (B - C * d)
            if 0.0 <= w <= 1.0 and 1.0 + C * w > 0:
                return float(w)
    return float((G0 - d) / (G0 - G1))
