r"""The solvers of one strongly connected component (:mod:`ssprisk.kernels.topological`, step 4).

Every function reads the model's flat rows (state ``s`` owns the rows ``state_ptr[s]:state_ptr[s +
1]``, row ``r`` the atoms ``row_ptr[r]:row_ptr[r + 1]``) or a component's copy of them
(:func:`gather`), and writes the component's values into the global ``J`` and its rows into
``policy``. The values of the states outside the component are final (they are solved first).
A row replaces the best one so far only if it is lower by more than ``tie`` times the best's
magnitude: among ties the first row is kept.
"""

from __future__ import annotations

import numpy as np

from ._jit import kernel

__all__ = ["gather", "sweep", "single", "dense_policy_iteration", "q_value"]


@kernel()
def q_value(r, J, row_ptr, succ, prob, row_cost):
    """:math:`c_r + \\sum_k p_k J(\\mathrm{succ}_k)`, the Q-value of row ``r``."""
    acc = row_cost[r]
    for k in range(row_ptr[r], row_ptr[r + 1]):
        acc += prob[k] * J[succ[k]]
    return acc


@kernel()
def gather(states, state_ptr, row_ptr, succ, prob, row_cost, allowed):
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
def sweep(states, J, policy, l_state, l_row, l_ptr, l_succ, l_prob, l_cost, tie):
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
def dense_policy_iteration(
    states, J, policy, enter, where, l_state, l_row, l_ptr, l_succ, l_prob, l_cost, tie, max_iter
):
    r"""Policy iteration on one component with exact dense evaluations, from the proper policy ``enter``.

    Each evaluation solves :math:`(I - P_{CC}) J_C = c + P_{C,\text{out}} J_\text{out}` by LU; a state
    switches to a row only when it is lower by more than ``tie`` times its value, so the
    values decrease monotonically and the iteration stops at a stable policy (False after
    ``max_iter`` improvements, or when an evaluation is not finite). ``where`` (int64, shape (S,),
    -1 everywhere) is scratch space for the local numbering, left as it was found.
    """
    n = states.size
    for j in range(n):
        where[states[j]] = j  # the local index (``where`` is -1 elsewhere, and again on return)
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
                if where[t] >= 0:
                    A[j, where[t]] -= l_prob[k]
                else:
                    b[j] += l_prob[k] * J[t]
        x = np.linalg.solve(A, b)
        if not np.all(np.isfinite(x)):
            break
        for j in range(n):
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
            where[states] = -1
            return True
    where[states] = -1
    return False


@kernel()
def single(s, J, policy, state_ptr, row_ptr, succ, prob, row_cost, allowed, tie):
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
