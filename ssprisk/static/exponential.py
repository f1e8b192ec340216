r"""The exponential-utility model of an SSP: :math:`U^\pi(s) = E^\pi_s[e^{\beta C}]`, its
Bellman operator in certainty equivalents, and exact policy evaluation.

.. math::
    (T U)(s) = \min_a \big( M_a U + m_a \big)(s), \qquad M_a(s, s') = \textstyle\sum_k p_k
    e^{\beta c_k} [s'_k = s' \notin G], \quad m_a(s) = \textstyle\sum_k p_k e^{\beta c_k} [s'_k \in G],

with :math:`U = 1` on the goal. Everything is computed in certainty equivalents :math:`V = \log
U/\beta` (cost units, :math:`V = 0` on the goal), where :math:`(DV)(s) = \min_a
\mathrm{ERM}_\beta(c + V(s'))` and nothing overflows. At values :math:`\hat V` the *tilted*
kernel of a pair is :math:`q_k \propto p_k e^{\beta(c_k + \hat V(s'_k))}` (the maximizer of the
entropic risk's dual, :math:`\mathrm{ERM}_\beta(X) = E_q[X] - \mathrm{KL}(q \| p)/\beta`), and
:math:`R_a(s) = e^{\beta(Q_a(s) - \hat V(s))}` the ratio of one Bellman step to :math:`\hat U`; in
the rescaled coordinates :math:`U = \hat U u`, :math:`M_a` becomes :math:`R_a q` on the non-goal
atoms. The certificates (:mod:`ssprisk.static.certificates`) are built from these.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ssprisk.model.mdp import SSP
from ssprisk.operators.graph import visited
from ssprisk.static.grid import cost_floor, step_costs

__all__ = ["EntropicModel", "Factor", "LowRank", "evaluate_exponential", "update_factor"]


@dataclass(frozen=True)
class EntropicModel:
    r"""The part of an SSP the entropic DP works on: the states ``X`` the start reaches with the
    actions a proper policy can use (those whose successors have a finite expected cost).
    Each row's probabilities are renormalized to sum to 1 exactly: an ERM of small :math:`\beta`
    would otherwise carry their rounding error divided by :math:`\beta`."""

    succ: np.ndarray  # (S, A, K)
    p: np.ndarray  # (S, A, K), 0 on null atoms, rows summing to 1
    cost: np.ndarray  # (S, A, K) step costs, 0 on null atoms
    live: np.ndarray  # (S, A, K) bool
    allowed: np.ndarray  # (S, A) bool, False off X and on the goal
    states: np.ndarray  # (n,) the non-goal states of X
    is_goal: np.ndarray  # (S,)
    start: int
    J_E: np.ndarray  # (S,) expected costs to the goal (a lower bound on every ERM)
    cost_floor: float = 1.0  # the smallest positive step cost of the usable pairs (1: none is positive)

    @classmethod
    def build(cls, ssp: SSP, J_E: np.ndarray, allowed: np.ndarray) -> EntropicModel:
        succ, prob = ssp.succ, ssp.prob
        live = prob > 0
        cost = np.where(live, step_costs(ssp), 0.0)
        allowed = allowed & ~ssp.is_goal[:, None]
        src = np.broadcast_to(np.arange(ssp.n_states)[:, None, None], succ.shape)
        seen = visited(ssp.n_states, ssp.start, src, succ, live & allowed[:, :, None])  # over the usable actions
        allowed = allowed & seen[:, None]
        p = np.where(live, prob, 0.0)
        total = p.sum(axis=2, keepdims=True)
        p = p / np.where(total > 0, total, 1.0)
        states = np.flatnonzero(seen & ~ssp.is_goal)
        floor = cost_floor(ssp, allowed)
        return cls(succ, p, cost, live, allowed, states, ssp.is_goal, int(ssp.start), np.asarray(J_E, float), floor)

    def q_values(self, V: np.ndarray, beta: float, states: np.ndarray | None = None, *, with_error: bool = False):
        r""":math:`Q(s, a) = \mathrm{ERM}_\beta(c + V(s'))`, shape (n, A) over ``states`` (default
        all of X), ``inf`` on unusable actions and where a successor's value is infinite.

        Computed as :math:`x_\max + \log(1 + S)/\beta`, :math:`S = \sum_k p_k (e^{\beta(x_k -
        x_\max)} - 1)` (``expm1``/``log1p``): accurate to a few ulps of :math:`x` for every
        :math:`\beta`, where the plain log-sum-exp loses :math:`u/\beta`. With ``with_error``, also
        a bound on the relative error of :math:`e^{\beta(Q - V(s))}` (the ratio the certificates
        use): :math:`4u\beta(|x_\max| + |V(s)|) + ((K + 2)u + u|\log(1+S)|)/(1 + S)`."""
        st = self.states if states is None else states
        q, S, top, _ = self._erm_kernel(V, beta, st, tilt=False)
        if not with_error:
            return q
        return q, self._q_error(V, beta, st, S, top, q)

    def _erm_kernel(self, V, beta, st, *, tilt: bool):
        """:func:`ssprisk.kernels.entropic.erm_q_values` on the rows ``st``: ``(Q, S, top, q)``."""
        from ssprisk.kernels.entropic import erm_q_values  # compiled: loads numba on first use

        return erm_q_values(st, self.succ, self.p, self.cost, self.live, self.allowed, self.is_goal, V, beta, tilt)

    def _q_error(self, V, beta, st, S, top, q):
        """The relative error bound of :meth:`q_values` (see there), from the kernel's sums and maxima."""
        with np.errstate(invalid="ignore", divide="ignore"):
            log1 = np.log1p(S)
        K = self.succ.shape[2]
        u = np.finfo(float).eps
        # S: same-sign terms, each to 2u; the rows sum to 1 to (K + 1)u/2 (so an absolute (K + 2)u)
        with np.errstate(invalid="ignore"):
            err = 4 * u * beta * (np.abs(top) + np.abs(V[st])[:, None]) + ((K + 2) * u + 2 * u * np.abs(log1)) / (1 + S)
        return np.where(np.isfinite(q), err, np.inf)

    def gain(self, beta: float, states: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        r""":math:`(T\mathbf 1 - 1)(s) = \min_a \sum_k p_k (e^{\beta c_k} - 1)` (or for the given
        actions): what one step adds to the trivial bound :math:`U \ge 1`."""
        with np.errstate(over="ignore"):
            g = np.sum(self.p[states] * np.expm1(beta * self.cost[states]), axis=2)
        if actions is not None:
            return g[np.arange(states.size), actions[states]]
        return np.where(self.allowed[states], g, np.inf).min(axis=1)

    def reach(self, policy: np.ndarray) -> np.ndarray:
        """The non-goal states the start visits under ``policy`` (bool, shape (S,)), by one
        breadth-first search of the policy's graph on X."""
        st = self.states
        succ, live = self.succ[st, policy[st]], self.live[st, policy[st]]
        rows = np.broadcast_to(st[:, None], succ.shape)
        return visited(self.is_goal.size, self.start, rows, succ, live) & ~self.is_goal

    def tilted(self, V: np.ndarray, beta: float, states: np.ndarray):
        r"""At values ``V`` (finite on ``states``' successors or ``inf``): ``(gap, q, err)`` of shapes
        (n, A), (n, A, K), (n, A): :math:`R_a - 1` (``inf`` on unusable actions or infinite
        successors), the tilted distributions over the atoms, and the relative error of the
        computed :math:`R_a`."""
        Q, S, top, q = self._erm_kernel(V, beta, states, tilt=True)
        err = self._q_error(V, beta, states, S, top, Q)
        with np.errstate(invalid="ignore", over="ignore"):
            gap = np.where(np.isfinite(Q), np.expm1(beta * (Q - V[states][:, None])), np.inf)
        return gap, q, err

    def backward(self, policy: np.ndarray, within: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """The states of ``within`` (bool, shape (S,)) from which ``policy`` reaches ``seeds`` (bool)
        with positive probability, by one search of the reversed policy graph
        (:func:`~ssprisk.kernels.entropic.reaching`)."""
        from ssprisk.kernels.entropic import reaching  # compiled: loads numba on first use

        st = np.flatnonzero(within)
        succ, live = self.succ[st, policy[st]], self.live[st, policy[st]]
        return reaching(self.is_goal.size, st, succ, live, np.asarray(seeds, bool)) & within


#: A policy's factorization serves another policy at the same :math:`\beta` that acts differently on at
#: most this many states, by a Woodbury update (:class:`LowRank`): its cost is one solve per state changed
#: (0.3 ms each in a batch, on a grid of 10,000 states), against 20 ms for a new factorization.
LOW_RANK_MAX = 32

#: The update's capacitance matrix is used only below this condition number (else a new factorization).
LOW_RANK_COND = 1e8


@dataclass(frozen=True)
class Factor:
    r"""The sparse LU of :math:`I - \tilde M` for one policy on ``states``, rescaled at the values
    ``ref`` (on ``states``). By similarity it solves the system rescaled at any other values:
    :math:`\tilde M(V) = E^{-1} \tilde M(\text{ref}) E` with :math:`E = e^{\beta(V - \text{ref})}`,
    so one factorization serves a policy's refinements and the tilted horizons of its
    certificates (:mod:`ssprisk.static.certificates`). ``lu`` is a
    :class:`scipy.sparse.linalg.SuperLU` or a :class:`LowRank` update of one (another policy's
    factorization, corrected on the rows where the two policies differ)."""

    policy: np.ndarray
    states: np.ndarray
    ref: np.ndarray
    beta: float
    lu: object

    def covers(self, policy: np.ndarray, states: np.ndarray) -> bool:
        """Whether ``states`` lie in the factor's and ``policy`` acts there as the factor's does."""
        inside = np.array_equal(states, self.states) or bool(np.isin(states, self.states).all())
        return inside and np.array_equal(self.policy[self.states], policy[self.states])

    def solve(self, V: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        r""":math:`x` on ``states`` with :math:`(I - \tilde M(V))\, x = \text{rhs}`."""
        E = np.exp(self.beta * (V[self.states] - self.ref))
        with np.errstate(all="ignore"):
            return self.lu.solve(E * rhs) / E


class LowRank:
    r"""The solve of :math:`A + U D` from the LU of :math:`A` (Woodbury): :math:`U` the unit columns
    ``rows`` (k of them), :math:`D` of shape (k, n) the change of those rows. With :math:`Z = A^{-1} U`
    and the capacitance :math:`C = I_k + D Z` (``D`` sparse), :math:`(A + UD)^{-1} b = y - Z C^{-1} D y`,
    :math:`y = A^{-1} b`: one solve with :math:`A` and a k-by-k one per right side. ``cond`` is the
    condition number of :math:`C` (``inf`` when singular): :math:`\det C = \det(A + UD)/\det A`.
    ``policy`` is the policy whose system ``lu`` factors."""

    def __init__(self, lu, rows: np.ndarray, D, policy: np.ndarray):
        n, k = D.shape[1], rows.size
        U = np.zeros((n, k), order="F")
        U[rows, np.arange(k)] = 1.0
        self.base, self.D, self.policy = lu, D, policy  # policy: the one lu factors
        with np.errstate(all="ignore"):
            self.Z = np.atleast_2d(lu.solve(U).reshape(n, k))
            self.C = np.eye(k) + D @ self.Z
        self.cond = float(np.linalg.cond(self.C)) if np.all(np.isfinite(self.C)) else np.inf

    def solve(self, b: np.ndarray) -> np.ndarray:
        y = self.base.solve(b)
        return y - self.Z @ np.linalg.solve(self.C, self.D @ y)


def _kernel_rows(model: EntropicModel, policy: np.ndarray, beta: float, ref: np.ndarray, rows: np.ndarray,
                 st: np.ndarray):  # fmt: skip
    r"""The rows ``rows`` (states) of :math:`\tilde M` at the values ``ref`` (shape (S,)), as a sparse
    (k, n) matrix over the columns ``st`` (the states of the system, closed under ``policy``)."""
    a = policy[rows]
    succ, live, p = model.succ[rows, a], model.live[rows, a], model.p[rows, a]
    to_goal = model.is_goal[succ]
    x = beta * (model.cost[rows, a] + np.where(to_goal, 0.0, ref[succ]) - ref[rows, None])
    with np.errstate(over="ignore"):
        w = np.where(live, p * np.exp(x), 0.0)
    local = np.full(model.is_goal.size, -1)
    local[st] = np.arange(st.size)
    keep = live & ~to_goal
    r = np.broadcast_to(np.arange(rows.size)[:, None], succ.shape)
    return sp.csr_array((w[keep], (r[keep], local[succ[keep]])), shape=(rows.size, st.size))


def update_factor(model: EntropicModel, factor: Factor, policy: np.ndarray, beta: float, st: np.ndarray):
    """``factor`` (another policy's on ``st``, at ``beta``) turned into ``policy``'s by a
    :class:`LowRank` update, or None when the two differ on more than :data:`LOW_RANK_MAX` states,
    at another beta, or the update is ill-conditioned."""
    if factor is None or factor.beta != beta or not np.array_equal(factor.states, st):
        return None
    base = factor.lu.base if isinstance(factor.lu, LowRank) else factor.lu
    factored = factor.lu.policy if isinstance(factor.lu, LowRank) else factor.policy
    rows = st[factored[st] != policy[st]]
    if rows.size == 0 or rows.size > LOW_RANK_MAX:
        return None
    ref = np.zeros(model.is_goal.size)
    ref[st] = factor.ref
    with np.errstate(all="ignore"):
        D = _kernel_rows(model, factored, beta, ref, rows, st) - _kernel_rows(model, policy, beta, ref, rows, st)
    if not np.all(np.isfinite(D.data)):
        return None
    lr = LowRank(base, np.searchsorted(st, rows), D, factored)
    if not lr.cond < LOW_RANK_COND:
        return None
    return Factor(policy.copy(), st.copy(), factor.ref, float(beta), lr)


def _system(
    model: EntropicModel, policy: np.ndarray, beta: float, V_ref: np.ndarray, st: np.ndarray, *, rhs_only=False
):
    r"""The system for :math:`\delta` of :math:`U = e^{\beta V_\text{ref}}(1 + \delta)` on the states
    ``st`` (closed under ``policy``): :math:`(I - \tilde M)\delta = \sum_k p_k (e^{x_k} - 1)`, with
    :math:`\tilde M` the kernel rescaled by :math:`e^{\beta V_\text{ref}}` and :math:`x_k =
    \beta(c_k + V_\text{ref}(s'_k) - V_\text{ref}(s))`. The right side, the reference's residual, is
    computed with ``expm1``, so :math:`\delta` is accurate relative to its own size. Returns
    ``(I - M~, rhs)`` (``rhs_only``: ``(None, rhs)``), or None when the rescaled kernel overflows."""
    from ssprisk.kernels.entropic import policy_system  # compiled: loads numba on first use

    a = policy[st]
    rhs, w = policy_system(st, a, model.succ, model.p, model.cost, model.live, model.is_goal, V_ref, beta, not rhs_only)
    if not np.all(np.isfinite(rhs)) or not np.all(np.isfinite(w)):
        return None
    if rhs_only:
        return None, rhs
    succ, live = model.succ[st, a], model.live[st, a]
    to_goal = model.is_goal[succ]
    local = np.full(model.is_goal.size, -1)
    local[st] = np.arange(st.size)
    keep = live & ~to_goal
    rows = np.broadcast_to(np.arange(st.size)[:, None], succ.shape)
    M = sp.csc_array((w[keep], (rows[keep], local[succ[keep]])), shape=(st.size, st.size))
    return sp.eye_array(st.size, format="csc") - M, rhs


def _solve_scaled(model: EntropicModel, policy: np.ndarray, beta: float, V_ref: np.ndarray, st: np.ndarray, factor):
    """``(delta, factor)``: one rescaled solve (:func:`_system`), reusing ``factor`` when it is this
    policy's on these states, or updating it (:func:`update_factor`) when it is another policy's at this
    beta; ``(None, None)`` on overflow. A singular system (a closed class without the goal) gives
    non-finite entries, which :func:`evaluate_exponential` marks bad; so that an update never hides
    one, an updated solve that is not finite and above -1 everywhere is done again from a new
    factorization."""
    import scipy.sparse.linalg as spla  # on first use: import ssprisk stays fast

    if factor is not None and factor.states.size == st.size and factor.covers(policy, st):
        sysm = _system(model, policy, beta, V_ref, st, rhs_only=True)
        return (None, None) if sysm is None else (factor.solve(V_ref, sysm[1]), factor)
    updated = update_factor(model, factor, policy, beta, st)
    if updated is not None:
        sysm = _system(model, policy, beta, V_ref, st, rhs_only=True)
        if sysm is None:
            return None, None
        delta = updated.solve(V_ref, sysm[1])
        if np.all(np.isfinite(delta)) and np.all(delta > -1.0):
            return delta, updated
    sysm = _system(model, policy, beta, V_ref, st)
    if sysm is None:
        return None, None
    A, rhs = sysm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with np.errstate(all="ignore"):
            try:
                lu = spla.splu(A)
            except RuntimeError:  # exactly singular: the plain solve says where (inf, nan)
                return np.atleast_1d(spla.spsolve(A, rhs)), None
            return lu.solve(rhs), Factor(policy.copy(), st.copy(), V_ref[st].copy(), float(beta), lu)


def _policy_sweeps(model: EntropicModel, policy, beta: float, V: np.ndarray, st: np.ndarray, n: int) -> np.ndarray:
    V = V.copy()
    rows = np.arange(st.size)
    for _ in range(n):
        q = model.q_values(V, beta, st)[rows, policy[st]]
        V[st] = np.where(np.isfinite(q), q, V[st])
    return V


def evaluate_exponential(model: EntropicModel, policy: np.ndarray, beta: float, V_ref: np.ndarray, factor=None):
    r"""``(V, factor)``: :math:`V^\pi` on X (``inf`` where the policy's :math:`E[e^{\beta C}]` is
    infinite) and the :class:`Factor` of its last solve (None when there was none). ``factor``: a
    :class:`Factor` of another policy at this :math:`\beta` (the previous policy iteration step's),
    updated rather than factorized anew when the policies differ on few states (:func:`update_factor`).

    One solve on all of X; a state is *bad* when its solution is not positive and finite or it
    cannot reach the goal, and so is every state the policy leads to a bad one. (A positive
    solution on a strongly connected block proves its spectral radius below 1, by Perron-Frobenius;
    the certificate of :func:`certify_upper` checks this in the end.) The good states are solved
    again on their own, refined twice against the answer. When the rescaled system overflows
    (``V_ref`` far below the answer: large :math:`\beta`), the reference is first raised by
    sweeps of the policy's own operator."""
    X = np.zeros(model.is_goal.size, bool)
    X[model.states] = True
    st = model.states
    V = np.where(np.isfinite(V_ref), V_ref, np.where(np.isfinite(model.J_E), model.J_E, 0.0))
    V = np.where(model.is_goal, 0.0, V)
    first = True
    for _ in range(4):
        delta, factor = _solve_scaled(model, policy, beta, V, st, factor)
        for _ in range(8):
            if delta is not None and not np.any(np.isinf(delta)):
                break
            V = _policy_sweeps(model, policy, beta, V, st, 16)
            delta, factor = _solve_scaled(model, policy, beta, V, st, None)
        if delta is None:
            return np.full(V.size, np.inf), None
        fine = np.zeros(V.size, bool)
        fine[st] = np.isfinite(delta) & (delta > -1.0)
        if first or not fine[st].all():
            seeds = X & ~fine | X & ~model.backward(policy, X, model.is_goal)
            good = X & ~model.backward(policy, X, seeds) & ~seeds if seeds.any() else X
            first = False
        V = V.copy()
        V[st[good[st]]] += np.log1p(delta[good[st]]) / beta
        V[X & ~good] = np.inf
        # a refinement step leaves an error of about u times the condition: 1e-13 is reached in one
        settled = good[st].all() and np.max(np.abs(delta), initial=0.0) < 1e-13
        st = np.flatnonzero(good)
        if settled or st.size == 0:
            break
    return V, factor
