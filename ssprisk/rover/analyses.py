r"""The rover-only analyses: exact failure probability, collision floor, worst-case chain.

Each needs a :class:`~ssprisk.rover.grid.RoverGrid` (its obstacles and blocked moves); the
generic Monte Carlo and hitting probabilities they build on are in :mod:`ssprisk.montecarlo`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ssprisk.api import solve
from ssprisk.errors import ConvergenceWarning
from ssprisk.model.mdp import SSP
from ssprisk.montecarlo import hitting_probability
from ssprisk.operators.graph import attractor, graph_escape
from ssprisk.operators.linalg import AbsorbingSolver, restricted_system
from ssprisk.risk import Expectation
from ssprisk.rover.grid import RoverGrid
from ssprisk.rover.gridworld import step_targets
from ssprisk.solvers.certification import evaluate_policy
from ssprisk.static.distribution import cost_distribution, policy_grid

__all__ = [
    "exact_failure_probability",
    "static_failure_probability",
    "CollisionFloor",
    "collision_floor",
    "WorstCaseChain",
    "worst_case_chain",
]


def exact_failure_probability(grid: RoverGrid, policy, obstacle_map=None) -> float:
    """Probability that the policy's run, started at the start cell, collides before the goal.

    A collision is entering an obstacle of the map, or (``obstacle_mode="wall"``) a blocked
    move (:attr:`ssprisk.rover.RoverGrid.bumps`).

    Parameters
    ----------
    grid : RoverGrid
    policy : array_like of int, shape (S,)
    obstacle_map : ndarray of bool, shape (S,), optional
        The realized obstacles (default: the nominal map).
    """
    ssp = grid.ssp
    pol = ssp.check_policy(policy)
    blocked = grid.obstacle_mask() if obstacle_map is None else np.asarray(obstacle_map, dtype=bool)
    if blocked.shape != (ssp.n_states,):
        raise ValueError(f"obstacle_map must have shape ({ssp.n_states},)")
    return float(hitting_probability(ssp, pol, blocked, bumps=grid.bumps)[ssp.start])


def static_failure_probability(grid: RoverGrid, policy, obstacle_map=None, *, cost_scale: float = 1.0) -> float:
    """:func:`exact_failure_probability` of a budget-dependent policy (a
    :class:`~ssprisk.static.StaticPolicy`, e.g. ``solve_static(grid.ssp, "cvar:0.3").policy``, on
    its own cost scale; ``cost_scale`` is for a stationary policy).

    The run is followed on (state, cost so far) by :func:`ssprisk.static.distribution.cost_distribution`,
    which ends it at the first collision (entering an obstacle of the map, or a blocked move of
    :attr:`RoverGrid.bumps`); the probability of those ends is the failure probability. A
    stationary policy gives :func:`exact_failure_probability`'s value (tested).
    """
    ssp = grid.ssp
    blocked = grid.obstacle_mask() if obstacle_map is None else np.asarray(obstacle_map, dtype=bool)
    if blocked.shape != (ssp.n_states,):
        raise ValueError(f"obstacle_map must have shape ({ssp.n_states},)")
    costs, policy = policy_grid(ssp, policy, cost_scale=cost_scale)
    dist = cost_distribution(ssp, costs, policy, fail_states=blocked, fail_atoms=grid.bumps)
    return float(dist.failure)


@dataclass(frozen=True)
class CollisionFloor:
    """The least collision probability any terminating policy can reach on a map.

    Attributes
    ----------
    probability : float
        :math:`\\min_\\mu P_\\mu(\\text{collision before the goal})` from the start, over the
        policies that reach the goal or collide with probability 1, evaluated exactly (an
        absorbing-chain solve) for :attr:`policy`.
    policy : ndarray of int, shape (S,)
        A policy attaining it.
    certified : bool
        True when (1) every policy terminates (no end component avoids the goal and the
        obstacles, checked on the graph), so the minimum-reachability Bellman equation has a
        unique fixed point, and (2) the exact probabilities of :attr:`policy` satisfy it to
        :attr:`residual` <= 1e-12. Without (1) a policy that wanders forever can collide less
        often; the floor is then over the terminating policies only.
    residual : float
        The Bellman residual of the exact probabilities.
    solution : Solution
        The solve of the floor SSP (costs: 1 for a collision, 0 otherwise).
    """

    probability: float
    policy: np.ndarray = field(repr=False)
    certified: bool
    residual: float
    solution: object = field(repr=False)


def _floor_ssp(grid: RoverGrid, blocked: np.ndarray) -> SSP:
    """The grid's dynamics with a collision moving to the goal at cost 1 and every other step free."""
    ssp = grid.ssp
    succ, prob = ssp.succ, ssp.prob
    hit = blocked[succ] & (prob > 0) & ~blocked[:, None, None]
    if grid.bumps is not None:
        hit |= grid.bumps
    succ = np.where(hit, grid.goal_state, succ)
    succ[blocked] = grid.goal_state  # an obstacle state is a collision that has happened
    cost = np.zeros((ssp.n_states, ssp.n_actions))
    return SSP(succ, prob, cost, goal=grid.goal_state, start=ssp.start, outcome_cost=np.where(hit, 1.0, 0.0))


def collision_floor(grid: RoverGrid, obstacle_map=None) -> CollisionFloor:
    r"""The lowest probability of colliding before the goal that any policy reaches (the floor).

    On the map (default: the nominal one) a collision is entering an obstacle (or, with
    ``obstacle_mode="wall"``, a blocked move). The floor is the risk-neutral value of an SSP
    in which a collision costs 1 and ends the run and nothing else costs anything:
    :math:`J^*(s_0) = \min_\mu P_\mu(\text{collision})` over the terminating policies. A
    policy's *headroom* is its failure rate minus the floor: no risk measure can lower the
    failure rate below the floor, so a map without headroom cannot show failure rates that
    fall with risk aversion.

    Parameters
    ----------
    grid : RoverGrid
    obstacle_map : ndarray of bool, shape (S,), optional
        A realized map. The dynamics stay the grid's own (its nominal obstacle cells keep the
        rules of its ``obstacle_mode``); only the cells of this map count as collisions.

    Returns
    -------
    CollisionFloor

    Examples
    --------
    A 1x3 corridor whose middle cell is an obstacle: every path crosses it, so the floor is 1.

    >>> from ssprisk.rover.grid import RoverGrid
    >>> collision_floor(RoverGrid(1, 3, obstacles=[(0, 1)], slip=0.1)).probability
    1.0
    """
    from_map = grid.obstacle_mask() if obstacle_map is None else np.asarray(obstacle_map, dtype=bool)
    if from_map.shape != (grid.n_states,):
        raise ValueError(f"obstacle_map must be a boolean mask of shape ({grid.n_states},), got {from_map.shape}")
    if from_map[[grid.start_state, grid.goal_state]].any():
        raise ValueError("obstacle_map may not put an obstacle on the start or the goal cell")
    floor = _floor_ssp(grid, from_map)
    with warnings.catch_warnings():  # zero-cost wandering is expected here: only collisions cost
        warnings.simplefilter("ignore", ConvergenceWarning)
        sol = solve(floor, Expectation(), on_failure="return")
    pol = np.where(sol.policy >= 0, sol.policy, 0)
    x = hitting_probability(grid.ssp, pol, from_map, bumps=grid.bumps)
    x[grid.goal_state] = 0.0
    tc = floor.outcome_cost
    q = (floor.prob * (tc + np.where(tc > 0, 0.0, x[floor.succ]))).sum(axis=2)  # (S, A)
    residual = float(np.abs(q.min(axis=1) - x)[~floor.is_goal & ~from_map].max(initial=0.0))
    terminating = bool(np.all(attractor(floor, graph_escape(floor), mode="all").layer_of >= 0))
    return CollisionFloor(float(x[grid.start_state]), pol, terminating and residual <= 1e-12, residual, sol)


@dataclass(frozen=True)
class WorstCaseChain:
    """The chain that nested risk evaluates: a policy under its per-step worst-case kernels.

    Attributes
    ----------
    horizon : float
        Expected number of steps from the start to the goal under the worst-case kernels
        (the nominal expected length for E).
    effective_slip : float
        The occupancy-weighted probability of not moving to the intended cell under the
        worst-case kernels: :math:`\\sum_s x(s) (1 - q_s(\\text{intended}))/\\sum_s x(s)`, with
        :math:`x` the expected visits from the start. Obstacle cells of the ``"crash"`` and
        ``"reset"`` modes, which have no intended cell, are left out.
    occupancy : ndarray, shape (S,)
        :math:`x`, the expected visits of each state before the goal.
    """

    horizon: float
    effective_slip: float
    occupancy: np.ndarray = field(repr=False)


def worst_case_chain(grid: RoverGrid, risk, solution) -> WorstCaseChain:
    r"""The worst-case chain of a solved rover grid: its horizon and its effective slip.

    Nested risk is a robust MDP (:math:`J^* = \max_{q} \mathbb E_q[\text{total cost}]` with the
    maximizing kernel chosen at every step): :math:`q_s = \arg\max_{q \in \mathcal
    Q(p_s)} \langle q, c_s + J^* \rangle`, from :meth:`ssprisk.RiskMeasure.worst_case`. Its
    expected visits :math:`x` solve :math:`(I - Q)^\top x = e_{s_0}` on the transient states.
    Long horizons and an effective slip far above the nominal one are how risk aversion
    compounds: CVaR_0.3 turns a 10% slip into an effective 33%.

    Parameters
    ----------
    grid : RoverGrid
    risk : RiskMeasure
    solution : Solution
        ``solve(grid.ssp, risk)``, or a solution of another measure: then its policy is evaluated
        under ``risk`` first (the worst case of a policy is that of its own nested value under
        ``risk``); its values at the start must be finite.

    Returns
    -------
    WorstCaseChain
    """
    ssp = grid.ssp
    if not isinstance(risk, Expectation) and solution.risk != risk:  # E's worst case is p, whatever J
        solution = evaluate_policy(ssp, risk, solution.policy)
    J = np.asarray(solution.J, dtype=float)
    if not np.isfinite(J[ssp.start]):
        raise ValueError("the value at the start is infinite: the worst-case chain never reaches the goal")
    pol = np.where(solution.policy >= 0, solution.policy, 0)
    succ, prob = ssp.policy_kernel(pol)
    tc = ssp.policy_outcome_cost(pol)
    finite = np.isfinite(J)
    v = np.where(finite, J, 0.0)[succ] + (0.0 if tc is None else tc)
    q = np.asarray(risk.worst_case(v, prob))
    unk = ~ssp.is_goal & finite
    idx, A = restricted_system(succ, q, unk)
    e = (idx == ssp.start).astype(float)
    x = np.zeros(ssp.n_states)
    x[idx] = AbsorbingSolver("direct").solve(A.T.tocsr(), e)
    intended = step_targets(grid.M, grid.N)[np.arange(ssp.n_states), pol]
    intended_mass = (q * (succ == intended[:, None])).sum(axis=1)
    counted = unk.copy()
    if grid.obstacle_mode in ("crash", "reset"):
        counted &= ~grid.obstacle_mask()
    w = x * counted
    eff = float((w * (1.0 - intended_mass)).sum() / w.sum()) if w.sum() > 0 else 0.0
    return WorstCaseChain(float(x.sum()), eff, x)
