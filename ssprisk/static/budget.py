r"""Dynamic programs on states augmented with the remaining budget, level by level.

On the cost grid (:mod:`ssprisk.static.grid`) a step of cost :math:`c \ge 1` moves from budget
level :math:`b` to :math:`b - c`, a free step stays on level :math:`b`. So the levels are
solved in increasing order: level :math:`b` needs only levels below it, and itself through
the free steps. Without free steps a level is one vectorized Bellman step over all states;
with them it is an expected-cost SSP of its own (its exits carry the known values of the
lower levels), solved exactly by :func:`ssprisk.solve`, whose semantics (the minimum over
policies that leave the level with probability 1) are the ones static risk needs: a policy
that idles forever at cost 0 never reaches the goal.

Two tables are computed this way (:math:`C` the total cost still to come, from state
:math:`s`, policies history dependent):

* **shortfall** :math:`W_b(s) = \min_\pi \mathbb E[(C - b)^+]`, with :math:`W_b(s) =
  J_{\mathbb E}(s) - b` for :math:`b < 0` (the budget is spent: every further cost counts)
  and :math:`W_b(\text{goal}) = (-b)^+`. This is the inner problem of CVaR (Bäuerle & Ott,
  2011);
* **reach** :math:`R_b(s) = \max_\pi P(C \le b)`, with :math:`R_b = 0` for :math:`b < 0` and
  :math:`R_b(\text{goal}) = 1`: cost-bounded reachability, the problem of VaR.

Both satisfy :math:`X_b(s) = \text{opt}_a \sum_{s'} p(s' \mid s, a)\, X_{b - c(s,a,s')}(s')`
(a policy that is optimal for the remaining budget at every step is optimal: the budget
makes the problem Markov, Bäuerle & Ott 2011, Thm. 3).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ssprisk.api import solve
from ssprisk.errors import ConvergenceWarning
from ssprisk.model.mdp import SSP
from ssprisk.static.grid import CostGrid
from ssprisk.status import CONVERGED

__all__ = ["LevelTables", "shortfall_levels", "reach_levels"]


@dataclass(frozen=True)
class LevelTables:
    """The start state's values and every state's optimal action on budget levels ``0 .. n - 1``.

    Attributes
    ----------
    at_start : ndarray of shape (n_levels,)
        :math:`W_b(s_0)` or :math:`R_b(s_0)`; the other states' values are kept only for the
        levels still needed (the last ``max step cost + 1``), so memory is the action table's.
    actions : ndarray of int8 or int16, shape (n_levels, S)
        An optimal action on each level (0 on the goal and on infinite states).
    certified : bool
        Whether every level that was an SSP of its own was solved ``optimal`` (levels without
        free steps are exact Bellman steps, up to round-off).
    level_solves : int
        How many levels needed an SSP solve.
    level_error : float
        The sum over those levels of their certified absolute errors: the DP is monotone and
        nonexpansive in the values it reads, so this bounds their effect on every value.
    """

    at_start: np.ndarray
    actions: np.ndarray
    certified: bool
    level_solves: int
    level_error: float = 0.0


def shortfall_levels(grid: CostGrid, ssp: SSP, J_E: np.ndarray, n_levels: int, stop=None) -> LevelTables:
    r""":math:`W_b(s) = \min_\pi \mathbb E[(C - b)^+]` for :math:`b = 0, \dots, n_{levels} - 1`
    (``J_E`` in grid units), or fewer: ``stop(b, W_b(s_0))`` true ends the DP after level ``b``."""
    spent = np.where(np.isfinite(J_E), J_E, 0.0)[grid.succ]  # W_b(s') + b = J_E(s') once b < 0
    return _levels(grid, ssp, n_levels, spent=spent, slope=-1.0, maximize=False, stop=stop)


def reach_levels(grid: CostGrid, ssp: SSP, n_levels: int, stop=None) -> LevelTables:
    r""":math:`R_b(s) = \max_\pi P(C \le b)` for :math:`b = 0, \dots, n_{levels} - 1`, or fewer
    (``stop`` as for :func:`shortfall_levels`)."""
    return _levels(grid, ssp, n_levels, spent=np.zeros(grid.succ.shape), slope=0.0, maximize=True, stop=stop)


def _levels(grid: CostGrid, ssp: SSP, n_levels: int, *, spent, slope: float, maximize: bool, stop) -> LevelTables:
    """The level DP; an atom landing on level ``l < 0`` is worth ``spent + slope * l``."""
    from ssprisk.kernels.levels import level_step  # compiled: loads numba on first use

    S, A = ssp.n_states, ssp.n_actions
    goal_value = 1.0 if maximize else 0.0
    ring = int(grid.steps.max()) + 1  # a level needs the levels up to max step cost below it
    # the ring of levels' values, and two constant cells that the gathers of goal and free atoms read
    buffer = np.empty(ring * S + 2)
    buffer[-2:] = goal_value, 0.0
    values = buffer[: ring * S].reshape(ring, S)
    at_start = np.empty(n_levels)
    actions = np.zeros((n_levels, S), dtype=np.int8 if A <= 127 else np.int16)
    live = grid.prob > 0
    into_goal = ssp.is_goal[grid.succ]
    moving = live & ~((grid.steps == 0) & ~into_goal)  # atoms that leave the level (or end)
    weight = np.where(moving, grid.prob, 0.0)
    flat_values = buffer
    worst = -np.inf if maximize else np.inf
    certified, solves, error = True, 0, 0.0
    top = int(grid.steps.max())
    gather = {}  # from level `top` on no atom lands below 0: the gather indices repeat with period `ring`
    own = np.arange(weight.size).reshape(weight.shape)  # an early level's atoms read their own cell
    for b in range(n_levels):
        if b < top:
            target = b - grid.steps  # the level each atom lands on, (S, A, K)
            low = target < 0
            # (a free atom's gathered value is unused; so is the goal's, whose row may be unset yet)
            up = flat_values[np.where(low | ~moving, 0, target % ring) * S + grid.succ]
            known = np.where(low, spent + slope * target, np.where(into_goal, goal_value, up))
            known = np.where(moving, known, 0.0)  # free and null atoms: weight 0, and no NaN from unset rows
            read, index = known.reshape(-1), own
        else:  # one gather: goal atoms read the goal's value, free and null atoms a 0
            r = b % ring
            if r not in gather:
                at = ((b - grid.steps) % ring) * S + grid.succ
                gather[r] = np.where(~moving, ring * S + 1, np.where(into_goal, ring * S, at)).astype(np.int64)
            read, index = flat_values, gather[r]
        if grid.free:
            exit_part = (weight * read[index]).sum(axis=2)  # (S, A)
            # the level's own SSP: its policy, not an argmin of Q, which could pick a free cycle on a tie
            level, ok, err, act = _free_level(grid, ssp, exit_part, moving, maximize)
            level = np.where(grid.allowed, level, worst)
            certified &= ok
            error += err
            solves += 1
            val = level[np.arange(S), act]
        else:  # one Bellman step, compiled: the gather, the sum over the atoms and the argmin in one pass
            val, act = level_step(read, index, weight, grid.allowed, worst, maximize)
        val = np.where(grid.finite, val, 0.0 if maximize else np.inf)
        val[ssp.is_goal] = goal_value
        act[ssp.is_goal | ~grid.finite] = 0
        values[b % ring], actions[b] = val, act
        at_start[b] = val[ssp.start]
        if stop is not None and stop(b, at_start[b]):
            return LevelTables(at_start[: b + 1].copy(), actions[: b + 1].copy(), certified, solves, error)
    return LevelTables(at_start, actions, certified, solves, error)


def _free_level(grid: CostGrid, ssp: SSP, exit_part: np.ndarray, moving: np.ndarray, maximize: bool):
    """Q-values (S, A) of a level with free steps: the expected-cost SSP whose free atoms stay on
    the level and whose other atoms exit with their known values (for ``maximize``, the loss
    ``1 - R`` is minimized instead); returns (Q, whether the solve was certified, its absolute
    error, the solver's policy, which leaves the level with probability 1)."""
    S, A, K = grid.succ.shape
    exit_state = S  # one extra absorbing state collects every exit
    succ = np.where(moving, exit_state, grid.succ)
    prob = grid.prob.copy()
    exit_mass = (grid.prob * moving).sum(axis=2)
    cost = (exit_mass - exit_part) if maximize else exit_part  # loss 1 - R of the exits, or W
    cost = np.where(grid.allowed, np.maximum(cost, 0.0), 0.0)
    goal = ssp.is_goal | ~grid.finite  # infinite states are never entered by allowed actions
    succ = np.concatenate([succ, np.full((1, A, K), exit_state)], axis=0)
    prob = np.concatenate([prob, np.zeros((1, A, K))], axis=0)
    prob[exit_state, :, 0] = 1.0
    succ[: goal.size][goal] = np.flatnonzero(goal)[:, None, None]  # goal rows: absorbing, free
    prob[: goal.size][goal] = 0.0
    prob[np.flatnonzero(goal), :, 0] = 1.0
    cost = np.concatenate([np.where(goal[:, None], 0.0, cost), np.zeros((1, A))], axis=0)
    available = np.concatenate([grid.allowed | goal[:, None], np.ones((1, A), bool)], axis=0)
    level = SSP(succ, prob, cost, goal=[*np.flatnonzero(goal), exit_state], start=int(ssp.start),
                available=available)  # fmt: skip
    with warnings.catch_warnings():  # zero-cost wandering inside a level is expected
        warnings.simplefilter("ignore", ConvergenceWarning)
        sol = solve(level, "e", on_failure="return")
    J = np.where(np.isfinite(sol.J), sol.J, 0.0)
    # Q(s, a) = exit cost + the level's value at the free successors
    stay = np.where(moving, 0.0, grid.prob * J[:S][grid.succ]).sum(axis=2)
    Q = cost[:S] + stay
    total = exit_mass + (grid.prob * ~moving).sum(axis=2)  # 1 on available actions
    error = float(sol.stats.error_bound) * float(np.max(np.abs(J), initial=0.0))  # absolute, on this level
    # the solver's policy is robustly proper: it leaves the level with probability 1
    return (total - Q if maximize else Q), sol.status in CONVERGED, error, sol.policy[:S].copy()
