r"""CVaR of many short distributions at once: the value and the worst-case distribution.

For one distribution :math:`(v_k, p_k)_{k<K}` sorted by decreasing value (stably: equal
values keep their order), the CVaR envelope's maximizer fills the upper bound
:math:`p/\varepsilon` greedily,

.. math::
    q_k = \frac{1}{\varepsilon}\,\max\big(0, \min(p_k, \varepsilon - P_{<k})\big),
    \qquad \mathrm{CVaR}_\varepsilon = \sum_k q_k v_k,

with :math:`P_{<k}` the mass of the atoms before :math:`k` (Rockafellar & Uryasev, 2002; see
:class:`ssprisk.CVaR`). The numpy code this replaces sorted with an odd-even transposition
network on whole vectors (about 115 vector passes for :math:`K = 5`) and ``argsort``; here
each distribution is one insertion sort of :math:`K` registers. The operations on each value
are the numpy code's, in its order, so the results agree to the last bit: the value
accumulates :math:`w_k v_k` from the largest atom on and divides by :math:`\varepsilon` once;
the worst case computes :math:`P_{<k}` as numpy's ``cumsum(p) - p`` and its value
:math:`\langle q, v\rangle` with the two interleaved accumulators of numpy's ``einsum`` for
:math:`K \le 7` (beyond, the order differs from einsum's by round-off only).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

# Explicit signatures over read-only arrays of any layout, which every float64 array matches:
# one compilation per kernel, when the module first loads (then from the cache).
_IN2 = types.Array(types.float64, 2, "A", readonly=True)
_VALUES = types.float64[:](_IN2, _IN2, types.float64)
_WORST = types.Tuple((types.float64[:], types.float64[:, :]))(_IN2, _IN2, types.float64)

__all__ = ["cvar_values", "cvar_worst_case"]


#: columns sorted together: the compare-exchanges run across a block, branch-free, in cache
_BLOCK = 256


@njit(cache=True)
def _sorted_block(vT, pT, start, m, vs, ps, order, track):
    """Columns ``start .. start + m`` of the atoms-first ``vT``, ``pT`` into ``vs``, ``ps`` (K, m),
    sorted by decreasing value down each column, stably; ``order[k, i]`` is the atom at rank k
    (with ``track``).

    An odd-even transposition network (K rounds of compare-exchanges of neighbours): equal
    values are never exchanged, so ties keep their order. Each compare-exchange is a select
    across the block, which vectorizes; a per-column sort would branch on every comparison.
    """
    K = vT.shape[0]
    for k in range(K):
        for i in range(m):
            vs[k, i] = vT[k, start + i]
            ps[k, i] = pT[k, start + i]
            if track:
                order[k, i] = k
    for r in range(K):
        for a in range(r % 2, K - 1, 2):
            for i in range(m):
                x, y = vs[a, i], vs[a + 1, i]
                px, py = ps[a, i], ps[a + 1, i]
                swap = x < y
                vs[a, i] = y if swap else x
                vs[a + 1, i] = x if swap else y
                ps[a, i] = py if swap else px
                ps[a + 1, i] = px if swap else py
                if track:
                    ox, oy = order[a, i], order[a + 1, i]
                    order[a, i] = oy if swap else ox
                    order[a + 1, i] = ox if swap else oy


@njit(_VALUES, cache=True)
def cvar_values(vT, pT, eps):
    r""":math:`\mathrm{CVaR}_\varepsilon` of each column of the atoms-first ``vT``, ``pT``.

    Parameters
    ----------
    vT, pT : ndarray of float64, shape (K, n)
        Values and probabilities (trusted: no NaN, columns of ``pT`` summing to 1).
    eps : float in (0, 1)

    Returns
    -------
    ndarray of shape (n,)
    """
    K, N = vT.shape
    out = np.empty(N)
    vs, ps, order = np.empty((K, _BLOCK)), np.empty((K, _BLOCK)), np.empty((K, _BLOCK), np.int64)
    before, total = np.empty(_BLOCK), np.empty(_BLOCK)
    for start in range(0, N, _BLOCK):
        m = min(_BLOCK, N - start)
        _sorted_block(vT, pT, start, m, vs, ps, order, False)
        before[:m] = 0.0
        total[:m] = 0.0
        for k in range(K):  # fill p / eps greedily, the largest values first
            for i in range(m):
                w = min(ps[k, i], eps - before[i])
                total[i] += (w if w > 0.0 else 0.0) * vs[k, i]
                before[i] += ps[k, i]
        for i in range(m):
            out[start + i] = total[i] / eps
    return out


@njit(_WORST, cache=True)
def cvar_worst_case(v, p, eps):
    r"""The CVaR value :math:`\langle q^\star, v\rangle` and maximizer :math:`q^\star` of each row.

    Parameters
    ----------
    v, p : ndarray of float64, shape (n, K)
        Atoms last (trusted, as for :func:`cvar_values`).
    eps : float in (0, 1)

    Returns
    -------
    value : ndarray of shape (n,)
    q : ndarray of shape (n, K)
    """
    N, K = v.shape
    value = np.empty(N)
    q = np.empty((N, K))
    vs, ps, order = np.empty((K, _BLOCK)), np.empty((K, _BLOCK)), np.empty((K, _BLOCK), np.int64)
    run = np.empty(_BLOCK)
    for start in range(0, N, _BLOCK):
        m = min(_BLOCK, N - start)
        _sorted_block(v.T, p.T, start, m, vs, ps, order, True)
        run[:m] = 0.0
        for k in range(K):
            for i in range(m):
                run[i] += ps[k, i]
                w = min(ps[k, i], eps - (run[i] - ps[k, i]))  # numpy's cumsum(p) - p, to the bit
                q[start + i, order[k, i]] = (w if w > 0.0 else 0.0) / eps
        for i in range(start, start + m):  # <q, v> with einsum's two interleaved accumulators
            even, odd = q[i, 0] * v[i, 0], 0.0
            for k in range(1, K):
                if k % 2 == 0:
                    even += q[i, k] * v[i, k]
                elif k == 1:
                    odd = q[i, k] * v[i, k]
                else:
                    odd += q[i, k] * v[i, k]
            value[i] = even + odd
    return value, q


@njit(types.boolean(_IN2, _IN2, types.float64), cache=True)
def plainly_valid(v, p, tol):
    """Whether every probability of the (n, K) ``p`` is positive, every row sums to 1 within
    ``tol`` and no value of ``v`` is NaN: the common case of the public API's validation, in
    one pass (a NaN or infinite probability fails the row sum)."""
    N, K = p.shape
    if N == 0 or K == 0:
        return False
    for n in range(N):
        total = 0.0
        for k in range(K):
            if not p[n, k] > 0.0 or v[n, k] != v[n, k]:
                return False
            total += p[n, k]
        if not abs(total - 1.0) <= tol:
            return False
    return True
