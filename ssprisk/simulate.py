r"""Monte Carlo robustness test of a fixed policy on maps with uncertain obstacles.

The paper (Section VI) perturbs single-cell obstacles after the policies are computed and
counts, over 100 runs, how many runs end in a collision. Here:

* each run draws its own realized map (:meth:`ssprisk.rover.RoverGrid.sample_maps`);
* the rover follows the policy under the planning model's transition kernel;
* a run ends at the goal (success), when it *enters* a cell that is an obstacle in its
  realized map (collision, a failure), or at the step cap (a time-out, reported apart);
* all runs advance together, vectorized over runs.

**Exact failure probability per map.** With the collision cells made absorbing, the
policy's chain is an absorbing Markov chain; the probability of absorption in a collision
before the goal solves the sparse system :math:`(I - P_{TT})\,x = P_{TC}\mathbf 1`
over the transient (free, non-goal) cells. Averaging it over sampled maps is a
Rao-Blackwellized estimate of the failure rate, with a much smaller variance than the
plain count (it removes the dynamics' randomness and keeps only the maps'). It ignores the
step cap, i.e. it is the probability over an unbounded horizon.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field

import numpy as np

from .api import solve
from .errors import ConvergenceWarning
from .graph import attractor, graph_escape, reachers
from .gridworld import step_targets
from .linalg import AbsorbingSolver, restricted_system
from .mdp import SSP
from .progress import bar, check_progress
from .risk import Expectation
from .rover import RoverGrid

__all__ = [
    "MonteCarloResult",
    "simulate",
    "exact_failure_probability",
    "wilson_interval",
    "memory_estimate",
    "CollisionFloor",
    "collision_floor",
    "WorstCaseChain",
    "worst_case_chain",
]


def wilson_interval(k: int, n: int, *, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``k / n`` (95% by default)."""
    if n <= 0:
        raise ValueError("n must be positive")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)  # exact ends, free of round-off
    return lo, hi


@dataclass(frozen=True)
class MonteCarloResult:
    """Outcome of :func:`simulate`.

    Attributes
    ----------
    n_runs : int
    failure_rate : float
        Fraction of runs that ended in a collision.
    ci : (float, float)
        95% Wilson interval of the failure rate.
    timeout_rate : float
        Fraction of runs stopped by the step cap.
    exact_failure : float
        Rao-Blackwellized estimate: the mean, over the runs' realized maps, of the exact
        failure probability (``nan`` if not computed).
    exact_failure_se : float
        Its standard error over the maps.
    costs, lengths : ndarray of shape (n_runs,)
        Accumulated planning cost and number of steps of each run.
    outcome : ndarray of int8, shape (n_runs,)
        1 success, -1 collision (failure), 0 time-out.
    goal_rate, goal_ci : float, (float, float)
        Fraction of runs that reached the goal, and its 95% Wilson interval.
    timeout_ci : (float, float)
        95% Wilson interval of the time-out rate.
    exact_goal : float
        On an SSP: the exact probability of reaching the goal before a failure (``nan`` for
        a rover, or if not computed).
    """

    n_runs: int
    failure_rate: float
    ci: tuple
    timeout_rate: float
    exact_failure: float
    exact_failure_se: float
    costs: np.ndarray = field(repr=False)
    lengths: np.ndarray = field(repr=False)
    outcome: np.ndarray = field(repr=False)
    goal_rate: float = float("nan")
    goal_ci: tuple = (float("nan"), float("nan"))
    timeout_ci: tuple = (float("nan"), float("nan"))
    exact_goal: float = float("nan")

    @property
    def n_failures(self) -> int:
        return int((self.outcome == -1).sum())


def _policy_bumps(bumps, policy) -> np.ndarray | None:
    return None if bumps is None else bumps[np.arange(bumps.shape[0]), policy]


def _absorbing_failure(ssp, policy: np.ndarray, blocked: np.ndarray, others=None, bumps=None) -> np.ndarray:
    r"""Probability, from every state, of entering ``blocked`` (or taking a ``bumps`` outcome,
    shape (S, A, K)) before the goal (and ``others``, further absorbing states): an
    absorbing-chain solve :math:`h = \sum_k p_k (f_k + (1 - f_k) h(s'_k))`."""
    S = ssp.n_states
    succ, prob = ssp.policy_kernel(policy)
    stop = ssp.is_goal if others is None else (ssp.is_goal | others) & ~blocked
    edge = _policy_bumps(bumps, policy)
    fails = blocked[succ] if edge is None else blocked[succ] | edge  # (S, K): outcomes that fail
    # a failing outcome ends the run: it leaves the chain instead of continuing to its successor
    cont = np.where(fails & ~blocked[succ], 0.0, prob)
    # States that reach neither the goal nor a collision loop forever (time-outs): their failure
    # probability is 0, and leaving them in would make the system singular.
    trans = ~blocked & ~stop
    now = (prob * fails).sum(axis=1) > 0
    trans &= reachers(succ, cont, trans, blocked | stop | (now & trans)) | now
    idx, A = restricted_system(succ, cont, trans)
    b = (prob[idx] * fails[idx]).sum(axis=1)
    x = np.zeros(S)
    x[blocked] = 1.0
    if idx.size:
        x[idx] = np.clip(AbsorbingSolver("direct").solve(A, b), 0.0, 1.0)
    return x


def exact_failure_probability(grid: RoverGrid, policy, obstacle_map=None) -> float:
    """Probability that the policy's run, started at the start cell, collides before the goal.

    A collision is entering an obstacle of the map, or (``obstacle_mode="wall"``) a blocked
    move (:attr:`ssprisk.RoverGrid.bumps`).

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
    return float(_absorbing_failure(ssp, pol, blocked, bumps=grid.bumps)[ssp.start])


def memory_estimate(n_states: int, runs: int, *, maps: bool = True) -> int:
    """Bytes that :func:`simulate` takes at its peak for ``runs`` runs on ``n_states`` states.

    All runs advance together: per run about 150 bytes of state, cost, length and sampling
    arrays, and with sampled obstacle maps (a :class:`~ssprisk.RoverGrid`) the (runs, S)
    boolean maps and the copies ``numpy.unique`` makes of them for the exact rate, about 3
    bytes per state. Used to refuse a request that cannot fit before allocating it.

    >>> memory_estimate(200, 10**6) / 1e6
    750.0
    """
    return int(runs) * (150 + (3 * int(n_states) if maps else 0))


def _count(x, name: str) -> int:
    """A positive integer option (bools, floats and infinities are rejected by name)."""
    if isinstance(x, bool | np.bool_) or not isinstance(x, numbers.Integral):
        hint = (
            " (a finite step cap is required: runs that never end cannot be simulated)" if name == "max_steps" else ""
        )
        raise TypeError(f"{name} must be a positive integer, got {x!r}{hint}")
    if int(x) < 1:
        raise ValueError(f"{name} must be >= 1, got {x!r}")
    return int(x)


def simulate(
    model: RoverGrid | SSP,
    policy,
    *,
    runs: int = 10_000,
    seed: int = 0,
    max_steps: int | None = None,
    exact: bool = True,
    failure=None,
    progress: bool | None = None,
) -> MonteCarloResult:
    """Monte Carlo of a fixed policy: on randomly perturbed rover maps, or on any SSP.

    Parameters
    ----------
    model : RoverGrid or SSP
        A :class:`~ssprisk.rover.RoverGrid` runs the paper's robustness test (each run draws
        its own realized map, and entering one of its obstacles is a collision); any other
        :class:`~ssprisk.SSP` is rolled out as it is, with ``failure`` states.
    policy : array_like of int, shape (S,)
    runs : int, optional
        Number of runs (default 10,000; the paper used 100).
    seed : int, optional
        Seed of ``np.random.default_rng`` for the maps and the dynamics.
    max_steps : int, optional
        Step cap (default ``20 * n_states``); ``inf`` is rejected (a run that never ends
        cannot be simulated), and on an SSP a run that enters states from which neither the
        goal nor a failure can be reached is stopped there and counted as a time-out.
    exact : bool, optional
        Also compute the exact hitting probabilities (absorbing-chain solves): for a rover
        the Rao-Blackwellized failure rate over the runs' maps.
    failure : array_like of bool, shape (S,), or of int, optional
        Failure states of an SSP (absorbing for the rollout); not for a RoverGrid.
    progress : None, True or False, optional
        A tqdm bar over the finished runs: None (default) only when stderr is a terminal
        (see :mod:`ssprisk.progress`).

    Returns
    -------
    MonteCarloResult
    """
    if isinstance(model, RoverGrid):
        if failure is not None:
            raise ValueError("failure states are the realized obstacles of a RoverGrid; pass failure= for an SSP only")
        ssp, maps_of, bumps = model.ssp, model.sample_maps, model.bumps
    elif isinstance(model, SSP):
        ssp, maps_of, bumps = model, None, None
    else:
        raise TypeError(f"model must be a RoverGrid or an SSP, got {type(model).__name__}")
    pol = ssp.check_policy(policy)
    runs = _count(runs, "runs")
    check_progress(progress)
    max_steps = 20 * ssp.n_states if max_steps is None else _count(max_steps, "max_steps")
    rng = np.random.default_rng(seed)
    fail = _failure_mask(ssp, failure)
    maps = maps_of(runs, rng) if maps_of is not None else None
    edges = _policy_bumps(bumps, pol)
    outcome, costs, lengths = _rollouts(ssp, pol, runs, rng, max_steps, maps, fail, progress, edges)
    n_fail, n_goal = int((outcome == -1).sum()), int((outcome == 1).sum())
    ex, ex_se, ex_goal = float("nan"), float("nan"), float("nan")
    if exact and maps is not None:
        keys, inverse = np.unique(maps, axis=0, return_inverse=True)
        per_map = np.array([_absorbing_failure(ssp, pol, m, bumps=bumps)[ssp.start] for m in keys])
        vals = per_map[inverse.ravel()]
        ex = float(vals.mean())
        ex_se = float(vals.std(ddof=1) / math.sqrt(runs)) if runs > 1 else float("nan")
    elif exact:
        ex, ex_se = float(_absorbing_failure(ssp, pol, fail)[ssp.start]), 0.0
        ex_goal = float(_absorbing_failure(ssp, pol, ssp.is_goal.copy(), others=fail)[ssp.start])
    return MonteCarloResult(
        n_runs=runs,
        failure_rate=n_fail / runs,
        ci=wilson_interval(n_fail, runs),
        timeout_rate=float((outcome == 0).mean()),
        exact_failure=ex,
        exact_failure_se=ex_se,
        costs=costs,
        lengths=lengths,
        outcome=outcome,
        goal_rate=n_goal / runs,
        goal_ci=wilson_interval(n_goal, runs),
        timeout_ci=wilson_interval(runs - n_goal - n_fail, runs),
        exact_goal=ex_goal,
    )


def _failure_mask(ssp: SSP, failure) -> np.ndarray:
    fail = np.zeros(ssp.n_states, dtype=bool)
    if failure is None:
        return fail
    f = np.asarray(failure)
    if f.dtype == bool:
        if f.shape != (ssp.n_states,):
            raise ValueError(f"failure must be a mask of shape ({ssp.n_states},) or state indices, got shape {f.shape}")
        fail[:] = f
    else:
        if f.size and (f.min() < 0 or f.max() >= ssp.n_states):
            raise ValueError(f"failure states must lie in [0, {ssp.n_states}), got {f.tolist()}")
        fail[f.astype(np.int64)] = True
    if (fail & ssp.is_goal).any():
        raise ValueError("a failure state cannot be a goal state")
    return fail


def _rollouts(ssp: SSP, pol, runs, rng, max_steps, maps, fail, progress, edges=None):
    """All runs advance together; returns (outcome, costs, lengths)."""
    succ, prob = ssp.policy_kernel(pol)
    tc = ssp.policy_outcome_cost(pol)
    cum = np.cumsum(prob, axis=1)
    cum[:, -1] = 1.0  # guard against round-off
    cost = ssp.cost[np.arange(ssp.n_states), pol]
    # on an SSP, states that reach neither the goal nor a failure would loop until the cap
    stuck = None if maps is not None else ~reachers(succ, prob, ~(fail | ssp.is_goal), fail | ssp.is_goal)
    state = np.full(runs, ssp.start, dtype=np.int64)
    outcome = np.zeros(runs, dtype=np.int8)
    costs = np.zeros(runs)
    lengths = np.zeros(runs, dtype=np.int64)
    active = np.arange(runs)
    pbar = bar(total=runs, desc="Monte Carlo", unit="run", progress=progress)
    if stuck is not None and stuck[ssp.start]:
        active = active[:0]  # the policy never leaves the start's closed class
    for _ in range(max_steps):
        if active.size == 0:
            break
        s = state[active]
        costs[active] += cost[s]
        lengths[active] += 1
        u = rng.random(active.size)
        k = (u[:, None] > cum[s]).sum(axis=1)
        if tc is not None:
            costs[active] += tc[s, k]
        nxt = succ[s, k]
        state[active] = nxt
        hit = maps[active, nxt] if maps is not None else fail[nxt]
        if edges is not None:  # a blocked move ("wall" obstacles) is a collision too
            hit = hit | edges[s, k]
        done_goal = ssp.is_goal[nxt]
        outcome[active[hit]] = -1
        outcome[active[done_goal & ~hit]] = 1
        finished = hit | done_goal
        if stuck is not None:
            finished |= stuck[nxt]
        pbar.update(int(finished.sum()))
        active = active[~finished]
    pbar.close()
    return outcome, costs, lengths


# ------------------------------------------------------------------------------ failure analysis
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

    >>> from ssprisk.rover import RoverGrid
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
    x = _absorbing_failure(grid.ssp, pol, from_map, bumps=grid.bumps)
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
        ``solve(grid.ssp, risk)``; its values at the start must be finite.

    Returns
    -------
    WorstCaseChain
    """
    ssp = grid.ssp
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
