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

:func:`pairwise_sum` is numpy's ``add.reduce`` order of a short vector, for the kernels of
:mod:`ssprisk.kernels.entropic`.
"""

from __future__ import annotations

import numpy as np
from numba import types

from ._jit import kernel

__all__ = ["pairwise_sum", "level_step", "push_mass", "free_step_mass"]

_F1 = types.Array(types.float64, 1, "A", readonly=True)
_F3 = types.Array(types.float64, 3, "A", readonly=True)
_I3 = types.Array(types.int64, 3, "A", readonly=True)
_B2 = types.Array(types.boolean, 2, "A", readonly=True)
_STEP = types.Tuple((types.float64[::1], types.int64[::1]))(_F1, _I3, _F3, _B2, types.float64, types.boolean)


@kernel()
def pairwise_sum(x, n):
    """The sum of ``x[:n]`` in the order of numpy's ``add.reduce`` along a contiguous axis for
    ``n < 128`` (sequential below 8 terms, else 8 interleaved accumulators, then the remainder);
    sequential from ``n = 128`` on."""
    if n < 8 or n >= 128:
        res = 0.0
        for i in range(n):
            res += x[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    i = 8
    while i < n - n % 8:
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        r4 += x[i + 4]
        r5 += x[i + 5]
        r6 += x[i + 6]
        r7 += x[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += x[i]
        i += 1
    return res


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
