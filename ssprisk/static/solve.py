r"""Static risk of the total cost: :math:`\min_\pi \rho(C^\pi)` over history-dependent policies.

Nested risk (the rest of ssprisk) reweights every step; *static* risk measures the total cost
:math:`C` of the mission once, from ``ssp.start``. The minimum is over the policies that reach
the goal with probability 1 (a policy that idles forever at cost 0 never reaches it and is no
candidate); :math:`\varepsilon` is the tail mass, as everywhere in ssprisk (ε = 1 is the
expectation; papers that write the confidence level :math:`\alpha` use :math:`\varepsilon = 1
- \alpha`).

**VaR.** :math:`\mathrm{VaR}_\varepsilon^* = \min\{b : \max_\pi P(C^\pi \le b) \ge 1 -
\varepsilon\}`, by cost-bounded reachability on (state, budget left)
(:func:`ssprisk.static.budget.reach_levels`).

**CVaR** (Bäuerle & Ott, 2011). Rockafellar–Uryasev's formula :math:`\mathrm{CVaR}_\varepsilon
(C) = \min_b\, b + E[(C - b)^+]/\varepsilon` and an exchange of the two minima give

.. math::
    \mathrm{CVaR}^*_\varepsilon = \min_{b} \Big(b + \tfrac1\varepsilon\, W_b(s_0)\Big), \qquad
    W_b(s) = \min_\pi E[(C - b)^+ \mid s],

and :math:`W` is a DP on (state, budget left) (:func:`ssprisk.static.budget.shortfall_levels`),
which becomes the ordinary expected SSP once the budget is spent (:math:`W_b = J_{\mathbb E} -
b` for :math:`b < 0`, from the certified solve of ``"e"``).

*The outer minimum is attained on the grid.* With every step cost an integer (in units of
``1/cost_scale``), every policy's total cost is an integer, so for each policy :math:`\pi`,
:math:`b \mapsto E[(C^\pi - b)^+]` is affine on every interval :math:`[k, k+1]`. :math:`W_b(s_0)`
is the pointwise minimum of these over :math:`\pi`, hence concave on each such interval, and so
is :math:`b + W_b(s_0)/\varepsilon`: its minimum over :math:`[k, k+1]` is at :math:`k` or
:math:`k + 1`. For :math:`b < 0`, :math:`b + W_b/\varepsilon = J_{\mathbb E}(s_0)/\varepsilon +
b(1 - 1/\varepsilon) \ge W_0(s_0)/\varepsilon`; for :math:`b > J_{\mathbb E}(s_0)/\varepsilon` the
objective exceeds its value at 0. So the minimum is over the integers :math:`0 \le b \le
J_{\mathbb E}(s_0)/\varepsilon`; the same range holds for VaR (Markov's inequality under a
risk-neutral optimal policy). :math:`\square`

The optimal policies act on the budget left, :math:`b^* -` (cost so far)
(:class:`~ssprisk.static.distribution.StaticPolicy`), and follow a risk-neutral optimal policy
once it is spent. The result carries the exact distribution of :math:`C` under that policy.
The confidence-level decomposition of Chow et al. (2015) is not exact (Hau et al., NeurIPS
2023) and is not used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ssprisk.api import solve
from ssprisk.errors import ConvergenceError, IllPosedError
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.risk.base import check_level
from ssprisk.static.budget import reach_levels, shortfall_levels
from ssprisk.static.distribution import CostDistribution, StaticPolicy, cost_distribution
from ssprisk.static.grid import MAX_BUDGET_BYTES, budget_bytes, cost_grid
from ssprisk.status import CONVERGED, ILL_POSED, OPTIMAL, OPTIMAL_INACCURATE

__all__ = ["StaticSolution", "solve_static", "evaluate_static", "parse_static", "policy_grid", "STATIC_MEASURES"]

#: The static measures: the expectation, value at risk and conditional value at risk.
STATIC_MEASURES = ("e", "var", "cvar")


def parse_static(risk) -> tuple[str, float]:
    """``(kind, eps)`` of a static risk spec: ``"e"``, ``"var:EPS"`` or ``"cvar:EPS"`` (EPS the tail
    mass in (0, 1]; ``cvar:1`` is the expectation)."""
    if not isinstance(risk, str):
        raise TypeError(f"risk must be a static risk spec such as 'cvar:0.1', got {type(risk).__name__}")
    kind, _, arg = risk.strip().lower().partition(":")
    if kind in ("erm", "evar"):
        raise ValueError(f"static {kind.upper()} is not available yet (issue #28); use one of e, var:EPS, cvar:EPS")
    if kind not in STATIC_MEASURES:
        raise ValueError(f"unknown static risk measure {risk!r}; use e, var:EPS or cvar:EPS (EPS the tail mass)")
    if kind == "e":
        if arg:
            raise ValueError(f"'e' takes no parameter, got {risk!r}")
        return "e", 1.0
    if not arg:
        raise ValueError(f"{kind!r} needs the tail mass, e.g. '{kind}:0.1'")
    try:
        eps = float(arg)
    except ValueError:
        raise ValueError(f"the tail mass in {risk!r} is not a number") from None
    return kind, check_level(eps, f"static {kind}")


@dataclass(frozen=True)
class StaticSolution:
    """The answer of :func:`solve_static` or :func:`evaluate_static`.

    Attributes
    ----------
    value : float
        :math:`\\rho(C)` from ``ssp.start`` (the minimum over policies, or the given policy's).
    status : str
        ``"optimal"`` (certified to ``tol``), ``"optimal_inaccurate"`` or ``"ill_posed"``.
    error_bound : float
        The certified relative error of ``value`` (``inf``: none).
    threshold : float
        :math:`b^*` of VaR and CVaR, in cost units (``nan`` for ``"e"``).
    policy : StaticPolicy
        An optimal policy, acting on (state, accumulated cost).
    distribution : CostDistribution
        The exact distribution of :math:`C` under ``policy``.
    risk : str
        The normalized spec, e.g. ``"cvar:0.1"``.
    message : str
    stats : dict
        ``levels`` (budget levels), ``level_solves`` (levels with free steps, one SSP each),
        ``wall_time``.
    """

    value: float
    status: str
    error_bound: float
    threshold: float
    policy: StaticPolicy = field(repr=False)
    distribution: CostDistribution = field(repr=False)
    risk: str
    message: str = ""
    stats: dict = field(default_factory=dict, repr=False)

    @property
    def converged(self) -> bool:
        return self.status in CONVERGED


def _expected_certified(sol_e, tol: float) -> bool:
    """The risk-neutral values are certified where they are finite (``ill_posed``: some state the
    start may never reach, such as a walled-in cell, has an infinite value)."""
    return (sol_e.converged or sol_e.status == ILL_POSED) and sol_e.stats.error_bound <= tol


def _expected(ssp: SSP, on_failure: str):
    sol = solve(ssp, "e", on_failure="return")
    if not np.isfinite(sol.J[ssp.start]):
        if on_failure == "raise":
            states = np.flatnonzero(~np.isfinite(sol.J))
            raise IllPosedError(f"static risk: {sol.message}", states=states, certificate=sol.certificate)
    return sol


def solve_static(
    ssp: SSP,
    risk: str,
    *,
    cost_scale: float = 1.0,
    tol: float = 1e-8,
    max_bytes: int = MAX_BUDGET_BYTES,
    on_failure: str = "raise",
    tail_tol: float = 1e-13,
) -> StaticSolution:
    """Minimize the static risk of the total cost from ``ssp.start`` over history-dependent policies.

    Parameters
    ----------
    ssp : SSP
    risk : {"e", "var:EPS", "cvar:EPS"}
        The measure of the total cost, ``EPS`` its tail mass in (0, 1] (see the module
        docstring; ERM and EVaR are not available yet).
    cost_scale : float, optional
        Every step cost times ``cost_scale`` must be an integer (default 1: integer costs).
    tol : float, optional
        Relative accuracy of status ``"optimal"``.
    max_bytes : int, optional
        Refuse (``ValueError``, before allocating) budget tables larger than this.
    on_failure : {"raise", "return"}
        When the start has no proper policy: raise :class:`~ssprisk.IllPosedError`, or return
        status ``"ill_posed"`` with an infinite value; when the answer is not certified to
        ``tol``: raise :class:`~ssprisk.ConvergenceError`, or return ``"optimal_inaccurate"``.
    tail_tol : float, optional
        The distribution is propagated until less than this mass is left (``distribution.tail``).

    Returns
    -------
    StaticSolution

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])  # cost 1 a step, the goal with probability 1/2
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> sol = ssprisk.solve_static(ssp, "cvar:0.25")  # C is geometric: P(C >= k) = 2^(1-k)
    >>> round(sol.value, 12), sol.threshold, sol.status  # E[C | C >= 3] = 4 (2 + the mean 2 of C)
    (4.0, 2.0, 'optimal')
    >>> ssprisk.solve_static(ssp, "var:0.3").value  # the smallest b with P(C <= b) >= 0.7
    2.0
    """
    check_ssp(ssp)
    kind, eps = parse_static(risk)
    if on_failure not in ("raise", "return"):
        raise ValueError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
    t0 = time.perf_counter()
    sol_e = _expected(ssp, on_failure)
    J_E = sol_e.J
    grid = cost_grid(ssp, J_E, cost_scale)
    fallback = StaticPolicy.stationary(sol_e.policy, grid.scale)
    spec = "e" if kind == "e" else f"{kind}:{eps:g}"
    if not np.isfinite(J_E[ssp.start]):
        empty = CostDistribution(np.zeros(0), np.zeros(0), 1.0, 0.0)
        return StaticSolution(np.inf, ILL_POSED, np.inf, np.nan, fallback, empty, spec, sol_e.message)
    if kind == "e":
        dist = cost_distribution(ssp, grid, fallback, tail_tol=tail_tol)
        status = OPTIMAL if _expected_certified(sol_e, tol) else OPTIMAL_INACCURATE
        out = StaticSolution(float(J_E[ssp.start]), status, sol_e.stats.error_bound, np.nan, fallback, dist, spec,
                             sol_e.message, {"levels": 0, "level_solves": 0})  # fmt: skip
        return _finish(out, tol, on_failure, t0)
    n_levels = int(np.floor(J_E[ssp.start] * grid.scale / eps * (1 + 1e-12))) + 1
    need = budget_bytes(n_levels, ssp.n_states, ssp.n_actions, grid.succ.shape[2])
    if need > max_bytes:
        raise ValueError(
            f"solve_static({spec!r}): the budget DP needs about {need / 2**30:.1f} GiB ({n_levels} levels x "
            f"{ssp.n_states} states), above max_bytes={max_bytes / 2**30:.1f} GiB; use a coarser cost_scale, a "
            "larger tail mass, or raise max_bytes"
        )
    if kind == "cvar":
        value, b, tables, bound, msg = _cvar(grid, ssp, J_E, n_levels, eps, sol_e)
    else:
        value, b, tables, bound, msg = _var(grid, ssp, n_levels, eps)
    policy = StaticPolicy(tables.actions, b, sol_e.policy, grid.scale)
    dist = cost_distribution(ssp, grid, policy, tail_tol=tail_tol)
    certified = tables.certified and _expected_certified(sol_e, tol) and bound <= tol
    stats = {"levels": n_levels, "level_solves": tables.level_solves}
    out = StaticSolution(value, OPTIMAL if certified else OPTIMAL_INACCURATE, bound, b / grid.scale, policy, dist,
                         spec, msg, stats)  # fmt: skip
    return _finish(out, tol, on_failure, t0)


def _cvar(grid, ssp, J_E, n_levels, eps, sol_e):
    tables = shortfall_levels(grid, ssp, J_E * grid.scale, n_levels)
    objective = np.arange(n_levels) + tables.at_start / eps
    b = int(np.argmin(objective))
    value = float(objective[b]) / grid.scale
    # the boundary values J_E are certified to a relative error_bound, and W is monotone and
    # nonexpansive in them; each level adds the round-off of one K-atom sum per state
    K = grid.succ.shape[2]
    w_max = float(np.max(tables.at_start))
    absolute = sol_e.stats.error_bound * float(np.max(J_E[grid.finite])) * grid.scale
    absolute += n_levels * K * np.finfo(float).eps * max(w_max, 1.0) + tables.level_error
    bound = absolute / eps / max(float(objective[b]), 1e-300)
    msg = f"static CVaR_{eps:g}: b* = {b / grid.scale:g}, {n_levels} budget levels"
    return value, b, tables, bound, msg


def _var(grid, ssp, n_levels, eps):
    tables = reach_levels(grid, ssp, n_levels)
    reach = tables.at_start
    K = grid.succ.shape[2]
    round_off = n_levels * K * np.finfo(float).eps
    hit = np.flatnonzero(reach >= 1.0 - eps - round_off)
    b = int(hit[0]) if hit.size else n_levels - 1
    # certified when both neighbours are clear of 1 - eps by the round-off and the levels' errors
    slack = round_off + tables.level_error
    clear = reach[b] >= 1.0 - eps + slack and (b == 0 or reach[b - 1] < 1.0 - eps - slack)
    # a probability within round-off of 1 - eps leaves VaR in {b - 1, b, b + 1}
    bound = 0.0 if clear else 1.0 / max(b, 1)
    msg = f"static VaR_{eps:g}: P(C <= {b / grid.scale:g}) = {reach[b]:.15g} under the optimal policy"
    if not clear:
        msg += (f"; a reach probability is within {slack:.1e} of 1 - eps = {1 - eps:g} (a tie, or round-off), "
                "so VaR is certified only to one grid step")  # fmt: skip
    return b / grid.scale, b, tables, bound, msg


def _finish(out: StaticSolution, tol: float, on_failure: str, t0: float) -> StaticSolution:
    out.stats["wall_time"] = time.perf_counter() - t0
    if out.status not in CONVERGED and out.status != ILL_POSED and on_failure == "raise":
        raise ConvergenceError(f"solve_static({out.risk!r}): not certified to tol={tol:g}: {out.message}",
                               status=out.status, solution=out)  # fmt: skip
    return out


def policy_grid(ssp: SSP, policy, *, cost_scale: float = 1.0, on_failure: str = "raise"):
    """The cost grid of ``ssp`` and ``policy`` on it: a :class:`StaticPolicy` keeps its own scale, a
    stationary policy (array of shape (S,)) becomes one on ``cost_scale``'s grid. What
    :func:`evaluate_static`, the rover's failure probability and :func:`ssprisk.simulate` of a
    budget-dependent policy build before :func:`ssprisk.static.distribution.cost_distribution`.

    Returns
    -------
    (CostGrid, StaticPolicy)
    """
    scale = policy.scale if isinstance(policy, StaticPolicy) else cost_scale
    grid = cost_grid(ssp, _expected(ssp, on_failure).J, scale)
    if not isinstance(policy, StaticPolicy):
        policy = StaticPolicy.stationary(ssp.check_policy(policy), grid.scale)
    return grid, policy


def evaluate_static(ssp: SSP, policy, risk: str, *, cost_scale: float = 1.0, tail_tol: float = 1e-13) -> StaticSolution:
    """The static risk of the total cost under a given policy: a stationary one (e.g. a nested-risk
    optimal policy, ``solve(ssp, "cvar:0.3").policy``) or a :class:`StaticPolicy`, from the exact
    distribution of its total cost.

    The value is exact up to the tail mass left out (``distribution.tail``, below ``tail_tol``);
    status ``"optimal"`` when that tail is below ``tail_tol``.
    """
    check_ssp(ssp)
    kind, eps = parse_static(risk)
    grid, policy = policy_grid(ssp, policy, cost_scale=cost_scale)
    dist = cost_distribution(ssp, grid, policy, tail_tol=tail_tol)
    value = dist.mean() if kind == "e" else dist.var(eps) if kind == "var" else dist.cvar(eps)
    status = OPTIMAL if dist.tail < tail_tol else OPTIMAL_INACCURATE
    spec = "e" if kind == "e" else f"{kind}:{eps:g}"
    threshold = np.nan if policy.is_stationary else policy.threshold / grid.scale
    msg = f"the policy's {spec} from its exact cost distribution (tail mass {dist.tail:.1e})"
    return StaticSolution(
        float(value), status, 0.0 if status == OPTIMAL else np.inf, threshold, policy, dist, spec, msg
    )
