r"""The robust certificate with its bounds: finiteness, and an upper bound on :math:`J^*`.

:func:`robust_certificate` decides which values are finite
(:func:`ssprisk.wellposed.certificate.finite_certificate`, a few robust attractors) and bounds them from
above. Two bounds are sound:

*The value of a robustly proper policy* (``method="evaluation"``, the default). The
certificate's policy :math:`\mu` (the robust attractor's) is robustly proper on the finite
states, so :math:`J^* \le J_\mu`. One exact evaluation of :math:`\mu`
(:func:`ssprisk.solvers.evaluation.evaluate`: Newton on its worst-case kernels, a few sparse solves)
gives :math:`\hat J`, and the a-posteriori theorem of :func:`ssprisk.solvers.certification.certify`
(with ``optimize=False``) a relative error :math:`r` and a scale :math:`\sigma` with

.. math::  J^*(s) \le J_\mu(s) \le \hat J(s) + r \max(\hat J(s), \sigma)

at every state. The evaluation stops as soon as :math:`r \le 10^{-3}` is certified, so the
bound is within 0.1% of :math:`J_\mu`, and it costs far less than the solve: no policy
improvement, no Bellman operator over all actions. Near the limit of double precision (a
nearly improper worst-case chain, values of :math:`10^{14}` and more) round-off only allows a
larger :math:`r`; then the smaller of this bound and the :math:`\tau`-step one is taken.

*The* :math:`\tau` *-step bound* (``method="tau"``): :math:`\tau\bar c/(1-\bar u_\tau)` along
:math:`\mu`, scanned over :math:`\tau` (:func:`ssprisk.wellposed.certificate.tau_bound`, the corrected
Proposition 2, proved in :mod:`ssprisk.wellposed`). It needs no linear solve but one risk
operator per step of the scan, and it is usually looser. It is also the fallback of the
evaluation where that certifies no :math:`r < 1` (values beyond double precision) or does not
converge within 20 Newton steps.

With ``all_policies=True`` the :math:`\tau`-step bound over every policy (the robust
counterpart of Proposition 2's claim) is computed as well, when every policy is robustly
proper; ``bound`` is then the smaller of the two.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ssprisk.errors import ConvergenceWarning
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.operators.graph import attractor, risk_escape
from ssprisk.risk import RiskMeasure, as_measure, check_risk
from ssprisk.solvers.certification import certify
from ssprisk.solvers.evaluation import evaluate, make_context
from ssprisk.status import OPTIMAL
from ssprisk.wellposed.certificate import RobustCertificate, finite_certificate, tau_bound

__all__ = ["BOUND_TOL", "robust_certificate", "policy_value_bound"]

#: The certified relative accuracy of the evaluation behind ``method="evaluation"``.
BOUND_TOL = 1e-3
# Newton on a policy's worst-case kernels converges in a few steps (at most 7 on the rover grids
# and the PRISM benchmarks, benchmarks/RESULTS.md) unless the chain is nearly improper, where it
# does not converge in 200 either; then the tau-step bound takes over.
_BOUND_MAX_ITER = 20
_METHODS = ("evaluation", "tau")


def robust_certificate(
    ssp: SSP,
    risk: RiskMeasure | str,
    *,
    bound: bool = True,
    method: str = "evaluation",
    all_policies: bool = False,
    tau_max: int | None = None,
) -> RobustCertificate:
    r"""Decide whether the nested risk values are finite, and bound them.

    See :mod:`ssprisk.wellposed` for the finiteness conditions and the :math:`\tau`-step bound,
    and this module's docstring for the evaluation bound.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    bound : bool, optional
        Compute ``bound`` (default True). Deciding finiteness alone
        (:func:`ssprisk.wellposed.certificate.finite_certificate`) is what the solvers do.
    method : {"evaluation", "tau"}, optional
        How ``bound`` is obtained: the certified value of the certificate's policy (default),
        or the :math:`\tau`-step bound along it. The evaluation falls back to the
        :math:`\tau`-step bound where it cannot certify; ``bound_method`` records which one
        was used.
    all_policies : bool, optional
        Also decide whether every policy is robustly proper (``all_policies_finite``, one more
        robust attractor) and compute ``all_policies_bound``, the :math:`\tau`-step bound on
        every policy's value (default False: it costs one Bellman operator per scanned step).
    tau_max : int, optional
        The :math:`\tau`-step bounds are minimized over :math:`\tau \in [\tau, \tau_{\max}]`
        (default ``2 * tau + 10``).

    Returns
    -------
    RobustCertificate

    Raises
    ------
    ValueError
        For an unknown ``method``.

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> c = ssprisk.robust_certificate(ssp, ssprisk.CVaR(0.7))
    >>> c.finite, round(c.bound, 12), c.bound_method
    (True, 3.5, 'evaluation')
    >>> c = ssprisk.robust_certificate(ssp, ssprisk.CVaR(0.7), method="tau")
    >>> round(c.bound, 12), c.bound_method
    (3.5, 'tau')
    >>> ssprisk.robust_certificate(ssp, ssprisk.CVaR(0.5)).finite
    False
    """
    risk = as_measure(risk)
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    cert = finite_certificate(ssp, risk)  # validates both
    if not bound:
        return cert
    b, b_all, u_bar, how = np.inf, None, np.nan, "none"
    policy = _complete(ssp, cert.policy)
    if cert.finite:  # otherwise no bound on J* everywhere exists
        r = np.inf
        if method == "evaluation":
            b, r = policy_value_bound(ssp, risk, policy, proper=True)
            how = "evaluation" if np.isfinite(b) else how
        if r > BOUND_TOL:  # no evaluation, or one that round-off keeps loose
            b_tau, u_bar = tau_bound(ssp, risk, cert.tau, policy=policy, tau_max=tau_max)
            if b_tau < b:
                b, how = b_tau, "tau"
    covers = None
    if all_policies:
        att_all = attractor(ssp, risk_escape(ssp, risk), mode="all")
        covers = att_all.covers
        b_all = tau_bound(ssp, risk, att_all.depth, tau_max=tau_max)[0] if covers else np.inf
        if b_all < b:
            b, how = b_all, "all_policies"
    return dataclasses.replace(
        cert,
        all_policies_finite=covers,
        bound=float(b),
        all_policies_bound=None if b_all is None else float(b_all),
        u_bar=u_bar,
        bound_method=how,
    )


def policy_value_bound(
    ssp: SSP, risk: RiskMeasure, policy, *, tol: float = BOUND_TOL, proper: bool = False
) -> tuple[float, float]:
    r"""A certified upper bound on :math:`\max_s J_\mu(s)`, from one exact evaluation of ``policy``.

    :math:`\max_s \hat J(s) + r \max(\hat J(s), \sigma)` with the relative error :math:`r \le`
    ``tol`` and the scale :math:`\sigma` of :func:`ssprisk.solvers.certification.certify` (see the
    module docstring). When ``policy`` is robustly proper this bounds :math:`J^*` too.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    policy : array_like of int, shape (S,)
        An action at every state (the goal's are ignored).
    tol : float, optional
        The certified relative accuracy to evaluate to (default :data:`BOUND_TOL`).
    proper : bool, optional
        Whether ``policy`` is known to be robustly proper (a robust attractor's policy): skips
        the graph check that zero-cost policies need (see :func:`ssprisk.solvers.certification.certify`).

    Returns
    -------
    bound : float
        ``inf`` when the evaluation certifies no bound (the policy's value is infinite or
        beyond double precision, or Newton did not converge).
    relative : float
        The certified relative error :math:`r` (at most ``tol`` unless round-off prevents it;
        ``inf`` with no bound).

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> from ssprisk.solvers.bounds import policy_value_bound
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> b, r = policy_value_bound(ssp, ssprisk.CVaR(0.7), [0, 0])
    >>> round(b, 12), r < 1e-12
    (3.5, True)
    """
    check_risk(risk)
    pol = check_ssp(ssp).check_policy(policy)
    if ssp.is_goal.all():
        return 0.0, 0.0
    with warnings.catch_warnings():
        # make_context's warning about zero-cost traps concerns solving, not this evaluation
        warnings.simplefilter("ignore", ConvergenceWarning)
        ctx = make_context(ssp, risk, check_wellposed=False, on_failure="return")
        rec = evaluate(ctx, pol, None, tol, _BOUND_MAX_ITER, certified=True, stall=True)
        if rec.status != OPTIMAL:
            return np.inf, np.inf
        J, _, err = certify(ctx, rec.J, pol, optimize=False, tol=tol, proper=proper)
    if J is None or not err.relative < 1.0:
        return np.inf, np.inf
    Ju = J[ctx.unknown]
    upper = Ju + err.relative * np.maximum(Ju, err.scale)
    return float(upper.max() * (1.0 + 8 * np.finfo(float).eps)), float(err.relative)  # (round-off of this line)


def _complete(ssp: SSP, policy: np.ndarray) -> np.ndarray:
    """``policy`` with the first available action where it is undefined (goal and infinite states)."""
    return np.where(policy >= 0, policy, np.argmax(ssp.available, axis=1))
