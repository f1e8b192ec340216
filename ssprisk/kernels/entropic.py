r"""The entropic (exponential-utility) Bellman steps of static ERM and EVaR, one pass each.

Operators of :mod:`ssprisk.static.exponential` and :mod:`ssprisk.static.certificates`, on the rows
``st`` of an :math:`(S, A, K)` model:

* the certainty-equivalent Q-values :math:`Q(s, a) = \mathrm{ERM}_\beta(c + V(s'))`, as
  :math:`x_{\max} + \log(1 + \sum_k p_k\, \mathrm{expm1}(\beta (x_k - x_{\max})))/\beta`
  (:func:`erm_q_values`);
* a policy's rescaled system :math:`(I - \tilde M)\delta = \sum_k p_k\,\mathrm{expm1}(x_k)`, its
  right side and the weights :math:`p_k e^{x_k}` of :math:`\tilde M` (:func:`policy_system`);
* the log of one step of the power iteration of the divergence certificate,
  :math:`\log \min_a \sum_k p_k e^{\beta c_k + y(s'_k)}` over the non-goal atoms, by a
  log-sum-exp shifted by the row's maximum (:func:`log_min_step`), and the pruning of its
  candidate to the largest set on which the step grows by :math:`\lambda` (:func:`prune_growth`);
* the expectations :math:`E_{q_a}[h]` of a horizon under the tilted distributions
  (:func:`expected_over_atoms`), and the states from which a policy's graph reaches a set
  (:func:`reaching`).

Sums over the atoms are plain running sums, each term of one sign: their relative error is at most
:math:`(K - 1)u`, which the error bounds of the callers count. ``exp``, ``expm1``, ``log`` and
``log1p`` are the C library's, correctly rounded to within an ulp; ``expm1(0) = 0``, ``exp(0) =
1`` and ``exp(-inf) = 0`` are exact and need no call.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import kernel

__all__ = ["erm_q_values", "expected_over_atoms", "log_min_step", "policy_system", "prune_growth", "reaching"]


@kernel()
def erm_q_values(st, succ, p, cost, live, allowed, is_goal, V, beta, tilt):
    r"""``(Q, S_sum, top, q)``: the ERM Q-values of the rows ``st``, shape (n, A) (``inf`` on
    unusable actions and where a successor's value is infinite), the sums :math:`S = \sum_k
    p_k\,\mathrm{expm1}(\beta d_k)` (0 on unusable actions) and the maxima :math:`x_{\max}` (which the error bound of
    :meth:`ssprisk.static.exponential.EntropicModel.q_values` needs), and with ``tilt`` the
    tilted distributions :math:`q_k \propto p_k e^{\beta(x_k - x_{\max})}`, shape (n, A, K)
    (else an empty array)."""
    n, (A, K) = st.size, succ.shape[1:]
    Q, S_sum, top = np.empty((n, A)), np.empty((n, A)), np.empty((n, A))
    q = np.zeros((n, A, K)) if tilt else np.zeros((0, A, K))
    x, terms = np.empty(K), np.empty(K)
    for i in range(n):
        s = st[i]
        for a in range(A):
            m = -np.inf
            for k in range(K):
                if live[s, a, k]:
                    t = succ[s, a, k]
                    x[k] = cost[s, a, k] + (0.0 if is_goal[t] else V[t])
                else:
                    x[k] = -np.inf
                m = max(m, x[k])
            ok = math.isfinite(m)
            top[i, a] = m
            if allowed[s, a]:
                total = 0.0
                for k in range(K):
                    d = x[k] - m if (live[s, a, k] and ok) else 0.0
                    if d != 0.0:  # the maximal and the null atoms add expm1(0) = 0
                        total += p[s, a, k] * math.expm1(beta * d)
                S_sum[i, a] = total
                Q[i, a] = m + math.log1p(total) / beta if ok else np.inf
            else:  # Q is inf, and its S is never read
                S_sum[i, a], Q[i, a] = 0.0, np.inf
            if tilt:
                mass = 0.0
                for k in range(K):
                    if live[s, a, k] and ok:
                        d = x[k] - m
                        terms[k] = p[s, a, k] * math.exp(beta * d) if d != 0.0 else p[s, a, k]
                    else:
                        terms[k] = 0.0
                    mass += terms[k]
                mass = mass if mass > 0.0 else 1.0
                for k in range(K):
                    q[i, a, k] = terms[k] / mass
    return Q, S_sum, top, q


@kernel()
def policy_system(st, act, succ, p, cost, live, is_goal, V, beta, weights):
    r"""``(rhs, w)`` of the rescaled system of the policy ``act`` (one action per row of ``st``) at
    the values ``V``: :math:`x_k = \beta(c_k + V(s'_k) - V(s))` (:math:`V = 0` on the goal),
    ``rhs[i]`` :math:`= \sum_k p_k\, \mathrm{expm1}(x_k)` over the live atoms, and with
    ``weights`` ``w[i, k]`` :math:`= p_k e^{x_k}` (0 on the null atoms), shape (n, K) (else an
    empty array). Overflow gives ``inf``, which the caller checks."""
    n, K = st.size, succ.shape[2]
    rhs = np.empty(n)
    w = np.zeros((n, K)) if weights else np.zeros((0, K))
    for i in range(n):
        s, a = st[i], act[i]
        total = 0.0
        for k in range(K):
            if live[s, a, k]:
                t = succ[s, a, k]
                x = beta * (cost[s, a, k] + (0.0 if is_goal[t] else V[t]) - V[s])
                total += p[s, a, k] * math.expm1(x)
                if weights:
                    w[i, k] = p[s, a, k] * math.exp(x)
        rhs[i] = total
    return rhs, w


@kernel()
def _log_min_row(s, succ, logp, cost, is_goal, y, beta, allowed, z):
    # log min_a sum_k p_k e^{beta c_k + y(s'_k)} at the state s (z: scratch of size K)
    A, K = succ.shape[1:]
    best = np.inf
    for a in range(A):
        if not allowed[s, a]:
            continue
        m = -np.inf
        for k in range(K):
            t = succ[s, a, k]
            z[k] = logp[s, a, k] + beta * cost[s, a, k] + (-np.inf if is_goal[t] else y[t])
            m = max(m, z[k])
        if math.isfinite(m):
            total = 0.0
            for k in range(K):  # exp(0) = 1 and exp(-inf) = 0 exactly: no call for those
                d = z[k] - m
                total += 1.0 if d == 0.0 else (0.0 if d == -np.inf else math.exp(d))
            lse = m + math.log(total)
        else:
            lse = -np.inf
        if lse < best:
            best = lse
    return best


@kernel()
def log_min_step(st, succ, logp, cost, is_goal, y, beta, allowed, out):
    r"""``out[s] = log min_a sum_k p_k e^{beta c_k + y(s'_k)}`` on the rows ``st`` (goal atoms
    dropped; ``inf`` where no action is allowed), written into ``out`` (shape (S,))."""
    z = np.empty(succ.shape[2])
    for i in range(st.size):
        out[st[i]] = _log_min_row(st[i], succ, logp, cost, is_goal, y, beta, allowed, z)


@kernel()
def prune_growth(st, succ, logp, cost, is_goal, y, beta, allowed, keep, log_lambda, pred_ptr, pred):
    r"""The largest subset :math:`K` of ``keep`` (bool, shape (S,); changed in place and returned)
    on which :math:`x = e^y` on :math:`K`, 0 elsewhere, grows by :math:`\lambda`: :math:`z(s) -
    y(s) \ge \log\lambda` for every :math:`s \in K`, :math:`z` the step of :func:`log_min_step`
    (``-inf`` off the rows ``st``). A worklist: a state that fails leaves, and only its
    predecessors (``pred[pred_ptr[t]:pred_ptr[t + 1]]``: the states with an allowed action that
    may reach ``t``) are checked again. :math:`z` only falls as states leave, so what fails once
    fails for every smaller set, and the result is the one largest such set; every state of it
    is checked against the final set."""
    S, K = y.size, succ.shape[2]
    z = np.empty(K)
    yk = np.where(keep, y, -np.inf)
    row = np.full(S, False)
    for i in range(st.size):
        row[st[i]] = True
    stack = np.empty(S, np.int64)
    queued = np.zeros(S, np.bool_)
    top = 0
    for s in range(S):
        if keep[s]:
            zs = _log_min_row(s, succ, logp, cost, is_goal, yk, beta, allowed, z) if row[s] else -np.inf
            if not zs - yk[s] >= log_lambda:
                stack[top] = s
                top += 1
                queued[s] = True
    while top > 0:
        top -= 1
        t = stack[top]
        queued[t] = False
        keep[t] = False
        yk[t] = -np.inf
        for j in range(pred_ptr[t], pred_ptr[t + 1]):
            r = pred[j]
            if keep[r] and not queued[r]:
                zr = _log_min_row(r, succ, logp, cost, is_goal, yk, beta, allowed, z) if row[r] else -np.inf
                if not zr - yk[r] >= log_lambda:
                    stack[top] = r
                    top += 1
                    queued[r] = True
    return keep


@kernel()
def expected_over_atoms(st, succ, is_goal, q, h):
    r"""``E[i, a]`` :math:`= \sum_k q_{i a k}\, h(s'_k)` on the rows ``st`` (:math:`h = 0` on the
    goal): the expectation of ``h`` under the distributions ``q`` of shape (n, A, K)."""
    n, A, K = q.shape
    E = np.empty((n, A))
    for i in range(n):
        s = st[i]
        for a in range(A):
            total = 0.0
            for k in range(K):
                t = succ[s, a, k]
                total += q[i, a, k] * (0.0 if is_goal[t] else h[t])
            E[i, a] = total
    return E


@kernel()
def reaching(S, rows, succ, live, seeds):
    r"""The states (bool, shape (S,)) from which the edges :math:`\text{rows}[i] \to
    \text{succ}[i, k]` (where ``live``) lead to a ``seeds`` state, the seeds included: a search
    from the seeds along the reversed edges, each edge followed once."""
    n, K = succ.shape
    start = np.zeros(S + 1, np.int64)  # the reversed edges into each state, as a CSR list
    for i in range(n):
        for k in range(K):
            if live[i, k]:
                start[succ[i, k] + 1] += 1
    for t in range(S):
        start[t + 1] += start[t]
    fill = start[:S].copy()
    pred = np.empty(start[S], np.int64)
    for i in range(n):
        for k in range(K):
            if live[i, k]:
                t = succ[i, k]
                pred[fill[t]] = rows[i]
                fill[t] += 1
    out = seeds.copy()
    stack = np.flatnonzero(seeds).astype(np.int64)
    stack = np.concatenate((stack, np.empty(S, np.int64)))
    top = int(seeds.sum())
    while top > 0:
        top -= 1
        t = stack[top]
        for j in range(start[t], start[t + 1]):
            s = pred[j]
            if not out[s]:
                out[s] = True
                stack[top] = s
                top += 1
    return out
