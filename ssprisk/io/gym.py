r"""Gymnasium's toy-text environments (FrozenLake, CliffWalking, Taxi) as SSPs.

The environment object is passed in: gymnasium itself is never imported here (``pip install
ssprisk[gym]`` for ``gymnasium.make``).
"""

from __future__ import annotations

import numpy as np

from ssprisk.model.mdp import SSP

__all__ = ["from_gymnasium"]


def from_gymnasium(env, *, cost: str = "negative_reward", shift: float | None = None, start=None) -> SSP:
    r"""An :class:`~ssprisk.SSP` from a Gymnasium environment that exposes ``unwrapped.P``.

    The toy-text environments (FrozenLake, CliffWalking, Taxi) list, for each state and action,
    their outcomes ``(p, s', r, terminated)``. Each becomes a transition record with cost
    :math:`\text{shift} - r` (an outcome cost, exactly: the cliff's -100 stays on the step that
    falls); a ``terminated`` outcome ends the episode with that cost (it leads to the goal state
    :data:`ssprisk.model.records.TERMINAL`), so the states that episodes end in need no declaring.

    Parameters
    ----------
    env : gymnasium.Env
    cost : {"negative_reward"}
        How rewards become costs (the only rule so far).
    shift : float, optional
        Added to every step's cost so that costs are non-negative; default ``max(0, max r)``
        (0 for CliffWalking, whose rewards are -1 and -100; 1 for FrozenLake; 20 for Taxi).
        A shift is not neutral: it adds ``shift`` times the number of steps to the total cost,
        so it rewards short episodes (with FrozenLake's shift 1, falling into a hole ends the
        episode at cost 1), and under a risk measure it also reweights the outcomes. Rewards
        that are already non-positive need none.
    start : int, optional
        The initial state (default: the most likely one of ``initial_state_distrib``).

    Returns
    -------
    SSP
        With ``state_labels`` the environment's state indices (and the terminal goal last).
    """
    if cost != "negative_reward":
        raise ValueError(f"cost must be 'negative_reward', got {cost!r}")
    P = getattr(getattr(env, "unwrapped", env), "P", None)
    if not isinstance(P, dict):
        raise TypeError("the environment has no transition table unwrapped.P (only the toy-text environments do)")
    rewards = [float(r) for outs in P.values() for trans in outs.values() for (_, _, r, _) in trans]
    shift = max(0.0, max(rewards)) if shift is None else float(shift)
    records = [
        (int(s), int(a), int(s2), float(p), shift - float(r), bool(term))
        for s, outs in P.items()
        for a, trans in outs.items()
        for (p, s2, r, term) in trans
        if p > 0
    ]
    if min(r[4] for r in records) < 0:
        raise ValueError(f"shift={shift} leaves negative costs; it must be at least the largest reward {max(rewards)}")
    if start is None:
        dist = getattr(getattr(env, "unwrapped", env), "initial_state_distrib", None)
        start = int(np.argmax(dist)) if dist is not None else 0
    return SSP.from_transitions(records, start=int(start))
