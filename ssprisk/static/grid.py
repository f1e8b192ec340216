r"""The cost grid of static risk: integer step costs, the finite part, the budget's range.

Static VaR and CVaR are computed exactly on states augmented with the remaining budget
(:mod:`ssprisk.static.budget`). That needs every step cost :math:`c(s, a, s')` on a common
grid: integer multiples of :math:`1/\text{scale}` (``cost_scale``, default 1: integer costs).
On the grid a run's total cost takes integer values only, which is what makes the outer
minimum of the CVaR formula attained on integer thresholds (see
:func:`ssprisk.static.solve_static`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssprisk.model.mdp import SSP

__all__ = [
    "CostGrid",
    "cost_grid",
    "step_costs",
    "usable",
    "on_grid",
    "rounded_ssp",
    "budget_bytes",
    "MAX_BUDGET_BYTES",
]

#: The default cap on the memory of the budget tables (values and policies of every level).
MAX_BUDGET_BYTES = 4 * 2**30


@dataclass(frozen=True)
class CostGrid:
    """The integer step costs of an SSP, restricted to the actions a proper policy can use.

    Attributes
    ----------
    succ, prob : ndarray of shape (S, A, K)
        The padded kernel.
    steps : ndarray of int, shape (S, A, K)
        ``scale`` times the step cost of each atom, an integer (0 on null atoms).
    scale : float
        Costs are ``steps / scale``.
    allowed : ndarray of bool, shape (S, A)
        Available actions all of whose successors have a finite expected cost to the goal
        (the only ones a proper policy that reaches the goal with probability 1 can take).
    finite : ndarray of bool, shape (S,)
        States with a finite expected cost to the goal under some policy.
    free : bool
        Whether some allowed action has a zero-cost outcome that does not enter the goal
        (then every budget level is an SSP of its own).
    """

    succ: np.ndarray
    prob: np.ndarray
    steps: np.ndarray
    scale: float
    allowed: np.ndarray
    finite: np.ndarray
    free: bool


def step_costs(ssp: SSP) -> np.ndarray:
    """The cost of every atom, action cost plus outcome cost, shape (S, A, K) (a broadcast view
    without outcome costs)."""
    step = ssp.cost[:, :, None] + (0.0 if ssp.outcome_cost is None else ssp.outcome_cost)
    return np.broadcast_to(step, ssp.prob.shape)


def _scaled_units(ssp: SSP, cost_scale: float, rounding: str):
    """``(scaled, units, live)``: the atoms' costs times ``cost_scale`` (0 on null atoms), their grid
    units (``rint``, or rounded ``"down"``/``"up"``; products within 1e-12 of an integer count as
    on it), and the live atoms."""
    live = ssp.prob > 0
    scaled = np.where(live, step_costs(ssp) * cost_scale, 0.0)
    if rounding == "exact":
        return scaled, np.rint(scaled), live
    slack = 1e-12 * np.maximum(1.0, np.abs(scaled))
    return scaled, (np.floor(scaled + slack) if rounding == "down" else np.ceil(scaled - slack)), live


def cost_grid(ssp: SSP, J_E: np.ndarray, cost_scale: float = 1.0, rounding: str = "exact") -> CostGrid:
    """The :class:`CostGrid` of ``ssp``, given its expected costs to the goal ``J_E`` (shape (S,)).

    ``rounding="exact"`` requires every step cost times ``cost_scale`` to be an integer;
    ``"down"``/``"up"`` round each step cost down/up to the grid (the bracket of
    :func:`ssprisk.static.solve_static` for costs off any grid; products within 1e-12 of an
    integer count as on it).

    Raises
    ------
    ValueError
        When a step cost times ``cost_scale`` is not an integer (``"exact"``: naming the state,
        action and cost, with the remedy), or ``cost_scale`` is not a positive finite number.
    """
    if isinstance(cost_scale, bool) or not np.isfinite(cost_scale) or not cost_scale > 0:
        raise ValueError(f"cost_scale must be a positive finite number, got {cost_scale!r}")
    if rounding not in ("exact", "down", "up"):
        raise ValueError(f"rounding must be 'exact', 'down' or 'up', got {rounding!r}")
    succ, prob = ssp.succ, ssp.prob
    scaled, steps, live = _scaled_units(ssp, cost_scale, rounding)
    bad = live & (np.abs(scaled - steps) > 1e-9 * np.maximum(1.0, np.abs(scaled)))
    if rounding == "exact" and bad.any():
        s, a, k = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"static risk needs step costs on a common grid: cost_scale={cost_scale:g} times the cost "
            f"{step_costs(ssp)[s, a, k]:.17g} of state {s}, action {a} (to state {int(succ[s, a, k])}) is not an "
            "integer; "
            "pass cost_scale= such that every cost times it is an integer (for example 10 for costs in tenths), "
            "or, for solve_static, cost_scale=None: a certified bracket between the costs rounded down and up"
        )
    finite = np.isfinite(J_E)
    allowed = usable(ssp, J_E)
    zero_move = live & (steps == 0) & ~ssp.is_goal[succ] & allowed[:, :, None]
    zero_move[ssp.is_goal] = False
    return CostGrid(succ, prob, steps.astype(np.int64), float(cost_scale), allowed, finite, bool(zero_move.any()))


def on_grid(ssp: SSP, cost_scale: float = 1.0) -> bool:
    """Whether every step cost times ``cost_scale`` is an integer (to 1e-9, :func:`cost_grid`'s test)."""
    scaled, units, _ = _scaled_units(ssp, cost_scale, "exact")
    return bool(np.all(np.abs(scaled - units) <= 1e-9 * np.maximum(1.0, np.abs(scaled))))


def rounded_ssp(ssp: SSP, cost_scale: float, rounding: str) -> SSP:
    """``ssp`` with every step cost rounded ``"down"`` or ``"up"`` to the grid of ``cost_scale``
    (as outcome costs; the same transitions, goal and start)."""
    _, units, live = _scaled_units(ssp, cost_scale, rounding)
    return SSP(ssp.succ, ssp.prob, np.zeros(ssp.cost.shape), ssp.goals, ssp.start, available=ssp.available,
               outcome_cost=np.where(live, units / cost_scale, 0.0))  # fmt: skip


def usable(ssp: SSP, J_E: np.ndarray) -> np.ndarray:
    """The actions a proper policy can use (bool, shape (S, A)): available, at a state with a
    finite expected cost ``J_E``, all of whose successors have one too."""
    finite = np.isfinite(J_E)
    return ssp.available & np.all((ssp.prob <= 0) | finite[ssp.succ], axis=2) & finite[:, None]


def budget_bytes(levels: int, n_states: int, n_actions: int = 1, width: int = 1) -> int:
    """Bytes of the budget DP: the action table (one byte a state and level, two from 128
    actions on) and, per level, about ten float64 arrays of the padded kernel's size
    (``n_actions * width`` atoms a state) for its gathers."""
    per_action = 1 if n_actions <= 127 else 2
    return int(levels) * int(n_states) * per_action + 10 * 8 * int(n_states) * int(n_actions) * int(width)
