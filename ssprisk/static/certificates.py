r"""Certified brackets for the exponential-utility SSP: sub- and super-solutions along the tilted
horizon, and a proof of divergence.

Notation of :mod:`ssprisk.static.exponential`: values :math:`\hat V` (so :math:`\hat U = e^{\beta
\hat V}`), ratios :math:`R_a = (M_a \hat U + m_a)/\hat U`, tilted distributions :math:`q_a`, and
:math:`\tilde Q_a h = R_a\, E_{q_a}[h]` (``h = 0`` on the goal), the rescaled kernel.

**Upper** (a policy :math:`\pi`). Let :math:`e = \max_s (R_\pi - 1)_+` (the evaluation's residual)
and :math:`h > 0` the *tilted horizon* of :math:`\pi`, :math:`h \ge 1 + \tilde Q_\pi h - \eta` with
:math:`\eta < 1` (a linear solve, checked). For :math:`W = \hat U (1 + t h)`, :math:`t = e/(1-\eta)`:
:math:`T_\pi W = \hat U R_\pi + t \hat U \tilde Q_\pi h \le \hat U (1 + e + t(h - 1 + \eta)) = W`, and
:math:`T_\pi W \le W` with :math:`W` finite gives :math:`U^\pi \le W` (monotonicity:
:math:`T_\pi^k W \le W` and :math:`T_\pi^k W \to U^\pi`, as :math:`\rho(M_\pi) < 1` by the positive
:math:`h`). So :math:`V^\pi(s_0) \le \hat V(s_0) + \log(1 + t h(s_0))/\beta`.

**Lower** (the optimum). If :math:`L \le TL` then :math:`L \le U^*` (for any :math:`\mu` with finite
:math:`U^\mu(s_0)`: :math:`L \le T^k L \le T_\mu^k L \to U^\mu` on the states :math:`\mu` visits).
Take :math:`L = \hat U (1 - t h)`, :math:`h` the largest tilted horizon over the *tight* actions
(:math:`R_a - 1 < \tau`; a policy iteration for the maximum, finite when those actions reach the
goal: positive costs make every tight policy proper), :math:`L = +\infty` on states proved infinite.
:math:`(TL \ge L)(s)` is :math:`R_a (1 - t E_{q_a} h) \ge 1 - t h(s)` for every action: linear in
:math:`t`, at most the residual short at :math:`t = 0`, and growing at rate :math:`\ge 1 - \eta` on the
tight actions, so the least :math:`t` that satisfies all is explicit; it is checked on every action.
Then :math:`V^*(s_0) \ge \hat V(s_0) + \log(1 - t h(s_0))/\beta`. Both bounds are :math:`\approx`
residual :math:`\times` tilted horizon, free of :math:`e^{\beta V}`, for every :math:`\beta`.

**Infinite.** If :math:`x \ge 0` and :math:`\lambda > 1` satisfy :math:`\min_a M_a x \ge \lambda x`,
then :math:`U^* = TU^* \ge \min_a M_a U^* \ge \lambda^k x/\max x` wherever :math:`x > 0` (:math:`U^*
\ge 1`), so :math:`U^* = \infty` there, and at every state all of whose usable actions reach such a
state with positive probability. Zero-cost end components (a tight policy that never reaches the
goal) leave the lower bound void (the nested solvers collapse them, :mod:`ssprisk.solvers.collapse`;
this bound does not yet): the answer is then ``optimal_inaccurate``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ssprisk.static.exponential import EntropicModel, update_factor

__all__ = ["certify_lower", "certify_upper", "infinite_certificate", "TIGHT", "DEFLATION_ROUNDS"]

#: Actions whose one-step ratio exceeds 1 by less than this count as tight in the lower bound.
TIGHT = 1e-9

#: The policy iteration for the largest tilted horizon switches an action only when it gains more
#: than this (relative). Not the value iterations' tie rule (:data:`ssprisk.operators.bellman.TIE_RTOL`,
#: 1e-14): horizons come from a sparse solve whose relative error grows with the horizon itself, and a
#: switch on that noise would cycle to ``max_iter`` and void the bound, while a missed gain is safe
#: (the sub-solution is checked on every action whatever ``h`` is, :func:`certify_lower`).
HORIZON_RTOL = 1e-12

#: The lower bound adds the actions that fail its check to the tight ones and tries again, at most
#: this many times: each round needs a policy iteration for the largest tilted horizon, and a check
#: that fails twice more is a sign of a sub-solution of another shape (a zero-cost cycle).
LOWER_ROUNDS = 3

#: The divergence certificate checks its candidate every this many power steps: a check is a
#: pruning loop of several steps, and the candidate changes little from one step to the next.
PRUNE_EVERY = 25

#: The power iteration keeps :math:`\log x` (relative to its maximum, 0) at least this: finite, so that
#: a state the iteration reaches late stays a candidate (:math:`x > 0`), and twice the log of the
#: smallest subnormal double (-745) below the maximum, so that it changes no log-sum-exp of the
#: states above it (:math:`e^{-1490}` vanishes next to any term within -745 of the row's largest).
LOG_FLOOR = -1490.0

#: Rounds of the divergence certificate's deflation (:func:`infinite_certificate`): each proves
#: the fastest-diverging part left, so a model with more parts of different growth rates than
#: this leaves the rest unproved (the lower bound is then void, never wrong).
DEFLATION_ROUNDS = 8

_U = np.finfo(float).eps


def _horizon(model: EntropicModel, states, gap, q, err, mu: np.ndarray, factor=None, V=None):
    r"""The tilted horizon of the policy ``mu`` (one action index per row of ``states``, closed
    under ``mu``): :math:`h = 1 + \tilde Q_\mu h`, and :math:`\eta` (with round-off) such that
    :math:`h \ge 1 + \tilde Q_\mu h - \eta`; ``(None, inf)`` when there is no positive solution.
    ``factor`` (a :class:`~ssprisk.static.exponential.Factor` at this beta on a closed superset
    of ``states``, with the values ``V``) spares the factorization: :math:`\tilde Q_\mu` is the
    evaluation's rescaled kernel at ``V``, and a factor of a policy that differs from ``mu`` on few
    states is updated (:func:`~ssprisk.static.exponential.update_factor`). The check of :math:`\eta` is
    computed either way."""
    import scipy.sparse.linalg as spla  # on first use: import ssprisk stays fast

    S = model.is_goal.size
    rows = np.arange(states.size)
    R = 1.0 + gap[rows, mu]
    qm = q[rows, mu] * R[:, None]
    succ = model.succ[states, mu]
    h = np.zeros(S)
    full = None if factor is None else _as_policy(model, states, mu, factor.policy)
    if factor is not None and not factor.covers(full, states):
        factor = update_factor(model, factor, full, factor.beta, factor.states)  # None: too many changes
    if factor is not None:
        h[factor.states] = factor.solve(V, np.ones(factor.states.size))
    else:
        local = np.full(S, -1)
        local[states] = rows
        keep = (qm > 0) & ~model.is_goal[succ] & (local[succ] >= 0)
        M = sp.csc_array((qm[keep], (np.broadcast_to(rows[:, None], succ.shape)[keep], local[succ[keep]])),
                         shape=(states.size, states.size))  # fmt: skip
        with np.errstate(all="ignore"):
            h[states] = np.atleast_1d(spla.spsolve(sp.eye_array(states.size, format="csc") - M, np.ones(states.size)))
    hl = h[states]
    if not (np.all(np.isfinite(hl)) and np.all(hl >= 1.0 - 1e-9)):
        return None, np.inf
    E = np.sum(qm * np.where(model.is_goal[succ], 0.0, h[succ]), axis=1)
    K = q.shape[2]
    slack = (K + 4) * _U * (E + hl) + err[rows, mu] * E
    return h, float(max(0.0, np.max(E + 1.0 - hl + slack, initial=0.0)))


def _as_policy(model: EntropicModel, states, mu, base: np.ndarray) -> np.ndarray:
    # the full policy that takes mu on states and base elsewhere
    out = base.copy()
    out[states] = mu
    return out


def _tilted(model: EntropicModel, V: np.ndarray, beta: float, st: np.ndarray, tilt):
    """:meth:`~ssprisk.static.exponential.EntropicModel.tilted` on the rows ``st``, taken from ``tilt``
    (``(states, gap, q, err)`` at the same ``V`` and ``beta`` on sorted ``states`` that hold ``st``)
    when given: each row depends on its own state only, so the rows are the same numbers."""
    if tilt is None:
        return model.tilted(V, beta, st)
    states, gap, q, err = tilt
    if np.array_equal(states, st):
        return gap, q, err
    i = np.searchsorted(states, st)
    if not (i.size == 0 or (i[-1] < states.size and np.array_equal(states[i], st))):
        raise ValueError("tilt: its states do not hold the rows asked for")
    return gap[i], q[i], err[i]


def certify_upper(model: EntropicModel, V: np.ndarray, beta: float, policy: np.ndarray, factor=None, tilt=None
                  ) -> float:  # fmt: skip
    """A certified upper bound on :math:`\\mathrm{ERM}_\\beta` of ``policy`` from the start, from its
    values ``V`` (``inf``: none). ``tilt``: the tilted kernels at ``V`` (:func:`_tilted`), if already
    computed. See the module."""
    st = np.flatnonzero(model.reach(policy))
    if not np.all(np.isfinite(V[st])):
        return np.inf
    gap, q, err = _tilted(model, V, beta, st, tilt)
    mu = policy[st]
    h, eta = _horizon(model, st, gap, q, err, mu, factor, V)
    if h is None or not eta < 1.0:
        return np.inf
    rows = np.arange(st.size)
    e = float(np.max(np.maximum(gap[rows, mu], 0.0) + err[rows, mu] * (1.0 + gap[rows, mu]), initial=0.0))
    t = 1.01 * e / (1.0 - eta)  # 1% above the least: a margin over the round-off of e and eta
    return float(V[model.start] + np.log1p(t * h[model.start]) / beta)


def _max_horizon(model: EntropicModel, states, gap, q, err, tight, mu: np.ndarray, factor=None, V=None,
                 max_iter: int = 20):  # fmt: skip
    """Policy iteration for the largest tilted horizon over the ``tight`` pairs, from ``mu``."""
    rows = np.arange(states.size)
    for _ in range(max_iter):
        h, eta = _horizon(model, states, gap, q, err, mu, factor, V)
        if h is None:
            return None, np.inf
        with np.errstate(invalid="ignore"):  # inf * 0 off the tight pairs
            val = np.where(tight, (1.0 + gap) * _expected_all(model, q, h, states), -np.inf)
        best = np.argmax(val, axis=1)
        better = val[rows, best] > val[rows, mu] * (1 + HORIZON_RTOL) + 1e-300
        if not better.any():
            return h, eta
        mu = np.where(better, best, mu)
    return None, np.inf


def _expected_all(model: EntropicModel, q: np.ndarray, h: np.ndarray, states: np.ndarray) -> np.ndarray:
    # E_q[h] per pair, h = 0 on the goal
    from ssprisk.kernels.entropic import expected_over_atoms  # compiled: loads numba on first use

    return expected_over_atoms(states, model.succ, model.is_goal, q, h)


def certify_lower(model: EntropicModel, V: np.ndarray, beta: float, policy: np.ndarray, *, single: bool = False,
                  factor=None, tilt=None) -> float:  # fmt: skip
    """A certified lower bound on :math:`\\mathrm{ERM}^*_\\beta(s_0)` (``single``: on ``policy``'s
    own) from values ``V``, finite on the states the bound needs (``-inf``: none). ``V = inf``
    marks states proved infinite (the caller's duty). ``tilt``: the tilted kernels at ``V``
    (:func:`_tilted`), if already computed. See the module."""
    st = np.flatnonzero(model.reach(policy)) if single else model.states[np.isfinite(V[model.states])]
    gap, q, err = _tilted(model, V, beta, st, tilt)
    rows = np.arange(st.size)
    mu = policy[st]
    consider = np.zeros(gap.shape, bool)  # the actions T (or T_pi) minimizes over
    if single:
        consider[rows, mu] = True
    else:
        consider[:] = model.allowed[st]
    low = (1.0 + gap) * (1.0 - err) - 1.0  # the pessimistic R_a - 1
    tight = consider & np.isfinite(gap) & (gap < TIGHT)
    tight[rows, mu] = True
    for _ in range(LOWER_ROUNDS):
        h, eta = _max_horizon(model, st, gap, q, err, tight, mu, factor, V)
        if h is None or not eta < 1.0:
            return -np.inf
        E = _expected_all(model, q, h, st)
        # 1% above the least t the tight pairs allow, so that the check below holds beyond round-off
        t = 1.01 * float(np.max(np.where(tight, np.maximum(-low, 0.0), 0.0)) / (1.0 - eta))
        # every action: R (1 - t E) >= 1 - t h(s), R pessimistic (an infinite successor: L = inf there)
        with np.errstate(invalid="ignore", over="ignore"):
            ok = ~consider | ~np.isfinite(gap) | (low - t * (1.0 + low) * E + t * h[st][:, None] >= 0)
        if ok.all():
            break
        tight |= ~ok
    else:
        return -np.inf
    th = t * h[model.start]
    return float(V[model.start] + np.log1p(-th) / beta) if th < 1.0 else -np.inf


def _log_step(model: EntropicModel, y: np.ndarray, beta: float, allowed: np.ndarray, logp: np.ndarray) -> np.ndarray:
    # log of min_a (M_a x)(s) for x = exp(y) on the non-goal states (the goal's share dropped)
    from ssprisk.kernels.entropic import log_min_step  # compiled: loads numba on first use

    out = np.full(y.size, -np.inf)
    log_min_step(model.states, model.succ, logp, model.cost, model.is_goal, y, beta, allowed, out)
    return out


def _log_p(model: EntropicModel) -> np.ndarray:
    """log p of every atom (-inf on the null ones), taken once per certificate."""
    with np.errstate(divide="ignore"):
        return np.log(model.p)


def infinite_certificate(model: EntropicModel, beta: float, y0: np.ndarray, *, policy=None, n_iter: int = 2000,
                         wanted=None):  # fmt: skip
    r"""The divergence certificate of the module: search :math:`x = e^y \ge 0` with :math:`\min_a M_a x
    \ge \lambda x`, :math:`\lambda = 1 + 10^{-9}`, by power iteration of :math:`x \mapsto \min_a M_a
    x` from ``y0`` (over ``policy``'s actions only, if given), pruning the states that fail. Returns
    the states proved infinite (bool, shape (S,)), none when no certificate is found in ``n_iter``
    steps.

    **Deflation.** The power iteration converges to the fastest-diverging part of the model and
    leaves the slower ones at the floor of its range, where they fail the check; so once a set
    :math:`I` is proved infinite, the search runs again on the other states, with :math:`x = 0` on
    :math:`I` and without the actions that enter :math:`I` (:math:`U^* = \infty` on every such
    action, so :math:`U^* = \min` over the others wherever one is left; where none is, the
    closure has marked the state already). Each round proves the fastest-diverging part left,
    until every ``wanted`` state (bool, shape (S,); default the start) is proved, a round finds
    nothing, or :data:`DEFLATION_ROUNDS` rounds have run."""
    allowed = model.allowed.copy()
    if policy is not None:
        allowed[:] = False
        allowed[model.states, policy[model.states]] = True
    if wanted is None:
        wanted = np.zeros(model.is_goal.size, bool)
        wanted[model.start] = True
    proved = np.zeros(model.is_goal.size, bool)
    usable = allowed.copy()
    logp = _log_p(model)
    for _ in range(DEFLATION_ROUNDS):
        cert = _power_certificate(model, beta, y0, usable, proved, logp, n_iter)
        if not cert.any():
            break
        proved = _closure(model, proved | cert, allowed)
        if proved[wanted].all():
            break
        usable &= ~np.any(model.live & proved[model.succ], axis=2)  # actions into I: infinite
        usable[proved] = False
    return proved


def _power_certificate(model: EntropicModel, beta: float, y0, allowed, excluded, logp, n_iter: int) -> np.ndarray:
    """One round of :func:`infinite_certificate` on the states not ``excluded`` (x = 0 on those)."""
    states = model.states[~excluded[model.states]]
    none = np.zeros(model.is_goal.size, bool)
    if states.size == 0:
        return none
    off = model.is_goal | excluded
    y = np.where(off, -np.inf, y0 - np.max(y0[states]))
    for k in range(n_iter):
        z = _log_step(model, y, beta, allowed, logp)
        if k % PRUNE_EVERY == PRUNE_EVERY - 1:
            cert = _prune(model, y, beta, allowed, logp)
            if cert.any():
                return cert
        top = np.max(z[states])
        if not np.isfinite(top):
            return none
        y = np.maximum(z - top, LOG_FLOOR)  # keep far states tiny but positive
        y[off] = -np.inf
    return none


def _prune(model: EntropicModel, y: np.ndarray, beta: float, allowed: np.ndarray, logp: np.ndarray) -> np.ndarray:
    """The largest set of the states where ``y`` is finite on which :math:`x = e^y` (0 elsewhere)
    grows by :math:`\\lambda` under every allowed action
    (:func:`~ssprisk.kernels.entropic.prune_growth`): the candidate certificate, or an empty set."""
    from ssprisk.kernels.entropic import prune_growth  # compiled: loads numba on first use

    keep = np.isfinite(y) & ~model.is_goal
    log_lambda = 1e-9  # far above the round-off of one log-sum-exp
    st = model.states
    # the predecessors of each state over the allowed actions of the rows, as a CSR list
    edge = allowed[st][:, :, None] & np.ones(model.succ.shape[2], bool)
    src = np.broadcast_to(st[:, None, None], edge.shape)[edge]
    dst = model.succ[st][edge]
    order = np.argsort(dst, kind="stable")
    ptr = np.zeros(y.size + 1, np.int64)
    np.add.at(ptr, dst + 1, 1)
    return prune_growth(st, model.succ, logp, model.cost, model.is_goal, np.asarray(y, float), float(beta), allowed,
                        keep, log_lambda, np.cumsum(ptr), src[order].astype(np.int64))  # fmt: skip


def _closure(model: EntropicModel, cert: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    # add the states every usable action of which enters the infinite set with positive probability
    inf_set = cert.copy()
    st = model.states
    while True:
        hits = np.any(model.live[st] & inf_set[model.succ[st]], axis=2)
        forced = np.all(hits | ~allowed[st], axis=1) & allowed[st].any(axis=1)
        new = st[forced & ~inf_set[st]]
        if new.size == 0:
            return inf_set
        inf_set[new] = True
