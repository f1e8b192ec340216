r"""Graph passes of the certificate: the longest run of a set of pairs, by Kahn's algorithm.

:func:`ssprisk.operators.graph.longest_run` needs :math:`h(s) = 1 + \max h(s')` over the
distinct successors of the pairs of a set (:math:`h = 0` on states without such a pair,
:math:`+\infty` on those that reach a cycle): the longest path to a sink. :func:`longest_paths`
computes it in one pass over the reversed edges, in Kahn's topological order with a queue: a
state is final once all its successors are, so the work is linear in the edges. The values are
integers (or :math:`+\infty`) and exact.
"""

from __future__ import annotations

import numpy as np

from ._jit import kernel

__all__ = ["kahn_longest", "longest_paths"]


@kernel()
def kahn_longest(remaining, back_ptr, back_item, item_node, item_keep):
    r"""The longest path to a sink from each node of a graph whose edges come in items, by Kahn.

    Node ``u``'s incoming edges are ``back_item[back_ptr[u]:back_ptr[u + 1]]``; an item ``e``
    is an edge ``item_node[e] -> u`` when ``item_keep[e]`` (e.g. a row of a state-action pair
    and its atom into ``u``). ``remaining[v]`` (int64, overwritten) is the number of kept edges
    out of ``v``. Returns :math:`h` (float64): 0 on the nodes without an outgoing kept edge,
    :math:`1 + \max h` over the successors elsewhere, :math:`+\infty` where a cycle is
    reachable (those nodes are never placed).
    """
    S = remaining.size
    h = np.zeros(S)
    queue = np.empty(S, np.int64)
    head = tail = 0
    for s in range(S):
        if remaining[s] == 0:
            queue[tail] = s
            tail += 1
    while head < tail:
        u = queue[head]
        head += 1
        for j in range(back_ptr[u], back_ptr[u + 1]):
            e = back_item[j]
            if not item_keep[e]:
                continue
            p = item_node[e]
            h[p] = max(h[p], h[u] + 1.0)
            remaining[p] -= 1
            if remaining[p] == 0:
                queue[tail] = p
                tail += 1
    for s in range(S):
        if remaining[s] > 0:
            h[s] = np.inf  # reaches a cycle: never placed
    return h


@kernel()
def longest_paths(out_degree, back_indptr, back_indices):
    r"""The longest path to a sink from each state, :math:`+\infty` where a cycle is reachable.

    Parameters
    ----------
    out_degree : ndarray of int, shape (S,)
        The number of distinct successors of each state.
    back_indptr, back_indices : ndarray of int
        The reversed graph in CSR form: ``back_indices[back_indptr[s]:back_indptr[s + 1]]`` are
        the states with an edge into ``s``, each once.

    Returns
    -------
    ndarray of float64, shape (S,)
        :math:`h(s) = 0` on the sinks, :math:`1 + \max h(s')` over the successors elsewhere.
    """
    nodes = np.arange(out_degree.size)  # each back entry names its state itself
    return kahn_longest(out_degree.astype(np.int64), back_indptr, back_indices, nodes, np.ones(nodes.size, np.bool_))
