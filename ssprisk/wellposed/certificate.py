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

**The robust certificate** (:func:`finite_certificate` decides finiteness,
:func:`tau_bound` gives the bound below; :func:`ssprisk.robust_certificate` combines them with
a tighter bound from the value of a policy) repairs this. Write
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
proper on :math:`F`), and every state outside :math:`F` has no robustly proper policy: its
actions either reach such a state with positive probability, or let the adversary keep the
process in the complement forever. By the semantics of the values (the minimum over robustly
proper policies), those states have :math:`J^* = +\infty`, whatever the costs; with positive
costs no policy at all has a finite value there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.operators.bellman import block_values
from ssprisk.operators.graph import (
    Attractor,
    attractor,
    edge_reachers,
    graph_escape,
    robust_attractor,
    start_reach,
)
from ssprisk.risk import Expectation, RiskMeasure, check_risk

__all__ = [
    "AssumptionCheck",
    "Prop2Bound",
    "RobustCertificate",
    "check_assumption1",
    "finite_certificate",
    "finite_part",
    "proposition2_bound",
    "tau_bound",
    # re-exported from ssprisk.operators.graph, where they live
    "robust_attractor",
    "Attractor",
]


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
    >>> r = ssprisk.wellposed.check_assumption1(ssp)
    >>> r.holds, r.tau
    (True, 1)
    """
    att = attractor(check_ssp(ssp), graph_escape(ssp), mode="all")
    off = np.flatnonzero(att.layer_of < 0)
    holds = off.size == 0
    return AssumptionCheck(holds=holds, tau=att.depth if holds else None, layers=att.layers, offending_states=off)


def _indicator_risk(ssp: SSP, risk: RiskMeasure, k_max: int, *, policy=None, states=None, stop=None) -> np.ndarray:
    """``max_s u_k(s)`` for ``k = 0..k_max``: the nested risk of "not yet at the goal".

    With ``policy`` the recursion follows that policy; otherwise it maximizes over actions.
    ``states`` restricts the max (and the recursion's support) to a mask. With ``stop = (c_bar,
    tau_min)`` the recursion ends early once no later ``k`` can give a smaller bound
    ``k c_bar / (1 - u_k)``: every such bound is at least ``k c_bar``.
    """
    u = (~ssp.is_goal).astype(np.float64)
    mask = np.ones(ssp.n_states, bool) if states is None else states
    out = [float(u[mask].max()) if mask.any() else 0.0]
    # the pairs in play (the policy's, or every available one), selected and bucketed by width once
    S, A = ssp.n_states, ssp.n_actions
    pairs = np.arange(S) * A + ssp.check_policy(policy) if policy is not None else np.flatnonzero(ssp.available)
    blocks = ssp.pair_atoms(pairs)
    first = np.flatnonzero(np.r_[True, np.diff(pairs // A) != 0])  # each state's first pair
    best = np.inf
    for k in range(1, k_max + 1):
        values = block_values(risk, u, blocks, pairs.size)
        u = np.where(ssp.is_goal, 0.0, values if policy is not None else np.maximum.reduceat(values, first))
        out.append(float(u[mask].max()) if mask.any() else 0.0)
        if stop is not None and k >= stop[1]:
            c_bar = stop[0]
            if out[-1] < 1.0:
                best = min(best, k * c_bar / (1.0 - out[-1]))
            if (k + 1) * c_bar >= best:
                break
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
    :func:`ssprisk.robust_certificate` (see the module docstring for the counterexample).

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
    chk = check_assumption1(check_ssp(ssp))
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
    r"""Result of :func:`ssprisk.robust_certificate` (and of :func:`finite_certificate`).

    Attributes
    ----------
    finite : bool
        Whether :math:`J^*` is finite at every state.
    all_policies_finite : bool or None
        Whether every policy is robustly proper, so has a finite value (None unless asked for
        with ``all_policies=True``).
    bound : float
        An upper bound on :math:`J^*` at every state (``inf`` when none applies or none was
        asked for); ``bound_method`` says how it was obtained.
    all_policies_bound : float or None
        An upper bound on every policy's value (``inf`` when none applies; None unless
        asked for with ``all_policies=True``).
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
        :math:`\max_s u_\tau(s)` of the :math:`\tau`-step bound along ``policy`` (nan when
        that bound was not computed).
    traps : ndarray of int
        The offending states that cannot reach the goal under any policy at all (absorbing
        traps: dead ends and closed sets of non-goal states).
    risk : RiskMeasure
    bound_method : str
        ``"evaluation"`` (the certified value of ``policy``), ``"tau"`` (the :math:`\tau`-step
        bound along ``policy``), ``"all_policies"`` (the :math:`\tau`-step bound over every
        policy, when it is the smaller) or ``"none"``.
    reachable : ndarray of bool, shape (S,) or None
        The states the start reaches with positive probability under some policy (computed
        only when some value is infinite; None otherwise). Infinite values elsewhere concern
        no run from the start: the solvers then answer, with ``inf`` there
        (:attr:`start_finite`).
    """

    finite: bool
    all_policies_finite: bool | None
    bound: float
    all_policies_bound: float | None
    tau: int | None
    offending_states: np.ndarray
    finite_states: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)
    allowed: np.ndarray = field(repr=False)
    u_bar: float
    traps: np.ndarray
    risk: RiskMeasure
    bound_method: str = "none"
    reachable: np.ndarray | None = field(default=None, repr=False)

    @property
    def start_finite(self) -> bool:
        """Whether every state the start can reach has a finite :math:`J^*` (True when all do)."""
        return self.finite or bool(self.finite_states[self.reachable].all())

    @property
    def unreachable_infinite(self) -> np.ndarray:
        """The offending states the start cannot reach under any policy (int, sorted)."""
        if self.finite:
            return np.empty(0, dtype=np.int64)
        return np.flatnonzero(~self.finite_states & ~self.reachable)

    def unreachable_note(self) -> str:
        """The clause a solver's message adds for :attr:`unreachable_infinite` ("" when none)."""
        far = self.unreachable_infinite
        if not far.size:
            return ""
        return (
            f"; J = inf at {far.size} state(s) the start cannot reach ({_show(far)}: no robustly proper policy there)"
        )

    def describe(self, start: int | None = None) -> str:
        """Why the values are infinite, in words (the message of :class:`~ssprisk.IllPosedError`).

        ``start``, the SSP's initial state, is named when it is among the offending states.
        """
        off = self.offending_states
        at_start = " (including the start state)" if start is not None and not self.finite_states[start] else ""
        name = self.risk.name
        if isinstance(self.risk, Expectation):
            why = (
                f"the expected total cost is infinite at {off.size} state(s){at_start}: {_show(off)}. "
                "From these states every policy misses the goal with positive probability."
            )
        else:
            why = (
                f"the nested {name} values are infinite at {off.size} state(s){at_start}: {_show(off)}. "
                f"From these states no robustly proper policy exists: under every policy the adversary of "
                f"the {name} risk envelope can keep the process away from the goal with a reweighted "
                f"probability of 1 (for CVaR/EVaR: every action has T(states that reach the goal | s, a) "
                f"<= 1 - eps). The paper's Assumption 1 does not rule this out; see ssprisk.robust_certificate."
            )
        far = self.unreachable_infinite
        if far.size and self.start_finite:
            why += (
                " The start cannot reach any of them under any policy, so every value it can reach is finite: "
                "the solvers answer, with J = inf at those states."
            )
        elif far.size:
            why += f" Of these, {_show(far)} cannot be reached from the start."
        if self.traps.size:
            why += (
                f" States {_show(self.traps)} cannot reach the goal under any policy (absorbing traps): "
                "make them goal states, give them an action to the goal with a terminal cost, or add an exit."
            )
        return why


def _show(states: np.ndarray) -> str:
    return ", ".join(str(int(s)) for s in states[:10]) + (", ..." if states.size > 10 else "")


def finite_certificate(ssp: SSP, risk: RiskMeasure) -> RobustCertificate:
    r"""Decide which nested risk values are finite (the certificate without its bounds).

    Computes the largest set :math:`F` of the module docstring (*Finite values*) with a
    robustly proper policy on it. This is what the solvers need, and it costs a few robust
    attractors, linear in the transitions. :func:`ssprisk.robust_certificate` adds the bounds.

    Returns
    -------
    RobustCertificate
        With ``bound = inf``, ``all_policies_finite = None``, ``all_policies_bound = None``,
        ``u_bar = nan`` and ``bound_method = "none"``.

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> c = finite_certificate(ssp, ssprisk.CVaR(0.7))
    >>> c.finite, c.tau, c.offending_states.size
    (True, 1, 0)
    >>> finite_certificate(ssp, ssprisk.CVaR(0.5)).offending_states
    array([0])
    """
    check_ssp(ssp)
    check_risk(risk)
    att, F, allowed = _finite_set(ssp, risk)
    finite = bool(F.all())
    return RobustCertificate(
        finite=finite,
        all_policies_finite=None,
        bound=np.inf,
        all_policies_bound=None,
        tau=att.depth if finite else None,
        offending_states=np.flatnonzero(~F),
        finite_states=F,
        policy=att.policy,
        allowed=allowed,
        u_bar=np.nan,
        traps=_traps(ssp, F),
        risk=risk,
        reachable=None if finite else start_reach(ssp),
    )


def finite_part(ssp: SSP, cert: RobustCertificate) -> tuple[SSP, np.ndarray]:
    r"""The SSP on the finite states :math:`F` alone, with only the actions supported in :math:`F`.

    Its values are :math:`J^*` on :math:`F`: a robustly proper policy never uses an action that
    can reach a state outside :math:`F` (there :math:`J^* = \infty`), so removing those
    actions and states changes no finite value. For methods that need every value finite (the
    DCP), when the start cannot reach the infinite states (:attr:`RobustCertificate.start_finite`).

    Returns
    -------
    sub : SSP
        States renumbered in increasing order of ``states``; the other actions unavailable.
    states : ndarray of int
        The original index of each state of ``sub``.
    """
    if not cert.start_finite:
        raise ValueError("the start reaches a state with an infinite value: the finite part has no start")
    F, keep = cert.finite_states, cert.allowed & cert.finite_states[:, None]
    states = np.flatnonzero(F)
    new = np.cumsum(F) - 1
    succ, prob = ssp.succ[states], ssp.prob[states]
    own = np.broadcast_to(np.arange(states.size)[:, None, None], succ.shape)
    live = keep[states][:, :, None] & (prob > 0)
    sub_succ = np.where(live, new[succ], own)  # padding and dropped rows point at the state itself
    sub_prob = np.where(keep[states][:, :, None], np.where(live, prob, 0.0), 0.0)
    sub_prob[:, :, 0] += ~keep[states]  # a dropped action: a valid self-loop, marked unavailable
    tcost = None if ssp.outcome_cost is None else np.where(live, ssp.outcome_cost[states], 0.0)
    avail = keep[states]
    avail[ssp.is_goal[states]] = True
    sub = SSP.from_successors(sub_succ, sub_prob, ssp.cost[states], new[ssp.goals], int(new[ssp.start]),
                              available=avail, outcome_cost=tcost)  # fmt: skip
    return sub, states


def tau_bound(
    ssp: SSP, risk: RiskMeasure, tau: int, *, policy=None, states=None, tau_max: int | None = None
) -> tuple[float, float]:
    r"""The bound :math:`\tau\bar c/(1 - \bar u_\tau)` of the module docstring, minimized over :math:`\tau`.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    tau : int
        The smallest :math:`\tau` scanned (the depth of the attractor that makes
        :math:`\bar u_\tau < 1` possible).
    policy : array_like of int, shape (S,), optional
        Bound this policy's value (default: every policy's, maximizing over actions).
    states : ndarray of bool, shape (S,), optional
        Take :math:`\bar u_\tau` over these states only (default: all).
    tau_max : int, optional
        The largest :math:`\tau` scanned (default ``2 * tau + 10``). The scan stops early once
        :math:`k\bar c` exceeds the best bound found.

    Returns
    -------
    bound : float
        ``inf`` when every scanned :math:`\bar u_\tau` is 1.
    u_bar : float
        :math:`\bar u_\tau` at the minimizing :math:`\tau`.

    Notes
    -----
    The scan costs one application of the risk operator to all pairs in play per
    :math:`\tau`, so :math:`O(\tau\,\mathrm{nnz})` in all.
    """
    tau = max(int(tau), 1)
    hi = int(tau_max) if tau_max is not None else 2 * tau + 10
    u = _indicator_risk(ssp, risk, hi, policy=policy, states=states, stop=(ssp.max_cost, tau))
    b, k, _ = _bound_from(u, ssp.max_cost, tau)
    return b, float(u[k])


def _traps(ssp: SSP, F: np.ndarray) -> np.ndarray:
    """The states outside F that reach the goal under no policy (in the graph of all actions)."""
    if F.all():
        return np.empty(0, dtype=np.int64)
    pairs, succ, _ = ssp.positive_atoms(probabilities=False)
    reach = edge_reachers(pairs // ssp.n_actions, succ, np.ones(ssp.n_states, bool), ssp.is_goal)
    return np.flatnonzero(~reach & ~F)


def _finite_set(ssp: SSP, risk: RiskMeasure) -> tuple[Attractor, np.ndarray, np.ndarray]:
    """The largest F whose robust attractor, using only actions supported in F, covers F.

    Returns the attractor, the mask F and the allowed actions (those supported in F).
    """
    allowed = ssp.available
    while True:
        att = robust_attractor(ssp, risk, mode="some", allowed=allowed)
        F = att.layer_of >= 0
        supported = np.empty(ssp.n_states * ssp.n_actions, dtype=bool)
        for b in ssp.pair_blocks():
            supported[b.pairs] = np.all(F[b.succT] | (b.probT <= 0), axis=0)
        new_allowed = supported.reshape(F.size, -1) & F[:, None] & ssp.available
        new_allowed[ssp.is_goal] = ssp.available[ssp.is_goal]
        if np.array_equal(new_allowed, allowed):
            return att, F, allowed
        allowed = new_allowed
