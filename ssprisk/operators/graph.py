r"""Graph algorithms on the transition structure: reachability, attractors, shortest paths.

One routine each, used by every layer above:

* :func:`reachers`: which states reach a target set in a weighted graph (a BFS), and
  :func:`visited` / :func:`start_reach` the states a start reaches (a forward BFS);
* :func:`attractor`: the backward attractor of the goal for a pair test (plain reachability,
  :func:`graph_escape`, or the robust test of a risk envelope, :func:`risk_escape`), with its
  layers and an attracting policy; :func:`robust_attractor` is the public form, and
  :func:`reach_attractor` the same for plain reachability by one BFS;
* :func:`shortest_path_policy`: the greedy policy of the deterministic shortest-path
  distances (Dijkstra), the solvers' starting policy;
* :func:`usable_actions`: the pairs a robustly proper policy can use;
* :func:`zero_cost_trap`: the states that zero-cost actions can keep off the goal forever,
  and :func:`zero_cost_components`: their maximal end components;
* :func:`longest_run`: the longest path through a set of pairs (the free-step depth of the
  certificate's bound).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ssprisk.model.atoms import segment_positions
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.risk import Expectation, RiskMeasure, check_risk

__all__ = [
    "edge_reachers",
    "Attractor",
    "attractor",
    "graph_escape",
    "longest_run",
    "reach_attractor",
    "risk_escape",
    "robust_attractor",
    "reachers",
    "shortest_path_policy",
    "start_reach",
    "visited",
    "usable_actions",
    "zero_cost_components",
    "zero_cost_pairs",
    "zero_cost_trap",
]


def reachers(succ: np.ndarray, weight: np.ndarray, src: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """States that reach ``targets`` in the graph whose edges leave ``src`` states only.

    The one reachability routine of the package: a breadth-first search from the targets
    on the reversed graph (``scipy.sparse.csgraph``).

    Parameters
    ----------
    succ, weight : ndarray of shape (S, K)
        Row ``s`` has an edge to ``succ[s, k]`` when ``weight[s, k] > 0``.
    src : ndarray of bool, shape (S,)
        Only the edges of these states are used.
    targets : ndarray of bool, shape (S,)

    Returns
    -------
    ndarray of bool, shape (S,)
        True at the targets and at every state with a path to them.
    """
    S, K = succ.shape
    keep = (weight.ravel() > 0) & np.repeat(src, K)
    return _reverse_search(np.repeat(np.arange(S), K)[keep], succ.ravel()[keep], targets)


def visited(n: int, start: int, src: np.ndarray, dst: np.ndarray, edge: np.ndarray | None = None) -> np.ndarray:
    """The states (bool, shape (n,)) that ``start`` reaches along the edges ``src -> dst`` (flat or
    same-shape int arrays) where ``edge`` holds, by one forward breadth-first search."""
    import scipy.sparse.csgraph as csgraph  # on first use: import ssprisk stays fast

    if edge is not None:
        src, dst = src[edge], dst[edge]
    graph = sp.csr_array((np.ones(src.size, dtype=np.int8), (src.ravel(), dst.ravel())), shape=(n, n))
    seen = np.zeros(n, bool)
    seen[csgraph.breadth_first_order(graph, start, directed=True, return_predecessors=False)] = True
    return seen


def start_reach(ssp: SSP, allowed: np.ndarray | None = None) -> np.ndarray:
    """The states (bool, shape (S,)) the start state reaches with positive probability under some
    policy using the ``allowed`` actions (default: every available action)."""
    pairs, succ, _ = ssp.positive_atoms(probabilities=False)
    ok = (ssp.available if allowed is None else allowed & ssp.available).ravel()[pairs]
    return visited(ssp.n_states, ssp.start, pairs // ssp.n_actions, succ, ok)


def edge_reachers(tail: np.ndarray, head: np.ndarray, src: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """:func:`reachers` on a graph given by its edges ``tail[i] -> head[i]`` (flat int arrays),
    e.g. :meth:`ssprisk.SSP.positive_atoms`."""
    keep = src[tail]
    return _reverse_search(tail if keep.all() else tail[keep], head if keep.all() else head[keep], targets)


def _reverse_search(tail: np.ndarray, head: np.ndarray, targets: np.ndarray) -> np.ndarray:
    import scipy.sparse.csgraph as csgraph  # on first use: import ssprisk stays fast

    S = targets.size
    # reverse edges head -> tail, plus a super node S -> every goal
    r = np.concatenate([head, np.full(int(targets.sum()), S)])
    c = np.concatenate([tail, np.flatnonzero(targets)])
    G = sp.csr_array((np.ones(r.size, dtype=np.int8), (r, c)), shape=(S + 1, S + 1))
    order = csgraph.breadth_first_order(G, S, directed=True, return_predecessors=False)
    out = np.zeros(S + 1, dtype=bool)
    out[order] = True
    return out[:S]


@dataclass(frozen=True)
class Attractor:
    """Backward attractor layers of the goal.

    Attributes
    ----------
    layers : tuple of ndarray of int
        ``layers[k]`` holds the states that join at step ``k`` (``layers[0]`` is the goal).
    layer_of : ndarray of int, shape (S,)
        The step at which each state joins, -1 if never.
    policy : ndarray of int, shape (S,)
        For each attracted non-goal state, an action that makes it join; -1 elsewhere.
    """

    layers: tuple
    layer_of: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)

    @property
    def covers(self) -> bool:
        return bool(np.all(self.layer_of >= 0))

    @property
    def depth(self) -> int:
        return len(self.layers) - 1


def _gather(indptr: np.ndarray, data: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Concatenate ``data[indptr[r]:indptr[r+1]]`` over ``rows``, vectorized."""
    starts = indptr[rows]
    return data[segment_positions(starts, indptr[rows + 1] - starts)]


def attractor(
    ssp: SSP, escape, *, mode: str, allowed: np.ndarray | None = None, target: np.ndarray | None = None
) -> Attractor:
    """The backward attractor of the goal (or of the states ``target``, a bool mask of shape (S,))
    for a pair test ``escape`` (one routine for all of them).

    ``escape(pairs, in_set)`` returns, for flat pair indices ``s*A + a``, a pair
    ``(ok, score)`` of arrays: ``ok`` where the pair counts as reaching ``in_set`` (a boolean
    mask of shape (S,)), and a score that orders the reaching actions (the attractor's
    policy takes one of minimal score). The test only changes when a successor joins the
    set, so each pair is re-examined only then: the whole computation costs O(S A K^2) pair
    evaluations at most.
    """
    S, A = ssp.n_states, ssp.n_actions
    if mode not in ("all", "some"):
        raise ValueError(f"mode must be 'all' or 'some', got {mode!r}")
    allowed = ssp.available if allowed is None else allowed & ssp.available
    indptr, rev = ssp.reverse_pairs
    in_set = (ssp.is_goal if target is None else target).copy()
    layer_of = np.full(S, -1, dtype=np.int64)
    layer_of[in_set] = 0
    policy = np.full(S, -1, dtype=np.int64)
    ok_pair = np.zeros(S * A, dtype=bool)
    n_allowed = allowed.sum(axis=1)
    n_ok = np.zeros(S, dtype=np.int64)
    layers = [np.flatnonzero(in_set)]
    frontier = layers[0]
    allowed_flat = allowed.ravel()
    k = 0
    while frontier.size:
        k += 1
        pairs = np.unique(_gather(indptr, rev, frontier))
        pairs = pairs[allowed_flat[pairs] & ~in_set[pairs // A]]
        if pairs.size == 0:
            break
        ok, score = escape(pairs, in_set)
        s_of = pairs // A
        newly = ok & ~ok_pair[pairs]
        ok_pair[pairs[newly]] = True
        np.add.at(n_ok, s_of[newly], 1)
        if mode == "some":
            joined = np.unique(s_of[ok])
        else:
            cand = np.unique(s_of)
            joined = cand[n_ok[cand] == n_allowed[cand]]
        joined = joined[~in_set[joined]]
        if joined.size == 0:
            break
        # policy: an allowed, escaping action of minimal score
        is_joined = np.zeros(S, dtype=bool)
        is_joined[joined] = True
        pick = ok & is_joined[s_of]
        sub, sc = pairs[pick], score[pick]
        order = np.lexsort((sc, sub // A))
        sub, first = sub[order], np.r_[True, np.diff(sub[order] // A) != 0]
        policy[sub[first] // A] = sub[first] % A
        in_set[joined] = True
        layer_of[joined] = k
        layers.append(joined)
        frontier = joined
    policy[ssp.is_goal] = 0
    return Attractor(layers=tuple(layers), layer_of=layer_of, policy=policy)


def reach_attractor(ssp: SSP, allowed: np.ndarray | None = None) -> Attractor:
    """:func:`attractor` with :func:`graph_escape` and ``mode="some"``, by one breadth-first search.

    A state joins layer :math:`k` when some allowed pair has a positive successor in layer
    :math:`k - 1`, so its layer is its BFS distance from the goal in the reversed graph of the
    allowed pairs (``scipy.sparse.csgraph``, no per-layer Python loop). The policy is the one
    :func:`attractor` picks: among the pairs with a successor in an earlier layer, the least
    mass outside the earlier layers, then the lowest action. The expectation's robust
    attractor (its envelope is the nominal kernel) is this one.
    """
    import scipy.sparse.csgraph as csgraph  # on first use: import ssprisk stays fast

    S, A = ssp.n_states, ssp.n_actions
    allowed = ssp.available if allowed is None else allowed & ssp.available
    allowed = allowed & ~ssp.is_goal[:, None]
    back = _pair_graph(ssp, allowed).T.tocsr()  # successor -> source
    goals = np.flatnonzero(ssp.is_goal)
    layer = csgraph.dijkstra(back, directed=True, unweighted=True, indices=goals, min_only=True)  # inf: unreached
    score = np.full(S * A, np.inf)
    for b in ssp.pair_blocks():
        earlier = layer[b.succT] < layer[b.pairs // A]  # in the set when the pair's state joined
        ok = np.any(earlier & (b.probT > 0), axis=0) & allowed.ravel()[b.pairs]
        score[b.pairs] = np.where(ok, (b.probT * ~earlier).sum(axis=0), np.inf)
    score = score.reshape(S, A)
    policy = np.argmin(score, axis=1)
    policy = np.where(np.isfinite(score[np.arange(S), policy]), policy, -1)
    policy[ssp.is_goal] = 0
    layer_of = np.where(np.isfinite(layer), layer, -1).astype(np.int64)
    order = np.argsort(layer_of, kind="stable")
    order = order[layer_of[order] >= 0]
    counts = np.bincount(layer_of[order])
    layers = tuple(np.split(order, np.cumsum(counts)[:-1]))
    return Attractor(layers=layers, layer_of=layer_of, policy=policy)


def _pair_graph(ssp: SSP, pairs: np.ndarray) -> sp.csr_array:
    """The state graph of some pairs, shape (S, S): an entry ``s -> s'`` (value 1, duplicates
    merged) when a pair of ``pairs`` (bool, shape (S, A)) moves from ``s`` to ``s'`` with positive
    probability. Built from their atoms only (:meth:`ssprisk.SSP.pair_atoms`)."""
    S, A = ssp.n_states, ssp.n_actions
    chosen = np.flatnonzero(pairs)
    src, dst = [], []
    for slots, succT, probT, _ in ssp.pair_atoms(chosen):
        pos = probT > 0
        src.append(np.broadcast_to(chosen[slots] // A, succT.shape)[pos])
        dst.append(succT[pos])
    src, dst = np.concatenate(src), np.concatenate(dst)
    edges = sp.csr_array((np.ones(src.size, dtype=np.float32), (src, dst)), shape=(S, S))
    edges.sum_duplicates()
    return edges


def _outside(ssp: SSP, pairs: np.ndarray, in_set: np.ndarray):
    """For flat pairs: P(outside), all positive atoms outside, some positive atom outside."""
    succ, prob = ssp.pair_rows(pairs)  # trimmed to their widths: the slots beyond hold no probability
    out = ~in_set[succ]
    pos = prob > 0
    return (prob * out).sum(axis=-1), np.all(out | ~pos, axis=-1), np.any(out & pos, axis=-1)


def graph_escape(ssp: SSP):
    """Pair test of plain reachability: a pair reaches a set when it moves there with positive probability."""

    def escape(pairs, in_set):
        mass_out, all_out, _ = _outside(ssp, pairs, in_set)
        return ~all_out, mass_out

    return escape


def risk_escape(ssp: SSP, risk: RiskMeasure):
    r"""Pair test of the robust attractor: :math:`\rho_{s,a}(\mathbf 1_{\mathcal S\setminus B}) < 1`.

    Decided by the measure's :meth:`~ssprisk.RiskMeasure.confines` from the support and the
    envelope's condition (for CVaR and EVaR: :math:`T(\mathcal S \setminus B \mid s, a) <
    \varepsilon`), with no probability cut-off; the score is the mass left outside.
    """

    def escape(pairs, in_set):
        mass_out, all_out, any_out = _outside(ssp, pairs, in_set)
        return ~risk.confines(mass_out, all_out, any_out), mass_out

    return escape


def usable_actions(ssp: SSP, risk: RiskMeasure, finite: np.ndarray) -> np.ndarray:
    r"""The pairs that some robustly proper policy can use, shape (S, A) (True on the goal rows).

    A pair :math:`(s, a)` is usable only if the adversary cannot keep its mass on
    :math:`\{s\} \cup (\mathcal S \setminus F)` (its own state or the infinite states
    ``~finite``): otherwise a policy that takes :math:`a` at :math:`s` stays there, or leaves
    the finite part, forever. A zero-cost self-loop such as "stay" is never usable.
    """
    S, A = ssp.n_states, ssp.n_actions
    usable = np.empty(S * A, dtype=bool)
    for b in ssp.pair_blocks():
        stay = (b.succT == b.pairs // A) | ~finite[b.succT]
        pos = b.probT > 0
        mass = (b.probT * stay).sum(axis=0)
        usable[b.pairs] = ~risk.confines(mass, np.all(stay | ~pos, axis=0), np.any(stay & pos, axis=0))
    usable = usable.reshape(S, A) & finite[:, None] & ssp.available
    usable[ssp.is_goal] = True
    return usable


def robust_attractor(ssp: SSP, risk: RiskMeasure, *, mode: str = "some", allowed=None) -> Attractor:
    r"""The robust attractor of the goal for a risk measure.

    A state joins layer :math:`k+1` when every (``mode="all"``) or some (``mode="some"``)
    allowed action has :math:`\rho_{s,a}(\mathbf 1_{\mathcal S\setminus A_k}) < 1`, i.e. the
    adversary of the risk envelope cannot keep all its mass away from :math:`A_k`.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    mode : {"some", "all"}
    allowed : ndarray of bool, shape (S, A), optional
        Actions that may be used (default: all).
    """
    if isinstance(check_risk(risk), Expectation) and mode == "some":  # plain reachability: one BFS
        return reach_attractor(check_ssp(ssp), allowed)
    return attractor(check_ssp(ssp), risk_escape(ssp, risk), mode=mode, allowed=allowed)


def shortest_path_policy(ssp: SSP, allowed: np.ndarray | None = None) -> np.ndarray:
    """Greedy policy of the deterministic shortest-path distances (-1 where undefined).

    Each action is relaxed to its most likely successor at cost c(s, a); Dijkstra from the
    goal on the reversed graph (scipy.sparse.csgraph) gives distances d, and each state takes
    the action minimizing the one-step look-ahead c(s, a) + E[d(s')]. On rover-like maps this
    is close to the optimal policy, for a cost of O(S log S).
    """
    import scipy.sparse.csgraph as csgraph  # on first use: import ssprisk stays fast

    S, A = ssp.n_states, ssp.n_actions
    ok = ssp.available.copy() if allowed is None else allowed & ssp.available
    ok &= ~ssp.is_goal[:, None]
    cost = ssp.cost.ravel()
    main, step = np.empty(S * A, dtype=np.int64), cost.copy()  # the most likely move and its cost
    for b in ssp.pair_blocks():
        k, cols = b.probT.argmax(axis=0), np.arange(b.pairs.size)
        main[b.pairs] = b.succT[k, cols]
        if b.tcostT is not None:
            step[b.pairs] += b.tcostT[k, cols]
    pairs = np.flatnonzero(ok)
    # zero costs would be dropped as missing edges by csgraph; a tiny weight keeps them
    G = sp.csr_array((np.maximum(step[pairs], 1e-12), (main[pairs], pairs // A)), shape=(S, S))
    d = csgraph.dijkstra(G, directed=True, indices=np.flatnonzero(ssp.is_goal), min_only=True)
    dw, reached = np.where(np.isfinite(d), d, 0.0), np.isfinite(d)
    if ssp.atom_buckets is None:  # uniform widths: the padded layout, summed along its contiguous last axis
        tc = ssp.outcome_cost if ssp.has_outcome_costs else 0.0
        look = ssp.cost + np.einsum("sak,sak->sa", ssp.prob, dw[ssp.succ] + tc)
        look = np.where(np.all(reached[ssp.succ] | (ssp.prob <= 0), axis=-1), look, np.inf)
    else:
        look = np.empty(S * A)
        for b in ssp.atom_buckets:
            ahead = dw[b.succT] if b.tcostT is None else dw[b.succT] + b.tcostT
            reach = np.all(reached[b.succT] | (b.probT <= 0), axis=0)
            look[b.pairs] = np.where(reach, cost[b.pairs] + (b.probT * ahead).sum(axis=0), np.inf)
    look = np.where(ok, look.reshape(S, A), np.inf)
    pol = np.argmin(look, axis=1)
    return np.where(np.isfinite(look[np.arange(S), pol]) & np.isfinite(d), pol, -1)


def zero_cost_pairs(ssp: SSP, allowed: np.ndarray | None = None) -> np.ndarray:
    """The (allowed) non-goal pairs whose every possible outcome costs 0, bool of shape (S, A)."""
    zero = (ssp.cost == 0) & ~ssp.is_goal[:, None]
    if allowed is not None:
        zero &= allowed
    if ssp.has_outcome_costs:  # free only if every possible outcome is free
        pairs = np.flatnonzero(zero)
        for slots, _, probT, tcT in ssp.pair_atoms(pairs, outcome_costs=True):
            zero.ravel()[pairs[slots]] = np.all((tcT == 0) | (probT <= 0), axis=0)
    return zero


def zero_cost_trap(ssp: SSP, allowed: np.ndarray | None = None) -> np.ndarray:
    """Non-goal states from which zero-cost actions can keep the process off the goal forever.

    The greatest set T with: every s in T has an (allowed) action of cost 0 whose successors
    all lie in T. Empty for the usual SSPs with positive costs (checked first, at no cost),
    and for those whose zero-cost pairs form no cycle (:func:`longest_run`, linear in their
    transitions; T lies within the states where it is infinite).
    """
    return _trap(ssp, zero_cost_pairs(ssp, allowed))


def _trap(ssp: SSP, zero: np.ndarray) -> np.ndarray:
    """:func:`zero_cost_trap` of the zero-cost pairs ``zero`` (bool, shape (S, A))."""
    if not zero.any():
        return np.empty(0, dtype=np.int64)
    T = zero.any(axis=1) & np.isinf(longest_run(ssp, zero))
    pairs = np.flatnonzero(zero)
    blocks = ssp.pair_atoms(pairs)
    while T.any():
        inside = np.zeros(zero.size, dtype=bool)  # the free pairs whose support lies within T
        for slots, succT, probT, _ in blocks:
            inside[pairs[slots]] = np.all(T[succT] | (probT <= 0), axis=0)
        new = T & inside.reshape(zero.shape).any(axis=1)
        if np.array_equal(new, T):
            break
        T = new
    return np.flatnonzero(T)


def zero_cost_components(ssp: SSP, allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""The maximal end components of the zero-cost (allowed) pairs.

    An end component is a set :math:`C` of states with a nonempty set of pairs at each, whose
    supports lie in :math:`C`, such that the graph of these pairs on :math:`C` is strongly
    connected. The maximal ones are disjoint and found by the classical refinement: within the
    states that can keep off the goal for free (:func:`zero_cost_trap`), alternately split
    into strongly connected components and drop the pairs that can leave their component,
    until nothing changes (at most :math:`S` rounds, usually two).

    Returns
    -------
    component : ndarray of int, shape (S,)
        The component of each state, numbered 0, 1, ... in order of their smallest state;
        -1 outside every component.
    internal : ndarray of bool, shape (S, A)
        The pairs of the components (zero cost, support within their own component).
    """
    import scipy.sparse.csgraph as csgraph  # on first use: import ssprisk stays fast

    S, A = ssp.n_states, ssp.n_actions
    comp = np.full(S, -1, dtype=np.int64)
    inside = np.zeros((S, A), dtype=bool)
    zero = zero_cost_pairs(ssp, allowed)
    T = np.zeros(S, dtype=bool)
    T[_trap(ssp, zero)] = True
    if not T.any():
        return comp, inside
    keep = zero & T[:, None]
    label = np.where(T, 0, -1)
    while True:
        pairs = np.flatnonzero(keep)
        succ, prob = ssp.pair_rows(pairs)
        s_of = np.broadcast_to((pairs // A)[:, None], succ.shape)
        # a pair stays only if every successor is in its state's current component
        stays = np.all((label[succ] == label[s_of]) | (prob <= 0), axis=1)
        new_keep = np.zeros(S * A, dtype=bool)
        new_keep[pairs[stays]] = True
        new_keep = new_keep.reshape(S, A)
        T = T & new_keep.any(axis=1)
        new_keep &= T[:, None]
        live = new_keep.ravel()[pairs] & stays
        src, dst = s_of[live][prob[live] > 0], succ[live][prob[live] > 0]
        graph = sp.csr_array((np.ones(src.size, dtype=np.int8), (src, dst)), shape=(S, S))
        _, scc = csgraph.connected_components(graph, directed=True, connection="strong")
        new_label = np.where(T, scc, -1)
        if np.array_equal(new_keep, keep) and np.array_equal(new_label, label):
            break
        keep, label = new_keep, new_label
    if T.any():
        first = np.full(S, S, dtype=np.int64)
        np.minimum.at(first, label[T], np.flatnonzero(T))  # each component named by its smallest state
        reps = np.unique(first[label[T]])
        rank = np.full(S + 1, -1, dtype=np.int64)
        rank[reps] = np.arange(reps.size)
        comp[T] = rank[first[label[T]]]
    return comp, keep


def longest_run(ssp: SSP, pairs: np.ndarray) -> np.ndarray:
    r"""The longest path that uses only the given pairs, from each state, shape (S,).

    :math:`h(s) = 0` where ``s`` has no pair of the set, else :math:`1 + \max h(s')` over
    its pairs' successors :math:`s'` (probability :math:`> 0`), and :math:`+\infty` on the
    states that can reach a cycle of such pairs. One backward pass from the sinks (Kahn's
    topological order), so the work is linear in the pairs' transitions.

    Every measure whose envelope lives on the nominal support has :math:`\sigma_{s,a}(h) \le
    \max_{s'} h(s')`, so a finite :math:`h` satisfies :math:`h(s) \ge 1 + \sigma_{s,a}(h)`
    for every pair of the set: it bounds the expected length of a run of these pairs under
    every kernel of the envelope.

    Parameters
    ----------
    ssp : SSP
    pairs : ndarray of bool, shape (S, A)
    """
    from ssprisk.kernels.graph import longest_paths  # compiled: loads numba on first use

    edges = _pair_graph(ssp, pairs)
    back = edges.T.tocsr()
    return longest_paths(np.diff(edges.indptr), back.indptr, back.indices)
