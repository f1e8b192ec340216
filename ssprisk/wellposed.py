r"""Well-posedness of risk-averse SSPs: Assumption 1, Proposition 2, and a correct certificate.

**Assumption 1** of the paper asks for an integer :math:`\tau` such that, under every policy
and from every state, the goal is reached within :math:`\tau` steps with positive
probability. It is decided exactly by a backward *attractor* computation on the transition
graph:

.. math::
    A_0 = \mathcal G, \qquad
    A_{k+1} = A_k \cup \{s : \text{every action } a \text{ has } T(A_k \mid s, a) > 0\},

and :math:`\tau` is the first :math:`k` with :math:`A_k = \mathcal S`
(:func:`check_assumption1`).

**Proposition 2** claims that then every policy's nested risk cost is at most
:math:`\tau\bar c/(1-p)` with :math:`p = \max_\pi P(s_\tau \ne s^g)`
(:func:`proposition2_bound`). That is true for the expectation, but **false for
risk-averse measures**: in the one-state example (cost 1, self-loop 0.5, goal 0.5) the
bound is 2 while :math:`\mathrm{CVaR}_{0.7}` gives 3.5 and :math:`\mathrm{CVaR}_{0.5}` is
infinite. The gap is in the proof's steps (7e)-(7f): the risk envelope reweights the
transition probabilities, so the probability of not reaching the goal has to be taken
under the worst-case (distorted) kernels, not the nominal ones.

**The robust certificate** (:func:`robust_certificate`) repairs this. Write
:math:`\rho_{s,a}` for the one-step risk measure at :math:`(s, a)` and
:math:`\mathbf 1_B` for the indicator of a set :math:`B`.

*Robust attractor.* The adversary of the dual representation can keep all the mass of
:math:`(s, a)` inside :math:`B` iff :math:`\rho_{s,a}(\mathbf 1_B) = 1` (the envelope is
closed, so the supremum is attained by some :math:`q` with :math:`q(B) = 1`). For
:math:`\mathrm{CVaR}_\varepsilon` and :math:`\mathrm{EVaR}_\varepsilon` this happens exactly
when :math:`T(B \mid s,a) \ge \varepsilon` (the envelope is :math:`q \le p/\varepsilon`,
resp. :math:`\mathrm{KL}(q\|p) \le \ln(1/\varepsilon)` and the cheapest :math:`q`
supported on :math:`B` has :math:`\mathrm{KL} = -\ln T(B)`); for the expectation when
:math:`T(B) = 1`; for the worst case when :math:`T(B) > 0`. So

.. math::
    A_{k+1} = A_k \cup \{s : \rho_{s,a}(\mathbf 1_{\mathcal S\setminus A_k}) < 1\
    \text{for every (resp. some) action } a\},

which for CVaR and EVaR reads :math:`T(A_k \mid s,a) > 1-\varepsilon`. "Every action"
certifies all policies; "some action" the existence of a robustly proper policy.

*Bound.* Let :math:`u_0 = \mathbf 1_{\mathcal S\setminus\mathcal G}` and
:math:`u_k(s) = \max_a \rho_{s,a}(u_{k-1})` (or with the action of a fixed policy): the
nested risk of the indicator "not yet at the goal". If :math:`\bar u_\tau = \max_s
u_\tau(s) < 1`, then every policy (resp. that policy) satisfies

.. math::  J(s, \pi) \le \frac{\tau \bar c}{1 - \bar u_\tau}.

*Proof.* Let :math:`J_n = \mathfrak D_\pi^n 0`, which increases to :math:`J(\cdot, \pi)`.
Each cost is at most :math:`\bar c`, so by monotonicity and translation invariance
:math:`J_{n+\tau} \le \tau\bar c + \rho^{(\tau)}(J_n(s_\tau))`, where
:math:`\rho^{(\tau)}` is the :math:`\tau`-fold nested composition. Since :math:`J_n = 0`
on the goal, :math:`J_n \le \|J_n\|_\infty \mathbf 1_{\mathcal S\setminus\mathcal G}`, and
monotonicity with positive homogeneity give :math:`\rho^{(\tau)}(J_n) \le
\|J_n\|_\infty u_\tau \le \|J_n\|_\infty \bar u_\tau`. Hence :math:`\|J_{n+\tau}\|_\infty
\le \tau\bar c + \bar u_\tau \|J_n\|_\infty`, and by induction (with :math:`\|J_n\|_\infty
\le n\bar c` for :math:`n \le \tau`) every :math:`\|J_n\|_\infty \le \tau\bar c/(1-\bar
u_\tau)`. :math:`\square`

For the expectation :math:`\bar u_\tau` is exactly Proposition 2's :math:`p`, so the bound
is the paper's; for a risk-averse measure :math:`\bar u_\tau \ge p` and the bound is larger
(and honest). On the one-state example, CVaR_0.7 gives :math:`\bar u_1 = 0.5/0.7` and the
bound 3.5, which is tight.

*Finite values.* Let :math:`F` be the largest set such that the robust ("some action")
attractor, computed with only the actions whose support lies in :math:`F`, covers
:math:`F`. Every state of :math:`F` has a finite value (the attractor's policy is robustly
proper on :math:`F`). If all costs outside the goal are positive, every state outside
:math:`F` has :math:`J^* = +\infty`: its actions either reach an infinite-valued state with
positive probability (and :math:`\rho \ge \mathbb E` for all measures here), or let the
adversary keep the process in the complement forever, paying at least :math:`\min c > 0`
per step. With zero costs the verdict "infinite" is not certain (``exact=False``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .mdp import SSP
from .risk import Expectation, RiskMeasure

__all__ = [
    "AssumptionCheck",
    "Prop2Bound",
    "RobustCertificate",
    "check_assumption1",
    "proposition2_bound",
    "robust_certificate",
    "robust_attractor",
    "Attractor",
    "bound_table",
]

#: A pair "escapes" a set B when rho(1_B) < 1 - ESCAPE_TOL.
ESCAPE_TOL = 1e-10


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


def _reverse_pairs(ssp: SSP) -> tuple[np.ndarray, np.ndarray]:
    """CSR-style map from a successor state to the pairs (s, a) that reach it.

    Returns ``(indptr, pairs)``: the flat pair indices ``s*A + a`` with a positive
    probability of moving to state ``t`` are ``pairs[indptr[t]:indptr[t+1]]``. Cached on
    the (immutable) SSP, since every attractor computation needs it.
    """
    cached = getattr(ssp, "_reverse_pairs_cache", None)
    if cached is not None:
        return cached
    S, A, K = ssp.succ.shape
    pos = ssp.prob > 0
    rows = ssp.succ[pos].astype(np.int64)
    cols = np.broadcast_to((np.arange(S)[:, None] * A + np.arange(A)[None, :])[:, :, None], (S, A, K))[pos]
    M = sp.csr_array((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(S, S * A))
    M.sum_duplicates()
    out = (M.indptr.astype(np.int64), M.indices.astype(np.int64))
    ssp._reverse_pairs_cache = out
    return out


def _gather(indptr: np.ndarray, data: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Concatenate ``data[indptr[r]:indptr[r+1]]`` over ``rows``, vectorized."""
    starts, stops = indptr[rows], indptr[rows + 1]
    counts = stops - starts
    total = int(counts.sum())
    if total == 0:
        return np.empty(0, dtype=data.dtype)
    offsets = np.repeat(starts - np.cumsum(counts) + counts, counts)
    return data[offsets + np.arange(total)]


def _attractor(ssp: SSP, escape, *, mode: str, allowed: np.ndarray | None = None) -> Attractor:
    """Generic backward attractor.

    ``escape(pairs, in_set)`` returns, for flat pair indices ``s*A + a``, a score that is
    < 1 when the pair counts as reaching ``in_set`` (a boolean mask of shape (S,)). The
    test only changes when a successor joins the set, so each pair is re-examined only
    then: the whole computation costs O(S A K^2) pair evaluations at most.
    """
    S, A = ssp.n_states, ssp.n_actions
    if mode not in ("all", "some"):
        raise ValueError(f"mode must be 'all' or 'some', got {mode!r}")
    if allowed is None:
        allowed = np.ones((S, A), dtype=bool)
    indptr, rev = _reverse_pairs(ssp)
    in_set = ssp.is_goal.copy()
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
        score = escape(pairs, in_set)
        ok = score < 1.0 - ESCAPE_TOL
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


def _graph_escape(ssp: SSP):
    A = ssp.n_actions

    def escape(pairs, in_set):
        s, a = pairs // A, pairs % A
        mass = (ssp.prob[s, a] * in_set[ssp.succ[s, a]]).sum(axis=-1)
        return np.where(mass > 0, 0.0, 1.0)

    return escape


def _risk_escape(ssp: SSP, risk: RiskMeasure):
    A = ssp.n_actions

    def escape(pairs, in_set):
        s, a = pairs // A, pairs % A
        outside = (~in_set[ssp.succ[s, a]]).astype(np.float64)
        # rho(1_B) depends on the mass P(B) alone for CVaR and EVaR; a closed-form score
        # with the same escape decision and ordering saves a root solve per layer
        score = risk._indicator_score((outside * ssp.prob[s, a]).sum(axis=-1), ESCAPE_TOL)
        return risk._value(outside, ssp.prob[s, a]) if score is None else score

    return escape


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
    return _attractor(ssp, _risk_escape(ssp, risk), mode=mode, allowed=allowed)


# --------------------------------------------------------------------------- Assumption 1
@dataclass(frozen=True)
class AssumptionCheck:
    """Result of :func:`check_assumption1`.

    Attributes
    ----------
    holds : bool
        Whether Assumption 1 holds.
    tau : int or None
        The smallest :math:`\\tau` (None when the assumption fails).
    layers : tuple of ndarray
        Attractor layers: ``layers[k]`` are the states first certain to reach the goal
        with positive probability within ``k`` steps under every policy.
    offending_states : ndarray of int
        States from which some policy avoids the goal forever (empty when it holds).
    """

    holds: bool
    tau: int | None
    layers: tuple = field(repr=False)
    offending_states: np.ndarray


def check_assumption1(ssp: SSP) -> AssumptionCheck:
    r"""Decide the paper's Assumption 1 exactly, by graph analysis.

    Computes :math:`A_0 = \mathcal G`, :math:`A_{k+1} = A_k \cup \{s : \forall a,\
    T(A_k \mid s,a) > 0\}`; :math:`\tau` is the first :math:`k` with :math:`A_k = \mathcal
    S`. If the layers stop short of :math:`\mathcal S`, every remaining state has an
    action that stays outside the attractor forever, so some policy never reaches the goal
    from there: those are the offending states.

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> r = ssprisk.check_assumption1(ssp)
    >>> r.holds, r.tau
    (True, 1)
    """
    att = _attractor(ssp, _graph_escape(ssp), mode="all")
    off = np.flatnonzero(att.layer_of < 0)
    holds = off.size == 0
    return AssumptionCheck(holds=holds, tau=att.depth if holds else None, layers=att.layers, offending_states=off)


def _indicator_risk(ssp: SSP, risk: RiskMeasure, k_max: int, *, policy=None, states=None) -> np.ndarray:
    """``max_s u_k(s)`` for ``k = 0..k_max``: the nested risk of "not yet at the goal".

    With ``policy`` the recursion follows that policy; otherwise it maximizes over actions.
    ``states`` restricts the max (and the recursion's support) to a mask.
    """
    u = (~ssp.is_goal).astype(np.float64)
    mask = np.ones(ssp.n_states, bool) if states is None else states
    out = [float(u[mask].max()) if mask.any() else 0.0]
    if policy is not None:
        succ, prob = ssp.policy_kernel(policy)
    for _ in range(k_max):
        if policy is None:
            u_new = risk._value(u[ssp.succ], ssp.prob).max(axis=1)
        else:
            u_new = risk._value(u[succ], prob)
        u = np.where(ssp.is_goal, 0.0, u_new)
        out.append(float(u[mask].max()) if mask.any() else 0.0)
    return np.array(out)


def _bound_from(u_bar: np.ndarray, c_bar: float, tau_min: int) -> tuple[float, int, np.ndarray]:
    taus = np.arange(len(u_bar))
    with np.errstate(divide="ignore", invalid="ignore"):
        bounds = np.where(u_bar < 1.0, taus * c_bar / (1.0 - u_bar), np.inf)
    bounds[: max(tau_min, 1)] = np.inf
    k = int(np.argmin(bounds))
    return float(bounds[k]), k, bounds


# --------------------------------------------------------------------------- Proposition 2
@dataclass(frozen=True)
class Prop2Bound:
    r"""Result of :func:`proposition2_bound`.

    Attributes
    ----------
    bound : float
        :math:`\tau\bar c/(1-p(\tau))` at the best :math:`\tau` (``inf`` if Assumption 1 fails).
    tau : int or None
        The :math:`\tau` that attains it.
    p : float
        :math:`p(\tau) = \max_\pi P(s_\tau \ne s^g)` at that :math:`\tau`.
    c_bar : float
        The cost bound :math:`\bar c`.
    tau_min : int or None
        Assumption 1's smallest :math:`\tau`.
    taus, ps, bounds : ndarray
        The scanned :math:`\tau` values with their :math:`p(\tau)` and bounds.
    """

    bound: float
    tau: int | None
    p: float
    c_bar: float
    tau_min: int | None
    taus: np.ndarray = field(repr=False)
    ps: np.ndarray = field(repr=False)
    bounds: np.ndarray = field(repr=False)


def proposition2_bound(ssp: SSP, tau: int | None = None, *, tau_max: int | None = None) -> Prop2Bound:
    r"""The paper's Proposition 2 bound :math:`\tau\bar c/(1 - p(\tau))`.

    :math:`p(\tau) = \max_\pi P(s_\tau \ne s^g \mid s_0 = s)`, maximized over policies and
    states, is computed exactly by the :math:`\tau`-step DP
    :math:`w_0 = \mathbf 1_{\mathcal S\setminus\mathcal G}`,
    :math:`w_k(s) = \max_a \sum_{s'} T(s'\mid s,a)\,w_{k-1}(s')`.

    The bound holds for the **expectation** only; for risk-averse measures use
    :func:`robust_certificate` (see the module docstring for the counterexample).

    Parameters
    ----------
    ssp : SSP
    tau : int, optional
        Use this :math:`\tau` (it must be at least Assumption 1's smallest one). By default
        the bound is minimized over :math:`\tau \in [\tau_{\min}, \tau_{\max}]`, since a larger
        :math:`\tau` can give a much smaller bound.
    tau_max : int, optional
        Upper end of the scan (default ``2 * tau_min + 10``).
    """
    chk = check_assumption1(ssp)
    c_bar = ssp.max_cost
    if not chk.holds:
        return Prop2Bound(np.inf, None, 1.0, c_bar, None, np.arange(0), np.arange(0.0), np.arange(0.0))
    tmin = chk.tau
    if tau is not None:
        if int(tau) < tmin:
            raise ValueError(f"tau = {tau} is below Assumption 1's smallest tau = {tmin}")
        lo, hi = int(tau), int(tau)
    else:
        lo, hi = tmin, int(tau_max) if tau_max is not None else 2 * tmin + 10
        if hi < lo:
            raise ValueError(f"tau_max = {tau_max} is below Assumption 1's smallest tau = {tmin}")
    ps = _indicator_risk(ssp, Expectation(), hi)
    bound, k, bounds = _bound_from(ps, c_bar, lo)
    sel = np.arange(lo, hi + 1)
    return Prop2Bound(bound, k, float(ps[k]), c_bar, tmin, sel, ps[sel], bounds[sel])


# --------------------------------------------------------------------------- robust certificate
@dataclass(frozen=True)
class RobustCertificate:
    r"""Result of :func:`robust_certificate`.

    Attributes
    ----------
    finite : bool
        Whether :math:`J^*` is finite at every state.
    all_policies_finite : bool or None
        Whether every policy has a finite value (None when computed with ``bound=False``).
    bound : float
        An upper bound on :math:`J^*` at every state (``inf`` when none applies).
    all_policies_bound : float
        An upper bound on every policy's value (``inf`` when none applies).
    tau : int or None
        Depth of the robust ("some action") attractor: the :math:`\tau` of the certificate.
    offending_states : ndarray of int
        States with :math:`J^* = +\infty` (no robustly proper policy from there).
    finite_states : ndarray of bool, shape (S,)
        Mask of the states with a finite :math:`J^*`.
    policy : ndarray of int, shape (S,)
        A robustly proper policy on the finite states (-1 elsewhere).
    allowed : ndarray of bool, shape (S, A)
        The actions that keep the process inside the finite states.
    u_bar : float
        :math:`\max_s u_\tau(s)` used in ``bound``.
    exact : bool
        Whether the "infinite" verdict is certain (all non-goal costs are positive).
    risk : RiskMeasure
    """

    finite: bool
    all_policies_finite: bool | None
    bound: float
    all_policies_bound: float
    tau: int | None
    offending_states: np.ndarray
    finite_states: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)
    allowed: np.ndarray = field(repr=False)
    u_bar: float
    exact: bool
    risk: RiskMeasure


def robust_certificate(
    ssp: SSP, risk: RiskMeasure, *, bound: bool = True, tau_max: int | None = None
) -> RobustCertificate:
    r"""Decide whether the nested risk values are finite, and bound them.

    See the module docstring for the conditions, the bound and its proof.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    bound : bool, optional
        Compute the bounds and the all-policies verdict (default True). Deciding
        finiteness alone is cheaper (the solvers use ``bound=False``).
    tau_max : int, optional
        The bound is minimized over :math:`\tau \in [\tau, \tau_{\max}]` (default
        ``2 * tau + 10``).

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> c = ssprisk.robust_certificate(ssp, ssprisk.CVaR(0.7))
    >>> c.finite, round(c.bound, 12)
    (True, 3.5)
    >>> ssprisk.robust_certificate(ssp, ssprisk.CVaR(0.5)).finite
    False
    """
    S, A = ssp.n_states, ssp.n_actions
    escape = _risk_escape(ssp, risk)
    # Largest F whose robust attractor, using only actions supported in F, covers F.
    allowed = np.ones((S, A), dtype=bool)
    while True:
        att = _attractor(ssp, escape, mode="some", allowed=allowed)
        F = att.layer_of >= 0
        new_allowed = np.all(F[ssp.succ] | (ssp.prob <= 0), axis=-1) & F[:, None]
        new_allowed[ssp.is_goal] = True
        if np.array_equal(new_allowed, allowed):
            break
        allowed = new_allowed
    finite = bool(F.all())
    off = np.flatnonzero(~F)
    pos_cost = bool(np.all(ssp.cost[~ssp.is_goal] > 0)) if S > 1 else True
    # The all-policies verdict costs a second attractor; the solvers (bound=False) skip it.
    att_all = _attractor(ssp, escape, mode="all") if bound else None
    all_finite = att_all.covers if bound else None
    b = b_all = np.inf
    u_bar = 1.0
    if bound:
        c_bar = ssp.max_cost
        if F.any():
            tau = att.depth
            hi = int(tau_max) if tau_max is not None else 2 * tau + 10
            pol = np.where(att.policy >= 0, att.policy, 0)
            u = _indicator_risk(ssp, risk, hi, policy=pol, states=F)
            b, k, _ = _bound_from(u, c_bar, max(tau, 1))
            u_bar = float(u[k])
            if not finite:
                b = np.inf  # a bound on J* everywhere does not exist
        if all_finite:
            tau_a = att_all.depth
            hi = int(tau_max) if tau_max is not None else 2 * tau_a + 10
            u = _indicator_risk(ssp, risk, hi)
            b_all, _, _ = _bound_from(u, c_bar, max(tau_a, 1))
            b = min(b, b_all)
    return RobustCertificate(
        finite=finite,
        all_policies_finite=all_finite,
        bound=float(b),
        all_policies_bound=float(b_all),
        tau=att.depth if finite else None,
        offending_states=off,
        finite_states=F,
        policy=att.policy,
        allowed=allowed,
        u_bar=u_bar,
        exact=pos_cost,
        risk=risk,
    )


def bound_table(ssps: dict, risks) -> pandas.DataFrame:  # noqa: F821
    """Proposition 2's bound and the robust bound against the exact values, for several SSPs.

    Parameters
    ----------
    ssps : dict of str to SSP
    risks : sequence of RiskMeasure

    Returns
    -------
    pandas.DataFrame
        Columns ``ssp, risk, tau, prop2_bound, J_max, prop2_holds, finite, robust_bound,
        robust_holds, J_s0``: ``J_max`` is :math:`\\max_s J^*(s)` (``inf`` if infinite).
    """
    import pandas as pd

    from .bellman import solve

    rows = []
    for name, ssp in ssps.items():
        p2 = proposition2_bound(ssp)
        for risk in risks:
            cert = robust_certificate(ssp, risk)
            if cert.finite:
                sol = solve(ssp, risk)
                J_max, J0 = float(sol.J.max()), sol.value_at()
            else:
                J_max = J0 = np.inf
            rows.append(
                {
                    "ssp": name,
                    "risk": risk.name,
                    "tau": p2.tau_min,
                    "prop2_bound": p2.bound,
                    "J_max": J_max,
                    "prop2_holds": bool(J_max <= p2.bound * (1 + 1e-9)),
                    "finite": cert.finite,
                    "robust_bound": cert.bound,
                    "robust_holds": bool(J_max <= cert.bound * (1 + 1e-9)) if cert.finite else None,
                    "J_s0": J0,
                }
            )
    return pd.DataFrame(rows)
