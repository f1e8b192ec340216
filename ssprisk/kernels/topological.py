r"""The compiled risk-neutral pipeline: qualitative analysis, SCCs, and each SCC solved in order.

Four kernels take a model as flat arrays to its minimal expected total cost and the numbers
that certify it, the way Storm's topological solver works (:func:`prepare` does steps 1-3,
:func:`solve_components` step 4, :func:`residuals` step 5):

1. **Almost-sure reachability** (:math:`\mathrm{Prob1E}`): the greatest fixed point
   :math:`F = \nu Y.\, \mu X.\, G \cup \{s : \exists a,\ \mathrm{succ}(s, a) \subseteq Y,\
   \mathrm{succ}(s, a) \cap X \ne \emptyset\}`, by backward searches from the goal over the
   reversed atoms. :math:`F` is the set of states with a proper policy, so :math:`J^* < \infty`
   exactly on :math:`F`; the *allowed* rows are those whose successors all lie in :math:`F`,
   and the row by which a state entered the last search is a proper policy (every state of
   :math:`F` moves with positive probability to one found before it, and never leaves :math:`F`).
2. **Free runs**: the rows of cost 0 (*free*) among the allowed rows must form no cycle (a
   zero-cost end component would give the Bellman equation several solutions; the caller
   collapses those, :mod:`ssprisk.solvers.collapse`). Kahn's algorithm over the free rows
   gives the longest free run :math:`g(s)` from each state, or reports a cycle.
3. **Strongly connected components** of the allowed graph on :math:`F \setminus G`
   (Tarjan's algorithm, iterative), emitted with every component after all the components
   it can reach: each is solved with the values of its exits known.
4. **Each component**: a single state :math:`s` without an allowed self-loop of probability 1
   in closed form, :math:`J(s) = \min_a \big(c(s,a) + \sum_{t \ne s} p(t \mid s,a) J(t)\big) /
   (1 - p(s \mid s, a))`; a small one exactly, by policy iteration with dense LU evaluations
   from the proper policy of step 1; a larger one by Gauss-Seidel value iteration in the order
   the last search found its states (closest to the goal first), from the lower bound
   :math:`J(s) = c_\min \cdot \mathrm{layer}(s)` (a run takes at least as many steps as the
   distance to the goal), until a sweep changes no value by more than ``stop_abs`` or
   round-off (:math:`8 \epsilon \max J`), within a budget of sweeps. A component that does not
   settle within it (a slowly mixing chain) is handed back with its greedy rows for an exact
   solve (:mod:`ssprisk.solvers.topological`: policy iteration with sparse LU), and the
   iteration resumes after it. From below, the first sweeps raise the far values by about a
   step's cost each, like a wave, and then the iteration settles within a few sweeps, so the
   rate of the first sweeps does not predict the number needed: the budget bounds the work.
5. **The certificate's residuals** at the result :math:`\hat J` and its greedy policy
   :math:`\mu`: :math:`\rho = \max_s (\hat J - T\hat J)_+` and :math:`e = \max_s (T_\mu
   \hat J - \hat J)_+`, each enlarged by the round-off of one operator evaluation (:math:`K
   \epsilon \max \hat J`, :math:`K` the widest row), the smallest costs :math:`c_\min`,
   :math:`c^\mu_\min` (and the smallest positive ones), and whether :math:`\mu` is proper
   (a backward search over its rows). The bound itself is
   :func:`ssprisk.solvers.certification.certify`'s and is applied by the caller,
   :mod:`ssprisk.solvers.topological`.

Layout: the *rows* are the available state-action pairs in pair order; state ``s`` owns the
rows ``state_ptr[s]:state_ptr[s + 1]``, row ``r`` the atoms ``row_ptr[r]:row_ptr[r + 1]``
(``succ``, ``prob``; positive probabilities, distinct successors) and costs ``row_cost[r]``
(the expected step cost).
"""

from __future__ import annotations

import numpy as np

from ._jit import kernel
from .components import dense_policy_iteration, gather, q_value, single
from .components import sweep as gauss_seidel
from .graph import kahn_longest

__all__ = [
    "prepare",
    "start_values",
    "solve_components",
    "residuals",
    "components",
    "component_system",
    "improve",
    "symmetry",
    "OK",
    "NOT_CONVERGED",
    "IMPROPER",
]

#: The result codes of :func:`solve_components`.
OK, NOT_CONVERGED, IMPROPER = 0, 1, 2

_EPS = np.finfo(np.float64).eps


@kernel()
def _reverse_atoms(n_states, row_ptr, succ):
    """CSR of the reversed atoms: ``rev_row[rev_ptr[t]:rev_ptr[t + 1]]`` are the rows with ``t`` as a successor."""
    n_rows = row_ptr.size - 1
    rev_ptr = np.zeros(n_states + 1, np.int64)
    for k in range(succ.size):
        rev_ptr[succ[k] + 1] += 1
    for t in range(n_states):
        rev_ptr[t + 1] += rev_ptr[t]
    fill = rev_ptr[:-1].copy()
    rev_row = np.empty(succ.size, np.int64)
    for r in range(n_rows):
        for k in range(row_ptr[r], row_ptr[r + 1]):
            t = succ[k]
            rev_row[fill[t]] = r
            fill[t] += 1
    return rev_ptr, rev_row


@kernel()
def _almost_sure(row_state, row_ptr, succ, rev_ptr, rev_row, is_goal):
    """(F, allowed rows, entering row, discovery rank, depth) of Prob1E (step 1 of the module docstring).

    The depth is the number of layers of the last search (the attractor's :math:`\\tau`)."""
    S = is_goal.size
    n_rows = row_ptr.size - 1
    Y = np.ones(S, np.bool_)
    closed = np.empty(n_rows, np.bool_)
    enter = np.full(S, -1, np.int64)
    rank = np.full(S, -1, np.int64)
    layer = np.zeros(S, np.int64)
    queue = np.empty(S, np.int64)
    while True:
        for r in range(n_rows):
            ok = True
            for k in range(row_ptr[r], row_ptr[r + 1]):
                if not Y[succ[k]]:
                    ok = False
                    break
            closed[r] = ok
        X = is_goal.copy()
        head = tail = 0
        for s in range(S):
            enter[s] = -1
            if is_goal[s]:
                queue[tail] = s
                tail += 1
        while head < tail:
            t = queue[head]
            rank[t] = head
            head += 1
            for j in range(rev_ptr[t], rev_ptr[t + 1]):
                r = rev_row[j]
                s = row_state[r]
                if not X[s] and closed[r]:
                    X[s] = True
                    enter[s] = r
                    layer[s] = layer[t] + 1
                    queue[tail] = s
                    tail += 1
        same = True
        for s in range(S):
            if X[s] != Y[s]:
                same = False
                break
        Y = X
        if same:
            break
    depth = 0
    for s in range(S):
        if not Y[s]:
            rank[s] = -1
        elif layer[s] > depth:
            depth = layer[s]
    return Y, closed, enter, rank, depth, layer


@kernel()
def _free_runs(row_state, row_ptr, rev_ptr, rev_row, free, S):
    """Longest runs of free rows (Kahn, :func:`ssprisk.kernels.graph.kahn_longest`), and whether
    every state was placed (no free cycle)."""
    remaining = np.zeros(S, np.int64)
    for r in range(free.size):
        if free[r]:
            remaining[row_state[r]] += row_ptr[r + 1] - row_ptr[r]
    g = kahn_longest(remaining, rev_ptr, rev_row, row_state, free)
    return g, bool(np.all(np.isfinite(g)))


@kernel()
def _open(v, depth, counter, sp, state_ptr, call_s, call_r, call_k, index, low, stack, on_stack):
    """Tarjan's visit of ``v``: number it, push it, and start its rows at call depth ``depth``."""
    call_s[depth] = v
    call_r[depth] = state_ptr[v]
    call_k[depth] = -1
    index[v] = low[v] = counter
    stack[sp] = v
    on_stack[v] = True


@kernel()
def components(state_ptr, row_ptr, succ, allowed, inside):
    """Tarjan's SCCs of the allowed graph on ``inside``: (comp_ptr, comp_states), sinks first."""
    S = inside.size
    index = np.full(S, -1, np.int64)
    low = np.zeros(S, np.int64)
    on_stack = np.zeros(S, np.bool_)
    stack = np.empty(S, np.int64)
    sp = 0
    # the call stack of the depth-first search: a state and its next (row, atom) position
    call_s = np.empty(S, np.int64)
    call_r = np.empty(S, np.int64)
    call_k = np.empty(S, np.int64)
    comp_states = np.empty(S, np.int64)
    comp_ptr = np.zeros(S + 1, np.int64)
    n_comp = 0
    n_out = 0
    counter = 0
    for root in range(S):
        if not inside[root] or index[root] >= 0:
            continue
        depth = 0
        _open(root, 0, counter, sp, state_ptr, call_s, call_r, call_k, index, low, stack, on_stack)
        counter += 1
        sp += 1
        while depth >= 0:
            v = call_s[depth]
            descended = False
            r = call_r[depth]
            k = call_k[depth]
            while r < state_ptr[v + 1]:
                if not allowed[r]:
                    r += 1
                    k = -1
                    continue
                if k < 0:
                    k = row_ptr[r]
                while k < row_ptr[r + 1]:
                    w = succ[k]
                    k += 1
                    if not inside[w]:
                        continue
                    if index[w] < 0:
                        call_r[depth] = r
                        call_k[depth] = k
                        depth += 1
                        _open(w, depth, counter, sp, state_ptr, call_s, call_r, call_k, index, low, stack, on_stack)
                        counter += 1
                        sp += 1
                        descended = True
                        break
                    elif on_stack[w] and index[w] < low[v]:
                        low[v] = index[w]
                if descended:
                    break
                r += 1
                k = -1
            if descended:
                continue
            if low[v] == index[v]:  # v roots a component: pop it
                while True:
                    sp -= 1
                    w = stack[sp]
                    on_stack[w] = False
                    comp_states[n_out] = w
                    n_out += 1
                    if w == v:
                        break
                n_comp += 1
                comp_ptr[n_comp] = n_out
            depth -= 1
            if depth >= 0:
                u = call_s[depth]
                if low[v] < low[u]:
                    low[u] = low[v]
    return comp_ptr[: n_comp + 1], comp_states[:n_out]


@kernel()
def prepare(state_ptr, row_state, row_ptr, succ, row_cost, is_goal):
    r"""Steps 1-3 of the module docstring.

    Returns
    -------
    acyclic : bool
        Whether the free rows form no cycle (else nothing after ``g`` is computed).
    finite : bool array of shape (S,)
        :math:`F`.
    allowed : bool array of shape (R,)
        The rows of :math:`F \setminus G` whose successors all lie in :math:`F`.
    enter, rank, layer : int64 arrays of shape (S,)
        The last search's proper policy (rows; -1 on the goal and outside :math:`F`), the order
        in which it found the states, and their distance to the goal (-1 / 0 outside :math:`F`).
    g : float64 array of shape (S,)
        Longest free runs.
    comp_ptr, comp_states : int64 arrays
        The components, dependencies first (:func:`components`).
    rev_ptr, rev_row : int64 arrays
        The reversed atoms (for :func:`residuals`).
    """
    S = is_goal.size
    rev_ptr, rev_row = _reverse_atoms(S, row_ptr, succ)
    finite, allowed, enter, rank, _, layer = _almost_sure(row_state, row_ptr, succ, rev_ptr, rev_row, is_goal)
    unknown = finite & ~is_goal
    free = np.zeros(allowed.size, np.bool_)
    for r in range(allowed.size):
        allowed[r] = allowed[r] and unknown[row_state[r]]
        free[r] = allowed[r] and row_cost[r] <= 0.0
    g, acyclic = _free_runs(row_state, row_ptr, rev_ptr, rev_row, free, S)
    comp_ptr = np.zeros(1, np.int64)
    comp_states = np.zeros(0, np.int64)
    if acyclic:
        comp_ptr, comp_states = components(state_ptr, row_ptr, succ, allowed, unknown)
    return acyclic, finite, allowed, enter, rank, layer, g, comp_ptr, comp_states, rev_ptr, rev_row


@kernel()
def start_values(J, unknown, layer, allowed, row_cost):
    """J = (smallest allowed cost) * layer on the unknown states: a run from s takes at least
    layer(s) steps (0 when some allowed row is free); a lower bound to iterate from."""
    c_low = np.inf
    for r in range(allowed.size):
        if allowed[r] and row_cost[r] < c_low:
            c_low = row_cost[r]
    for s in range(J.size):
        if unknown[s]:
            J[s] = c_low * layer[s]


@kernel()
def solve_components(
    c0,
    comp_ptr,
    comp_states,
    rank,
    enter,
    J,
    policy,
    state_ptr,
    row_ptr,
    succ,
    prob,
    row_cost,
    allowed,
    options,
    counts,
):
    r"""Step 4 of the module docstring, from component ``c0`` on, until one needs an exact solve.

    ``options`` is ``[stop_abs, sweeps per component, dense_states, tie]``: a component's
    iteration stops when no sweep changes a value by more than ``stop_abs`` (or round-off,
    :math:`8 \epsilon \max J`), and gives up after ``sweeps`` sweeps; components of at
    most ``dense_states`` states are solved by dense policy iteration. ``counts`` (float64, 4)
    accumulates ``[sweeps, dense components, largest component, closed forms]``.

    Returns
    -------
    code : int
        ``OK`` (every component solved), ``NOT_CONVERGED`` (component ``c`` needs an exact
        solve: its greedy rows are in ``policy``) or ``IMPROPER`` (a one-state component with only
        self-loops of probability 1).
    c : int
        The component where it stopped (the number of components when ``OK``).
    """
    stop_abs, max_sweeps, dense_states, tie = options[0], options[1], options[2], options[3]
    n_comp = comp_ptr.size - 1
    where = np.full(J.size, -1, np.int64)  # dense_policy_iteration's scratch
    for c in range(c0, n_comp):
        a, b = comp_ptr[c], comp_ptr[c + 1]
        counts[2] = max(counts[2], b - a)
        if b - a == 1:
            if not single(comp_states[a], J, policy, state_ptr, row_ptr, succ, prob, row_cost, allowed, tie):
                return IMPROPER, c
            counts[3] += 1
            continue
        # closest to the goal first (the order of the last backward search), on a copy of the
        # component's allowed rows in that order: the sweeps then stream through memory
        states = comp_states[a:b].copy()
        states = states[np.argsort(rank[states])]
        local = gather(states, state_ptr, row_ptr, succ, prob, row_cost, allowed)
        if b - a <= dense_states and dense_policy_iteration(states, J, policy, enter, where, *local, tie, 100):
            counts[1] += 1
            continue
        converged = False
        before = np.inf  # the change ten sweeps ago
        for it in range(1, int(max_sweeps) + 1):
            change = gauss_seidel(states, J, policy, *local, tie)
            counts[0] += 1
            top = 0.0
            for i in range(states.size):
                top = max(top, J[states[i]])
            if change <= max(stop_abs, 8.0 * _EPS * top):
                converged = True
                break
            if it % 10 == 0:
                if change >= 0.99 * before:
                    break  # a wave that does not shrink: a slowly mixing chain, for the exact solve
                before = change
        if not converged:
            return NOT_CONVERGED, c
    return OK, n_comp


@kernel()
def residuals(
    J, policy, unknown, g, state_ptr, row_state, row_ptr, succ, prob, row_cost, allowed, rev_ptr, rev_row, tie
):
    r"""Step 5 of the module docstring: the greedy rows of ``J`` into ``policy``, and the certificate's numbers.

    Returns
    -------
    proper : bool
        Whether the greedy policy reaches the goal from every unknown state (a backward search
        over its rows).
    stats : float64 array
        ``[rho, e, c_min, c_mu, c_pos, c_pos_mu, G, slack]``: the residuals with the round-off
        slack :math:`K \epsilon \max \hat J` included, the smallest cost of an allowed row and
        of a policy row, the smallest positive ones (``inf`` if none), the longest free run,
        and the slack.
    """
    S = J.size
    width = 1
    for r in range(row_ptr.size - 1):
        width = max(width, row_ptr[r + 1] - row_ptr[r])
    top = 0.0
    for s in range(S):
        if unknown[s]:
            top = max(top, J[s])
    stats = np.zeros(8)
    stats[2:6] = np.inf
    for s in range(S):
        if not unknown[s]:
            continue
        stats[6] = max(stats[6], g[s])
        best = np.inf
        arg = -1
        for r in range(state_ptr[s], state_ptr[s + 1]):
            if not allowed[r]:
                continue
            c = row_cost[r]
            stats[2] = min(stats[2], c)
            if c > 0.0:
                stats[4] = min(stats[4], c)
            q = q_value(r, J, row_ptr, succ, prob, row_cost)
            if q < best - tie * abs(best) or arg < 0:
                best, arg = q, r
        policy[s] = arg
        stats[0] = max(stats[0], J[s] - best)
        stats[1] = max(stats[1], best - J[s])
        stats[3] = min(stats[3], row_cost[arg])
        if row_cost[arg] > 0.0:
            stats[5] = min(stats[5], row_cost[arg])
    stats[7] = width * _EPS * top
    stats[0] += stats[7]
    stats[1] += stats[7]
    # the greedy policy must be proper: a backward search from the goal over its rows
    reached = ~unknown
    queue = np.empty(S, np.int64)
    tail = 0
    for s in range(S):
        if reached[s]:
            queue[tail] = s
            tail += 1
    head = 0
    while head < tail:
        t = queue[head]
        head += 1
        for j in range(rev_ptr[t], rev_ptr[t + 1]):
            r = rev_row[j]
            s = row_state[r]
            if not reached[s] and policy[s] == r:
                reached[s] = True
                queue[tail] = s
                tail += 1
    return tail == S, stats


@kernel()
def component_system(states, policy, J, state_ptr, row_ptr, succ, prob, row_cost):
    r"""The evaluation system of ``policy`` on one component: :math:`(I - P_{CC}) x = c + P_{C,
    \mathrm{out}} J_\mathrm{out}` as COO triplets ``(i, j, v)`` over the local numbering of
    ``states``, and the right-hand side."""
    n = states.size
    where = np.full(J.size, -1, np.int64)
    for j in range(n):
        where[states[j]] = j
    m = n
    for j in range(n):
        r = policy[states[j]]
        m += row_ptr[r + 1] - row_ptr[r]
    I = np.empty(m, np.int64)
    K = np.empty(m, np.int64)
    V = np.empty(m)
    b = np.empty(n)
    k = 0
    for j in range(n):
        I[k], K[k], V[k] = j, j, 1.0
        k += 1
        r = policy[states[j]]
        b[j] = row_cost[r]
        for m_ in range(row_ptr[r], row_ptr[r + 1]):
            t = succ[m_]
            if where[t] >= 0:
                I[k], K[k], V[k] = j, where[t], -prob[m_]
                k += 1
            else:
                b[j] += prob[m_] * J[t]
    return I[:k], K[:k], V[:k], b


@kernel()
def improve(states, J, policy, state_ptr, row_ptr, succ, prob, row_cost, allowed, tie):
    """One policy improvement on a component: a state switches to a row lower than its own by
    more than ``tie`` times its value; the number of switches."""
    changed = 0
    for j in range(states.size):
        s = states[j]
        own = q_value(policy[s], J, row_ptr, succ, prob, row_cost)
        best, arg = own, policy[s]
        for r in range(state_ptr[s], state_ptr[s + 1]):
            if allowed[r]:
                q = q_value(r, J, row_ptr, succ, prob, row_cost)
                if q < best:
                    best, arg = q, r
        if best < own - tie * abs(own):
            policy[s] = arg
            changed += 1
    return changed


@kernel()
def symmetry(states, inside, state_ptr, row_ptr, succ, allowed):
    """The fraction of the allowed moves ``s -> t`` (atoms, ``t != s``) inside a component whose
    reverse ``t -> s`` is an allowed move too: 1 on grid worlds, near 0 on protocol models
    (:func:`ssprisk.operators.linalg.structural_symmetry`'s measure, atom by atom)."""
    moves = 0
    both = 0
    for s in states:
        for r in range(state_ptr[s], state_ptr[s + 1]):
            if not allowed[r]:
                continue
            for k in range(row_ptr[r], row_ptr[r + 1]):
                t = succ[k]
                if t == s or not inside[t]:
                    continue
                moves += 1
                back = False
                for r2 in range(state_ptr[t], state_ptr[t + 1]):
                    if allowed[r2]:
                        for k2 in range(row_ptr[r2], row_ptr[r2 + 1]):
                            if succ[k2] == s:
                                back = True
                                break
                    if back:
                        break
                both += back
    return both / moves if moves else 1.0
