r"""One level of the static budget DP, and the cost distribution's push to the next levels.

A level without free steps is one Bellman step over every state (``ssprisk.static.budget``):

.. math::
    X_b(s) = \operatorname{opt}_a \sum_k w_{sak}\, X_{b - c_{sak}}(s'_{sak}),

where the values of the lower levels are read from a ring buffer through precomputed flat
indices (goal and free atoms read two constant cells). :func:`level_step` does it in one loop:
for each state and allowed action one straight sum over the atoms, and the first action that
attains the optimum (a strict comparison, so ties go to the lowest action index). The terms are
nonnegative (probabilities times reach probabilities or shortfalls), so each sum is within
:math:`K u \sum_k w_k X_k` of the exact one (:math:`u = 2^{-53}`).

:func:`push_mass` and :func:`free_step_mass` move the exact cost distribution's mass along a
policy's rows: each target cell adds its incoming flows, states in increasing order and atoms in
their order; the flows are nonnegative, so each cell is within :math:`n u` of its exact value
relative to it, :math:`n` the number of flows it receives.

"""

from __future__ import annotations

import numpy as np
from numba import types

from ._jit import kernel

__all__ = ["level_step", "push_mass", "free_step_mass"]

_F1 = types.Array(types.float64, 1, "A", readonly=True)
_F3 = types.Array(types.float64, 3, "A", readonly=True)
_I3 = types.Array(types.int64, 3, "A", readonly=True)
_B2 = types.Array(types.boolean, 2, "A", readonly=True)
_STEP = types.Tuple((types.float64[::1], types.int64[::1]))(_F1, _I3, _F3, _B2, types.float64, types.boolean)


@kernel(_STEP)
def level_step(flat, gather, weight, allowed, worst, maximize):
    r"""The level's optimal value and first optimal action at every state.

    Parameters
    ----------
    flat : ndarray of float64, shape (m,)
        The values the atoms read (the ring of lower levels and its constant cells).
    gather : ndarray of int64, shape (S, A, K)
        The index into ``flat`` of each atom.
    weight : ndarray of float64, shape (S, A, K)
        Each atom's probability if it leaves the level, else 0.
    allowed : ndarray of bool, shape (S, A)
    worst : float
        The value of an action that is not allowed (:math:`\pm\infty`).
    maximize : bool

    Returns
    -------
    value : ndarray of shape (S,)
        :math:`\operatorname{opt}_a \sum_k w_{sak}\, \mathrm{flat}[g_{sak}]` over the allowed
        actions, ``worst`` where none is.
    action : ndarray of int64, shape (S,)
        The first action (lowest index) that attains ``value``; 0 where none is allowed.
    """
    S, A, K = weight.shape
    value, action = np.empty(S), np.zeros(S, np.int64)
    for s in range(S):
        best = worst
        for a in range(A):
            q = worst
            if allowed[s, a]:
                q = 0.0
                for k in range(K):
                    q += weight[s, a, k] * flat[gather[s, a, k]]
            if a == 0 or (q > best if maximize else q < best):
                best, action[s] = q, a
        value[s] = best
    return value, action


@kernel()  # compiled per index dtype on first use
def push_mass(y, succ, prob, steps, g, pending):
    r"""Move the mass ``y`` at cost level ``g`` one step along a policy's rows, into the ring of
    later levels, in place.

    Every state :math:`s` with :math:`y_s > 0` sends :math:`y_s\, \mathrm{prob}_{sk}` to state
    ``succ[s, k]`` on level ``(g + steps[s, k]) % ring`` for each atom with ``steps[s, k] > 0``;
    free atoms (``steps == 0``) and null flows add nothing.

    Parameters
    ----------
    y : ndarray of float64, shape (S,)
    succ, prob, steps : ndarray, shape (S, K)
        The policy's successor, probability and cost in levels of each atom.
    g : int
    pending : ndarray of float64, shape (ring, S)
        The mass waiting on the next levels, by level modulo ``ring``.
    """
    ring = pending.shape[0]
    S, K = succ.shape
    for s in range(S):
        if y[s] > 0.0:
            for k in range(K):
                flow = y[s] * prob[s, k]
                if steps[s, k] > 0 and flow > 0.0:
                    pending[(g + steps[s, k]) % ring, succ[s, k]] += flow


@kernel()
def free_step_mass(x, succ, prob, steps, absorbing):
    r"""``x`` plus the mass its free atoms carry on in one step: the mass of a cost level when
    free steps lead only into the goal.

    Every state :math:`s` with :math:`x_s > 0` that is not ``absorbing`` sends :math:`x_s\,
    \mathrm{prob}_{sk}` to ``succ[s, k]`` for each atom with ``steps[s, k] == 0`` and a positive
    probability; ``x`` itself is not changed.

    Parameters
    ----------
    x : ndarray of float64, shape (S,)
    succ, prob, steps : ndarray, shape (S, K)
        As for :func:`push_mass`.
    absorbing : ndarray of bool, shape (S,)

    Returns
    -------
    ndarray of float64, shape (S,)
    """
    S, K = succ.shape
    y = x.copy()
    for s in range(S):
        if x[s] > 0.0 and not absorbing[s]:
            for k in range(K):
                if steps[s, k] == 0 and prob[s, k] > 0.0:
                    y[succ[s, k]] += x[s] * prob[s, k]
    return y
