"""Small SSPs with known answers, and a generator of random well-posed SSPs.

These are the test beds of the notebooks, the tests and the benchmarks.
"""

from __future__ import annotations

import numpy as np

from ssprisk.model.mdp import SSP

__all__ = ["one_state_example", "chain_ssp", "deterministic_ssp", "random_ssp"]


def one_state_example(*, p_loop: float = 0.5, cost: float = 1.0) -> SSP:
    r"""The one-state counterexample to Proposition 2.

    State 0 pays ``cost`` and stays with probability ``p_loop``, else moves to the goal
    (state 1). Assumption 1 holds with :math:`\tau = 1` and :math:`p = p_{loop}`, so the
    paper's bound is :math:`c/(1-p_{loop})`, which is exactly the expected cost. The nested
    :math:`\mathrm{CVaR}_\varepsilon` value solves :math:`J = c + J\min(1, p_{loop}/\varepsilon)`:
    :math:`J = c/(1 - p_{loop}/\varepsilon)` for :math:`\varepsilon > p_{loop}`, and
    :math:`+\infty` for :math:`\varepsilon \le p_{loop}`.
    """
    if not 0.0 <= p_loop < 1.0:
        raise ValueError(f"p_loop must lie in [0, 1), got {p_loop!r}")
    P = np.array([[[p_loop, 1.0 - p_loop], [0.0, 1.0]]])
    return SSP.from_dense(P, [[float(cost)], [0.0]], goal=1, start=0)


def chain_ssp(n: int, p_forward: float, *, cost: float = 1.0) -> SSP:
    r"""A chain :math:`0 \to 1 \to \dots \to n` (goal ``n``) with one action.

    From each state the process moves forward with probability ``p_forward`` and stays
    otherwise, so the expected hitting time of the goal from state ``i`` is
    :math:`(n - i)/p_{forward}` and the expected cost is ``cost`` times that.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 0.0 < p_forward <= 1.0:
        raise ValueError(f"p_forward must lie in (0, 1], got {p_forward!r}")
    S = n + 1
    succ = np.zeros((S, 1, 2), dtype=np.int64)
    prob = np.zeros((S, 1, 2))
    idx = np.arange(S)
    succ[:, 0, 0] = np.minimum(idx + 1, n)
    succ[:, 0, 1] = idx
    prob[:, 0, 0] = p_forward
    prob[:, 0, 1] = 1.0 - p_forward
    prob[n, 0] = [1.0, 0.0]
    c = np.full(S, float(cost))
    c[n] = 0.0
    return SSP(succ, prob, c, goal=n, start=0)


def deterministic_ssp(n_states: int, n_actions: int, *, seed: int, max_cost: float = 5.0) -> SSP:
    """A random deterministic SSP (every action has one successor); goal ``n_states - 1``.

    Every state's action 0 moves one step closer to the goal (state ``s+1``), so all values
    are finite; the other actions jump to random states. Costs are uniform in
    ``[0.1, max_cost]``. Under every risk measure its value is the shortest-path distance.
    """
    rng = np.random.default_rng(seed)
    S, A = n_states, n_actions
    succ = rng.integers(0, S, size=(S, A, 1))
    succ[:, 0, 0] = np.minimum(np.arange(S) + 1, S - 1)
    succ[S - 1] = S - 1
    cost = rng.uniform(0.1, max_cost, size=(S, A))
    cost[S - 1] = 0.0
    return SSP(succ, np.ones((S, A, 1)), cost, goal=S - 1, start=0)


def random_ssp(
    n_states: int,
    n_actions: int = 3,
    n_successors: int = 4,
    *,
    seed: int,
    progress: tuple[float, float] = (0.75, 1.0),
    cost_range: tuple[float, float] = (0.5, 5.0),
) -> SSP:
    r"""A random transient SSP that is well posed for every CVaR/EVaR with :math:`\varepsilon > 1 - \min(progress)`.

    States are ordered; the goal is ``n_states - 1`` and the start 0. Each state-action pair
    sends a mass drawn uniformly from ``progress`` to random *later* states (closer to the
    goal in the order) and the rest to arbitrary states. Because the forward mass exceeds
    :math:`1 - \varepsilon`, the robust attractor of :func:`ssprisk.robust_certificate`
    covers every state, so the nested values are finite.

    Parameters
    ----------
    n_states, n_actions, n_successors : int
    seed : int
        Seed of ``np.random.default_rng``.
    progress : (float, float)
        Range of the forward mass of each pair.
    cost_range : (float, float)
        Range of the (positive) costs.
    """
    if n_states < 2:
        raise ValueError("n_states must be >= 2")
    rng = np.random.default_rng(seed)
    S, A, K = n_states, n_actions, max(2, n_successors)
    s_idx = np.arange(S)[:, None, None]
    lo = np.minimum(s_idx + 1, S - 1)
    fwd = lo + np.floor(rng.random((S, A, K - 1)) * (S - lo)).astype(np.int64)
    any_ = rng.integers(0, S, size=(S, A, 1))
    succ = np.concatenate([fwd, any_], axis=-1)
    w = rng.dirichlet(np.ones(K - 1), size=(S, A))
    m = rng.uniform(*progress, size=(S, A, 1))
    prob = np.concatenate([w * m, 1.0 - m], axis=-1)
    succ[S - 1] = S - 1
    prob[S - 1] = 0.0
    prob[S - 1, :, 0] = 1.0
    cost = rng.uniform(*cost_range, size=(S, A))
    cost[S - 1] = 0.0
    return SSP(succ, prob, cost, goal=S - 1, start=0)
