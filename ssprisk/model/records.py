"""Transition records (s, a, s', p, cost[, terminal]) to the arrays of an SSP, with labels.

The layer below :meth:`ssprisk.SSP.from_transitions`: states and actions may be any hashable
labels; records of the same (s, a, s', cost) are summed; a *terminal* record ends the episode
with its cost (its successor becomes a terminal goal state, ``TERMINAL``); costs that depend on
the outcome become outcome costs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssprisk.errors import InvalidSSPError

__all__ = ["TERMINAL", "TransitionArrays", "transition_arrays"]

#: The label of the goal state that terminal transitions lead to.
TERMINAL = "⊤terminal"
_FIELDS = ("state", "action", "next_state", "prob", "cost", "terminal")


@dataclass(frozen=True)
class TransitionArrays:
    """The padded arrays of :class:`ssprisk.SSP` built from records, with the labels."""

    succ: np.ndarray
    prob: np.ndarray
    cost: np.ndarray
    outcome_cost: np.ndarray | None
    available: np.ndarray
    goal: np.ndarray
    start: int
    state_labels: tuple
    action_labels: tuple


def _rows(records) -> list[tuple]:
    """Records as a list of 6-tuples, from tuples, a numpy structured array or a DataFrame."""
    columns = getattr(records, "columns", None)
    names = getattr(getattr(records, "dtype", None), "names", None)
    if columns is not None or names is not None:  # pandas DataFrame or structured array
        have = list(columns if columns is not None else names)
        missing = [f for f in _FIELDS[:5] if f not in have]
        if missing:
            raise InvalidSSPError(f"records need the columns {list(_FIELDS[:5])} (and optionally 'terminal'); "
                                  f"missing {missing}")  # fmt: skip
        cols = [records[f] for f in _FIELDS[:5]] + [
            records["terminal"] if "terminal" in have else [False] * len(records)
        ]
        return [tuple(r) for r in zip(*cols, strict=True)]
    out = []
    for i, r in enumerate(records):
        r = tuple(r)
        if len(r) not in (5, 6):
            raise InvalidSSPError(f"record {i} has {len(r)} fields; expected (s, a, s', p, cost[, terminal])")
        out.append(r if len(r) == 6 else (*r, False))
    return out


def transition_arrays(records, *, start, goal=None) -> TransitionArrays:
    """Build the padded arrays (see :meth:`ssprisk.SSP.from_transitions` for the semantics)."""
    rows = _rows(records)
    if not rows:
        raise InvalidSSPError("records is empty: an SSP needs at least one transition")
    goals = set() if goal is None else set(goal if isinstance(goal, list | tuple | set | np.ndarray) else [goal])
    states = list(dict.fromkeys([r[0] for r in rows] + [r[2] for r in rows if not bool(r[5])] + sorted(goals, key=str)))
    if any(bool(r[5]) for r in rows):
        states.append(TERMINAL)
        goals.add(TERMINAL)
    if not goals:
        raise InvalidSSPError("no goal: give goal=... or mark the transitions that end an episode terminal")
    actions = list(dict.fromkeys(r[1] for r in rows))
    sid = {s: i for i, s in enumerate(states)}
    aid = {a: i for i, a in enumerate(actions)}
    if start not in sid:
        raise InvalidSSPError(f"start state {start!r} does not appear in the records")
    outcomes: dict[tuple[int, int], dict[tuple[int, float], float]] = {}
    for i, (s, a, s2, p, c, term) in enumerate(rows):
        p, c = float(p), float(c)
        if not (np.isfinite(p) and p >= 0) or not (np.isfinite(c) and c >= 0):
            raise InvalidSSPError(
                f"record {i} ({s!r}, {a!r}, {s2!r}): probability {p} and cost {c} must be finite and >= 0"
            )
        if sid[s] in {sid[g] for g in goals}:
            continue  # goals absorb at no cost: their records are ignored
        key = (sid[TERMINAL] if term else sid[s2], c)
        row = outcomes.setdefault((sid[s], aid[a]), {})
        row[key] = row.get(key, 0.0) + p
    S, A = len(states), len(actions)
    K = max(1, max((len(o) for o in outcomes.values()), default=1))
    succ = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K)).copy()
    prob, tcost = np.zeros((S, A, K)), np.zeros((S, A, K))
    cost, available = np.zeros((S, A)), np.zeros((S, A), dtype=bool)
    for (s, a), row in outcomes.items():
        total = sum(row.values())
        if abs(total - 1.0) > 1e-9:
            raise InvalidSSPError(
                f"the transitions of state {states[s]!r}, action {actions[a]!r} sum to {total:.12g}, not 1"
            )
        c_min = min(c for _, c in row)
        cost[s, a], available[s, a] = c_min, True
        for k, ((t, c), p) in enumerate(sorted(row.items())):
            succ[s, a, k], prob[s, a, k], tcost[s, a, k] = t, p, c - c_min
    goal_idx = np.array(sorted(sid[g] for g in goals if g in sid), dtype=np.int64)
    for g in goal_idx:  # absorbing, cost-free, one action
        succ[g], prob[g], cost[g], tcost[g], available[g] = g, 0.0, 0.0, 0.0, False
        prob[g, 0, 0], available[g, 0] = 1.0, True
    dead = [states[s] for s in range(S) if not available[s].any()]
    if dead:
        raise InvalidSSPError(f"state(s) {dead[:5]} have no outgoing transitions: declare them goals (goal=...) "
                              "or mark the transitions into them terminal")  # fmt: skip
    return TransitionArrays(succ, prob, cost, tcost if tcost.any() else None, available, goal_idx, sid[start],
                            tuple(states), tuple(actions))  # fmt: skip
