r"""Static entropic risk (ERM) of the total cost: :math:`\min_\pi \mathrm{ERM}_\beta(C^\pi)`, solved
and certified.

:math:`\mathrm{ERM}_\beta(C) = \tfrac1\beta \log E[e^{\beta C}]` (:math:`\beta > 0` risk averse;
:math:`\beta \to 0` the expectation). Minimizing it is minimizing :math:`U^\pi(s) = E^\pi_s[e^{\beta
C}]`, an exponential-utility SSP (:mod:`ssprisk.static.exponential`). The entropic risk is time
consistent (:math:`\mathrm{ERM}_\beta(X) = \mathrm{ERM}_\beta(\mathrm{ERM}_\beta(X \mid \mathcal
F))`), so the minimum over history-dependent policies is attained by a stationary one, greedy for
:math:`U^*` (Su, Petrik & Grand-Clément, AAAI 2025, for transient MDPs): :func:`solve_erm` is
policy iteration and every answer carries a certified bracket (:mod:`ssprisk.static.certificates`).

**Finiteness.** :math:`\mathrm{ERM}^*_\beta(s_0) < \infty` iff some policy has :math:`\rho(M_\pi) <
1` on the states it visits from :math:`s_0`. The finite :math:`\beta` form an interval :math:`(0,
\beta_c)` (:math:`E[e^{\beta C}]` grows with :math:`\beta`); beyond it the answer is ``ill_posed``
with a proof of divergence, and :func:`critical_beta` brackets :math:`\beta_c` between a
certified-finite and a certified-infinite :math:`\beta`. For a geometric cost with
:math:`P(C > k) = q^k`, :math:`\beta_c = \log(1/q)`: the tail's decay rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssprisk.operators.bellman import argmin_keep
from ssprisk.static.certificates import certify_lower, certify_upper, infinite_certificate
from ssprisk.static.exponential import EntropicModel, evaluate_exponential
from ssprisk.status import ILL_POSED, MAX_ITER, OPTIMAL, OPTIMAL_INACCURATE

__all__ = ["ERMResult", "solve_erm", "evaluate_erm", "critical_beta", "relative_error"]

#: Sweeps of the lower bound (:func:`_sweep`) before :func:`solve_erm` first tries to prove the start
#: infinite: a divergent start is usually plain after a few sweeps, and the proof costs more than one.
SWEEPS_BEFORE_PROOF = 32

#: The sweeps of the lower bound grow geometrically (as many as done so far, at least this many at a
#: time): the total stays within twice what the start's finiteness needs.
MIN_SWEEPS = 8

#: The power iteration of a proof tried during the sweeps runs at least this many steps (and half the
#: sweeps done): the certificate's candidate needs a few of its pruning periods to settle.
MIN_PROOF_STEPS = 50


def relative_error(value: float, lower: float, upper: float, floor: float = 0.0) -> float:
    r"""The certified error of ``value`` in the bracket ``[lower, upper]``, relative to
    :math:`\max(|\text{value}|, \text{floor})` (``inf`` when a side of the bracket is missing).

    ``floor`` is the smallest positive step cost (:func:`ssprisk.static.grid.cost_floor`): a value
    of 0 (a free path to the goal) has no relative error, and any run that pays at all pays at
    least ``floor``, so below it the bound is absolute in units of that cost. The nested solvers'
    bounds are relative to :math:`\max(J, c_+)` in the same way
    (:attr:`ssprisk.solvers.certification.ErrorBound.scale`); with every step cost positive the
    value is at least ``floor`` and the bound is plainly relative."""
    if not (np.isfinite(lower) and np.isfinite(upper)):
        return np.inf
    return float(max(upper - value, value - lower) / max(abs(value), floor, 1e-300))


@dataclass(frozen=True)
class ERMResult:
    r"""The minimal (or a policy's) entropic risk from the start, with its certified bracket.

    ``value`` is :math:`\mathrm{ERM}_\beta(C)` in cost units, ``lower``/``upper`` the certified
    bracket (``-inf``/``inf`` where a side has no certificate), ``V`` the certainty equivalents
    of every state (``nan`` off the states the start reaches), ``policy`` a stationary optimal
    policy, ``status`` one of ``optimal`` (bracket within the tolerance), ``optimal_inaccurate``,
    ``ill_posed`` (certified infinite), ``max_iter`` (finiteness undecided)."""

    beta: float
    value: float
    lower: float
    upper: float
    V: np.ndarray
    policy: np.ndarray
    status: str
    message: str
    evaluations: int = 0
    floor: float = 0.0

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.upper))

    @property
    def relative_error(self) -> float:
        """:func:`relative_error` of the bracket (relative to ``max(|value|, floor)``)."""
        return relative_error(self.value, self.lower, self.upper, self.floor)


def _sweep(model: EntropicModel, V: np.ndarray, beta: float, n: int) -> np.ndarray:
    r"""``n`` steps of :math:`V \leftarrow DV` on X: from a lower bound :math:`V \le DV` (such as
    :math:`J_{\mathbb E}`) they rise monotonically towards :math:`V^*` and stay lower bounds."""
    V = V.copy()
    for _ in range(n):
        V[model.states] = model.q_values(V, beta).min(axis=1)
    return V


def _improve(model: EntropicModel, V: np.ndarray, beta: float, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The greedy policy of ``V`` (``inf`` allowed), keeping ``policy``'s action unless another is
    better by more than :data:`~ssprisk.operators.bellman.TIE_RTOL` (the nested solvers' tie rule,
    :func:`~ssprisk.operators.bellman.argmin_keep`: ties never switch, so a zero-cost tie cannot
    close an improper cycle, and a larger tolerance would stop at a suboptimal policy on values of
    1e13 and more); and the states where it changed."""
    st = model.states
    with np.errstate(invalid="ignore"):  # inf + TIE_RTOL * inf where every action is infinite: kept
        act = argmin_keep(model.q_values(V, beta), policy[st])
    better = act != policy[st]
    new = policy.copy()
    new[st[better]] = act[better]
    return new, st[better]


def solve_erm(
    model: EntropicModel,
    beta: float,
    policy0: np.ndarray,
    *,
    tol: float = 1e-8,
    max_iter: int = 200,
    max_sweeps: int = 4096,
    decide: bool = True,
    V0: np.ndarray | None = None,
) -> ERMResult:
    r""":math:`\min_\pi \mathrm{ERM}_\beta(C^\pi)` from the start, by policy iteration from
    ``policy0`` with the certificates of the module.

    Howard's policy iteration on X with infinite values allowed
    (:func:`~ssprisk.static.exponential.evaluate_exponential`): a state
    whose policy value is infinite switches to any action whose successors all have finite
    values. When the start stays infinite with no such switch left, the lower bounds (:func:`_sweep`
    from :math:`J_{\mathbb E}`) are raised and their greedy policy is the next start (it becomes
    finite at the start when the optimum is). Ends when no state improves; the bracket is
    certified. With ``decide``, a start that stays infinite is proved so (status ``ill_posed``)
    or reported undecided (``max_iter``). ``V0``: values to start the evaluations from (those of a
    nearby beta; default the expected costs)."""
    V_lo = np.where(model.is_goal, 0.0, model.J_E)
    V_lo = np.where(np.isfinite(V_lo), V_lo, 0.0)
    policy = np.asarray(policy0, dtype=np.int64).copy()
    st = model.states
    bad = ~model.allowed[st, policy[st]]
    if bad.any():  # an unusable action of the starting policy: take the best usable one
        policy[st[bad]] = np.argmin(model.q_values(V_lo, beta)[bad], axis=1)
    V, factor = evaluate_exponential(model, policy, beta, V_lo if V0 is None else np.where(np.isfinite(V0), V0, V_lo))
    sweeps, evaluations = 0, 1
    for _ in range(max_iter):
        new, changed = _improve(model, V, beta, policy)
        if changed.size == 0:
            if np.isfinite(V[model.start]):
                return _result(model, beta, V, V_lo, policy, tol, evaluations, factor)
            if sweeps >= max_sweeps:
                break
            n = min(max(MIN_SWEEPS, sweeps), max_sweeps - sweeps)
            V_lo, sweeps = _sweep(model, V_lo, beta, n), sweeps + n
            if decide and sweeps >= SWEEPS_BEFORE_PROOF:
                proved = infinite_certificate(model, beta, beta * V_lo, n_iter=max(MIN_PROOF_STEPS, sweeps // 2))
                if proved[model.start]:
                    return _infinite(model, beta, proved, policy, evaluations)
            new = policy.copy()
            new[st] = np.argmin(model.q_values(V_lo, beta), axis=1)
            if np.array_equal(new, policy):
                continue
        policy = new
        V, factor = evaluate_exponential(model, policy, beta, np.where(np.isfinite(V), V, V_lo), factor)
        evaluations += 1
    return _undecided(model, beta, V_lo, policy, evaluations, sweeps, decide)


def _bracket(model, beta, V, V_lo, policy, tol, *, single: bool, factor=None):
    r"""The certified bracket ``(lower, upper, value, status)`` at the start. For the optimum, the
    states the final policy leaves infinite must be proved infinite (else the lower bound falls
    back to :math:`J_{\mathbb E}`, below every ERM)."""
    v0 = float(V[model.start])
    st = model.states
    # with V finite on X, both bounds read the tilted kernels at V: computed once, on X
    tilt = (st, *model.tilted(V, beta, st)) if np.all(np.isfinite(V[st])) else None
    hi = certify_upper(model, V, beta, policy, factor, tilt)
    if single:
        lo = certify_lower(model, V, beta, policy, single=True, factor=factor, tilt=tilt)
    else:
        bad = np.zeros(V.size, bool)
        bad[st] = ~np.isfinite(V[st])
        proved = infinite_certificate(model, beta, beta * V_lo, wanted=bad) if bad.any() else bad
        L = np.where(proved, np.inf, np.where(np.isfinite(V), V, V_lo))
        same = tilt if np.array_equal(L, V) else None  # the kernels at V are those at L
        lo = certify_lower(model, L, beta, policy, factor=factor, tilt=same) if not (bad & ~proved).any() else -np.inf
        lo = max(lo, float(model.J_E[model.start]) * (1 - 1e-12))
    err = relative_error(v0, lo, hi, model.cost_floor)
    return lo, hi, v0, OPTIMAL if err <= tol else OPTIMAL_INACCURATE


def _result(model, beta, V, V_lo, policy, tol, evaluations, factor) -> ERMResult:
    lo, hi, v0, status = _bracket(model, beta, V, V_lo, policy, tol, single=False, factor=factor)
    msg = f"ERM_{beta:g}: certified in [{lo:.17g}, {hi:.17g}] after {evaluations} policy evaluations"
    if status != OPTIMAL:
        msg += (
            "; the lower bound needs every near-optimal policy to reach the goal (a zero-cost cycle among them "
            "leaves it void: the nested solvers collapse such cycles, this bound does not yet) and the states "
            "left infinite proved so"
        )
    return ERMResult(beta, v0, lo, hi, V, policy, status, msg, evaluations, model.cost_floor)


def _infinite(model, beta, proved, policy, evaluations) -> ERMResult:
    msg = (f"ERM_{beta:g} is infinite from the start: E[exp(beta C)] diverges under every policy "
           f"(certified on {int(proved.sum())} states; beta is beyond the critical value)")  # fmt: skip
    V = np.where(proved, np.inf, np.nan)
    return ERMResult(beta, np.inf, np.inf, np.inf, V, policy, ILL_POSED, msg, evaluations)


def _undecided(model, beta, V_lo, policy, evaluations, sweeps, decide) -> ERMResult:
    # each computed sweep is the exact one to a few ulps, and D is nonexpansive: the errors add up
    lo = float(V_lo[model.start]) * (1.0 - 8.0 * (sweeps + 1) * np.finfo(float).eps)
    if decide:
        proved = infinite_certificate(model, beta, beta * V_lo)
        if proved[model.start]:
            return _infinite(model, beta, proved, policy, evaluations)
    msg = (f"ERM_{beta:g}: no policy with a finite value found after {sweeps} sweeps and {evaluations} "
           "evaluations, and no proof that none exists (beta may be at the critical value); "
           f"lower bound {lo:.6g}")  # fmt: skip
    return ERMResult(beta, np.inf, lo, np.inf, np.full(V_lo.size, np.nan), policy, MAX_ITER, msg, evaluations)


def evaluate_erm(model: EntropicModel, policy: np.ndarray, beta: float, *, tol: float = 1e-8) -> ERMResult:
    r""":math:`\mathrm{ERM}_\beta` of the total cost of a stationary ``policy`` from the start,
    certified (the certificates of :mod:`ssprisk.static.certificates` for the single policy)."""
    policy = np.asarray(policy, dtype=np.int64)
    V0 = np.where(model.is_goal, 0.0, np.where(np.isfinite(model.J_E), model.J_E, 0.0))
    V, factor = evaluate_exponential(model, policy, beta, V0)
    if not np.isfinite(V[model.start]):
        proved = infinite_certificate(model, beta, beta * V0, policy=policy)
        if proved[model.start]:
            return ERMResult(beta, np.inf, np.inf, np.inf, np.where(proved, np.inf, np.nan), policy, ILL_POSED,
                             f"ERM_{beta:g} of the policy is infinite (certified)", 1)  # fmt: skip
        return ERMResult(beta, np.inf, -np.inf, np.inf, np.full(V0.size, np.nan), policy, MAX_ITER,
                         f"ERM_{beta:g} of the policy: its system has no positive solution, undecided", 1)  # fmt: skip
    lo, hi, v0, status = _bracket(model, beta, V, V0, policy, tol, single=True, factor=factor)
    msg = f"ERM_{beta:g} of the policy: certified in [{lo:.17g}, {hi:.17g}]"
    return ERMResult(beta, v0, lo, hi, V, policy, status, msg, 1, model.cost_floor)


def critical_beta(model: EntropicModel, policy0: np.ndarray, *, rtol: float = 1e-3, max_steps: int = 40):
    r"""A bracket ``(finite, infinite)`` on the critical :math:`\beta_c` of the start: ERM is
    certified finite at ``finite`` and certified infinite at ``infinite`` (``0``/``inf`` when
    no such point was found). Bisection in :math:`\log\beta`; stops at a point it cannot
    decide."""
    lo, hi = 0.0, np.inf
    beta = 1.0 / max(float(model.J_E[model.start]), 1e-12)
    policy = policy0
    for _ in range(max_steps):
        r = solve_erm(model, beta, policy, tol=np.inf)
        if r.finite:
            lo, policy = beta, r.policy
        elif r.status == ILL_POSED:
            hi = beta
        else:
            break
        if np.isfinite(hi) and lo > 0 and hi / lo - 1 <= rtol:
            break
        beta = beta * 4 if not np.isfinite(hi) else beta / 4 if lo == 0 else np.sqrt(lo * hi)
    return lo, hi
