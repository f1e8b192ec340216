r"""The compiled risk-neutral pipeline: qualitative analysis, SCCs, and each SCC solved in order.

One call of :func:`solve_expectation` takes a model as flat arrays and returns its certified
minimal expected total cost, the way Storm's topological solver works:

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
   from the proper policy of step 1; a larger one by Gauss-Seidel value iteration from :math:`J = 0`
   (below :math:`J^*`, so the iterates increase to it) in the order the last search found its
   states (closest to the goal first), until a sweep changes no value by more than
   ``stop_abs`` or round-off (:math:`8 \epsilon \max J`), within a budget of work for all the
   components together and up to a size (slowly mixing and very large components are left to
   exact methods). From :math:`J = 0` the first sweeps raise the far values by about a step's
   cost each, like a wave, and then the iteration settles within a few sweeps, so the rate of
   the first sweeps does not predict the number needed: the budget is what bounds the work.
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

__all__ = ["solve_expectation", "OK", "FREE_CYCLE", "NOT_CONVERGED", "IMPROPER"]

#: The result codes of :func:`solve_expectation`.
OK, FREE_CYCLE, NOT_CONVERGED, IMPROPER = 0, 1, 2, 3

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
def _free_runs(row_state, row_ptr, succ, rev_ptr, rev_row, free, S):
    """Longest runs of free rows (Kahn), and whether every state was placed (no free cycle)."""
    remaining = np.zeros(S, np.int64)
    for r in range(free.size):
        if free[r]:
            remaining[row_state[r]] += row_ptr[r + 1] - row_ptr[r]
    g = np.zeros(S)
    has = np.zeros(S, np.bool_)
    for r in range(free.size):
        if free[r]:
            has[row_state[r]] = True
    queue = np.empty(S, np.int64)
    head = tail = 0
    for s in range(S):
        if remaining[s] == 0:
            queue[tail] = s
            tail += 1
    while head < tail:
        t = queue[head]
        head += 1
        if has[t]:
            g[t] += 1.0  # g(t) = 1 + max g(successors), the max accumulated below
        for j in range(rev_ptr[t], rev_ptr[t + 1]):
            r = rev_row[j]
            if free[r]:
                s = row_state[r]
                if g[t] > g[s]:
                    g[s] = g[t]
                remaining[s] -= 1
                if remaining[s] == 0:
                    queue[tail] = s
                    tail += 1
    return g, tail == S


@kernel()
def _components(state_ptr, row_ptr, succ, allowed, inside):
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
        call_s[0] = root
        call_r[0] = state_ptr[root]
        call_k[0] = -1
        index[root] = low[root] = counter
        counter += 1
        stack[sp] = root
        sp += 1
        on_stack[root] = True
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
                        call_s[depth] = w
                        call_r[depth] = state_ptr[w]
                        call_k[depth] = -1
                        index[w] = low[w] = counter
                        counter += 1
                        stack[sp] = w
                        sp += 1
                        on_stack[w] = True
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
def _q(r, J, row_ptr, succ, prob, row_cost):
    acc = row_cost[r]
    for k in range(row_ptr[r], row_ptr[r + 1]):
        acc += prob[k] * J[succ[k]]
    return acc


@kernel()
def _gather(states, state_ptr, row_ptr, succ, prob, row_cost, allowed):
    """The allowed rows of ``states``, copied in that order: (state_ptr, row, atom_ptr, succ, prob, cost)."""
    n_rows = 0
    n_atoms = 0
    for s in states:
        for r in range(state_ptr[s], state_ptr[s + 1]):
            if allowed[r]:
                n_rows += 1
                n_atoms += row_ptr[r + 1] - row_ptr[r]
    l_state = np.zeros(states.size + 1, np.int64)
    l_row = np.empty(n_rows, np.int64)
    l_ptr = np.zeros(n_rows + 1, np.int64)
    l_succ = np.empty(n_atoms, np.int64)
    l_prob = np.empty(n_atoms)
    l_cost = np.empty(n_rows)
    i = 0
    k = 0
    for j in range(states.size):
        s = states[j]
        for r in range(state_ptr[s], state_ptr[s + 1]):
            if not allowed[r]:
                continue
            l_row[i] = r
            l_cost[i] = row_cost[r]
            for m in range(row_ptr[r], row_ptr[r + 1]):
                l_succ[k] = succ[m]
                l_prob[k] = prob[m]
                k += 1
            i += 1
            l_ptr[i] = k
        l_state[j + 1] = i
    return l_state, l_row, l_ptr, l_succ, l_prob, l_cost


@kernel()
def _sweep(states, J, policy, l_state, l_row, l_ptr, l_succ, l_prob, l_cost, tie):
    """One Gauss-Seidel sweep of the Bellman operator over ``states`` (rows of :func:`_gather`); the largest change."""
    change = 0.0
    for j in range(states.size):
        s = states[j]
        best = np.inf
        arg = -1
        for i in range(l_state[j], l_state[j + 1]):
            q = l_cost[i]
            for k in range(l_ptr[i], l_ptr[i + 1]):
                q += l_prob[k] * J[l_succ[k]]
            if q < best - tie * abs(best) or arg < 0:
                best = q
                arg = l_row[i]
        d = abs(best - J[s])
        if d > change:
            change = d
        J[s] = best
        policy[s] = arg
    return change


@kernel()
def _dense_policy_iteration(states, J, policy, enter, l_state, l_row, l_ptr, l_succ, l_prob, l_cost, tie, max_iter):
    """Policy iteration on one component with exact dense evaluations, from the proper policy ``enter``.

    Each evaluation solves :math:`(I - P_{CC}) J_C = c + P_{C,\text{out}} J_\text{out}` by LU; a state
    switches to a row only when it is lower by more than ``tie`` times its value, so the
    values decrease monotonically and the iteration stops at a stable policy (False after
    ``max_iter`` improvements, or when an evaluation is singular).
    """
    n = states.size
    where = {}
    for j in range(n):
        where[states[j]] = j
    choice = np.empty(n, np.int64)  # the local row of each state
    for j in range(n):
        choice[j] = l_state[j]
        for i in range(l_state[j], l_state[j + 1]):
            if l_row[i] == enter[states[j]]:
                choice[j] = i
    A = np.empty((n, n))
    b = np.empty(n)
    for _ in range(max_iter):
        A[:] = 0.0
        for j in range(n):
            i = choice[j]
            A[j, j] = 1.0
            b[j] = l_cost[i]
            for k in range(l_ptr[i], l_ptr[i + 1]):
                t = l_succ[k]
                if t in where:
                    A[j, where[t]] -= l_prob[k]
                else:
                    b[j] += l_prob[k] * J[t]
        x = np.linalg.solve(A, b)
        for j in range(n):
            if not np.isfinite(x[j]):
                return False
            J[states[j]] = x[j]
        stable = True
        for j in range(n):
            best = np.inf
            arg = choice[j]
            for i in range(l_state[j], l_state[j + 1]):
                q = l_cost[i]
                for k in range(l_ptr[i], l_ptr[i + 1]):
                    q += l_prob[k] * J[l_succ[k]]
                if i == choice[j]:
                    current = q
                if q < best:
                    best = q
                    arg = i
            if best < current - tie * abs(current):
                choice[j] = arg
                stable = False
        if stable:
            for j in range(n):
                policy[states[j]] = l_row[choice[j]]
            return True
    return False


@kernel()
def _single(s, J, policy, state_ptr, row_ptr, succ, prob, row_cost, allowed, tie):
    """The closed-form value of a one-state component (False: only self-loops of probability 1)."""
    best = np.inf
    arg = -1
    for r in range(state_ptr[s], state_ptr[s + 1]):
        if not allowed[r]:
            continue
        stay = 0.0
        acc = row_cost[r]
        for k in range(row_ptr[r], row_ptr[r + 1]):
            t = succ[k]
            if t == s:
                stay += prob[k]
            else:
                acc += prob[k] * J[t]
        if stay >= 1.0:
            continue
        q = acc / (1.0 - stay)
        if q < best - tie * abs(best) or arg < 0:
            best = q
            arg = r
    J[s] = best
    policy[s] = arg
    return arg >= 0


@kernel()
def solve_expectation(state_ptr, row_state, row_ptr, succ, prob, row_cost, is_goal, stop_abs, max_work, max_states, dense_states, tie):
    r"""The pipeline of the module docstring on one model.

    Parameters
    ----------
    state_ptr : int64 array of shape (S + 1,)
    row_state : int64 array of shape (R,)
        The state of each row.
    row_ptr : int64 array of shape (R + 1,)
    succ : int64 array of shape (N,)
    prob : float64 array of shape (N,)
    row_cost : float64 array of shape (R,)
        Expected step costs, :math:`\ge 0`.
    is_goal : bool array of shape (S,)
    stop_abs : float
        A component's iteration stops when no sweep changes a value by more than this.
    max_work : float
        The Gauss-Seidel sweeps may visit this many times the model's atoms in all (then
        ``NOT_CONVERGED``).
    max_states : int
        Components of more states are not iterated (``NOT_CONVERGED`` at once).
    dense_states : int
        Components of at most this many states are solved exactly, by policy iteration with
        dense LU evaluations (slowly mixing small components cost no sweeps).
    tie : float
        A row replaces the best one so far only if its value is lower by more than ``tie``
        times the best's magnitude (the lowest row among ties is kept).

    Returns
    -------
    code : int
        ``OK``, ``FREE_CYCLE`` (free rows form a cycle), ``NOT_CONVERGED`` or ``IMPROPER``
        (the final greedy policy is not proper: round-off picked an improper row).
    J : float64 array of shape (S,)
        The values, ``inf`` outside :math:`F`, 0 on the goal.
    policy : int64 array of shape (S,)
        The greedy row of each state of :math:`F \setminus G` (-1 elsewhere).
    finite, allowed : bool arrays of shapes (S,), (R,)
    enter : int64 array of shape (S,)
        The proper policy of the last search (rows; -1 on the goal and outside :math:`F`).
    g : float64 array of shape (S,)
        Longest free runs.
    stats : float64 array
        ``[rho, e, c_min, c_mu, c_pos, c_pos_mu, G, sweeps, components, largest, depth, slack, dense]``:
        the residuals (round-off included), the smallest cost of an allowed row and of a
        policy row, the smallest positive ones (``inf`` if none), the longest free run, the
        sweeps run, the number of components, the largest one, the depth of the last search,
        the round-off slack included in ``rho`` and ``e``, and the components solved densely.
    """
    S = is_goal.size
    n_rows = row_ptr.size - 1
    rev_ptr, rev_row = _reverse_atoms(S, row_ptr, succ)
    finite, allowed, enter, rank, depth, layer = _almost_sure(row_state, row_ptr, succ, rev_ptr, rev_row, is_goal)
    unknown = finite & ~is_goal
    for r in range(n_rows):
        if not unknown[row_state[r]]:
            allowed[r] = False
    J = np.full(S, np.inf)
    policy = np.full(S, -1, np.int64)
    stats = np.zeros(13)
    for s in range(S):
        if is_goal[s]:
            J[s] = 0.0
    free = np.zeros(n_rows, np.bool_)
    for r in range(n_rows):
        free[r] = allowed[r] and row_cost[r] <= 0.0
    g, acyclic = _free_runs(row_state, row_ptr, succ, rev_ptr, rev_row, free, S)
    if not acyclic:
        return FREE_CYCLE, J, policy, finite, allowed, enter, g, stats
    comp_ptr, comp_states = _components(state_ptr, row_ptr, succ, allowed, unknown)
    n_comp = comp_ptr.size - 1
    sweeps = 0
    largest = 0
    work = max_work * succ.size  # atoms the sweeps may visit in all
    dense = 0
    # a run from s takes at least layer(s) steps, each costing at least the smallest cost: a
    # lower bound to start from (0 when some allowed row is free)
    c_low = np.inf
    for r in range(n_rows):
        if allowed[r] and row_cost[r] < c_low:
            c_low = row_cost[r]
    for s in range(S):
        if unknown[s]:
            J[s] = c_low * layer[s]
    for c in range(n_comp):
        a, b = comp_ptr[c], comp_ptr[c + 1]
        if b - a > largest:
            largest = b - a
        if b - a > max_states:
            return NOT_CONVERGED, J, policy, finite, allowed, enter, g, stats
        if b - a == 1:
            s = comp_states[a]
            if not _single(s, J, policy, state_ptr, row_ptr, succ, prob, row_cost, allowed, tie):
                return IMPROPER, J, policy, finite, allowed, enter, g, stats
            continue
        # closest to the goal first (the order of the last backward search), on a copy of the
        # component's allowed rows in that order: the sweeps then stream through memory
        states = comp_states[a:b].copy()
        states = states[np.argsort(rank[states])]
        local = _gather(states, state_ptr, row_ptr, succ, prob, row_cost, allowed)
        if b - a <= dense_states:
            if _dense_policy_iteration(states, J, policy, enter, *local, tie, 100):
                dense += 1
                continue
        converged = False
        size = local[3].size  # the atoms of one sweep
        while work >= size:
            change = _sweep(states, J, policy, *local, tie)
            sweeps += 1
            work -= size
            top = 0.0
            for i in range(states.size):
                if J[states[i]] > top:
                    top = J[states[i]]
            stop = max(stop_abs, 8.0 * _EPS * top)
            if change <= stop:
                converged = True
                break
        if not converged:
            stats[7] = sweeps
            return NOT_CONVERGED, J, policy, finite, allowed, enter, g, stats
    # the certificate's residuals at the final values and their greedy policy
    width = 1
    top = 0.0
    for r in range(n_rows):
        if row_ptr[r + 1] - row_ptr[r] > width:
            width = row_ptr[r + 1] - row_ptr[r]
    for s in range(S):
        if unknown[s] and J[s] > top:
            top = J[s]
    slack = width * _EPS * top
    rho = 0.0
    e = 0.0
    c_min = np.inf
    c_mu = np.inf
    c_pos = np.inf
    c_pos_mu = np.inf
    G = 0.0
    for s in range(S):
        if not unknown[s]:
            continue
        if g[s] > G:
            G = g[s]
        best = np.inf
        arg = -1
        for r in range(state_ptr[s], state_ptr[s + 1]):
            if not allowed[r]:
                continue
            c = row_cost[r]
            if c < c_min:
                c_min = c
            if 0.0 < c < c_pos:
                c_pos = c
            q = _q(r, J, row_ptr, succ, prob, row_cost)
            if q < best - tie * abs(best) or arg < 0:
                best = q
                arg = r
        policy[s] = arg
        if J[s] - best > rho:
            rho = J[s] - best
        if best - J[s] > e:
            e = best - J[s]
        c = row_cost[arg]
        if c < c_mu:
            c_mu = c
        if 0.0 < c < c_pos_mu:
            c_pos_mu = c
    # the greedy policy must be proper: a backward search from the goal over its rows
    reached = is_goal.copy()
    queue = np.empty(S, np.int64)
    head = tail = 0
    for s in range(S):
        if is_goal[s]:
            queue[tail] = s
            tail += 1
    while head < tail:
        t = queue[head]
        head += 1
        for j in range(rev_ptr[t], rev_ptr[t + 1]):
            r = rev_row[j]
            s = row_state[r]
            if not reached[s] and unknown[s] and policy[s] == r:
                reached[s] = True
                queue[tail] = s
                tail += 1
    stats[0] = rho + slack
    stats[1] = e + slack
    stats[2] = c_min
    stats[3] = c_mu
    stats[4] = c_pos
    stats[5] = c_pos_mu
    stats[6] = G
    stats[7] = sweeps
    stats[8] = n_comp
    stats[9] = largest
    stats[10] = depth
    stats[11] = slack
    stats[12] = dense
    for s in range(S):
        if unknown[s] and not reached[s]:
            return IMPROPER, J, policy, finite, allowed, enter, g, stats
    return OK, J, policy, finite, allowed, enter, g, stats
