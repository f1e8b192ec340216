r"""Certification beyond float64's round-off: the refined value and its residuals in difference form.

Where the a-posteriori bound of :func:`ssprisk.solvers.certification.certify` misses ``tol``
because the residuals :math:`\mathfrak D J - J`, computed directly, carry round-off of order
:math:`K\epsilon_{\mathrm{mach}} \max J` (an exit probability of :math:`10^{-12}` makes
that :math:`10^{-4}` against costs of 1), the value is refined in double-double
(:func:`refine`) and both residuals are recomputed in difference form with their own
round-off bounds (:func:`precise_residual_bounds`, from
:func:`ssprisk.operators.bellman.residuals`). The bound's proof is unchanged; only its two
inputs are computed more accurately, and each is enlarged by a rigorous bound on what is left.
"""

from __future__ import annotations

import numpy as np

from ssprisk.operators.bellman import residuals
from ssprisk.risk.compensated import dd_add
from ssprisk.solvers.evaluation import SolveContext, worst_case_solve

__all__ = ["REFINE_STEPS", "precise_residual_bounds", "refine"]

#: Most steps of the iterative refinement in :func:`ssprisk.solvers.certification.certify`.
REFINE_STEPS = 8


def refine(ctx: SolveContext, J: np.ndarray, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Iterative refinement of the policy's value in double-double, ``(hi, lo)``: :math:`J
    \leftarrow J + (I - Q_J)^{-1} r(J)` with :math:`r` the residual in difference form
    (:func:`ssprisk.operators.bellman.residuals`) and :math:`Q_J` the worst-case kernel at
    :math:`J` (a Newton step of the evaluation).

    The solve itself may be as inaccurate as float64 makes it (a relative error of about
    :math:`\kappa\,\epsilon_{\mathrm{mach}}`, :math:`\kappa` the system's condition number,
    of the order of the horizon); the residual is what must be accurate, and in difference
    form and double-double it is, so each step gains a factor :math:`\kappa\,
    \epsilon_{\mathrm{mach}} < 1` until the residual reaches its own round-off. The values
    are kept as double-doubles, because a float64 value is itself only within half an ulp.
    Stops at that round-off, or when a step gains less than half.
    """
    ssp, unk = ctx.ssp, ctx.unknown
    hi, lo = np.where(ctx.finite, J, 0.0), np.zeros(ssp.n_states)
    last = np.inf
    for _ in range(REFINE_STEPS):
        R, err = residuals(ssp, ctx.risk, hi, policy=policy, lo=lo)
        size = float(np.abs(R[unk]).max())
        if size <= float(err[unk].max()) or size >= 0.5 * last:
            break
        last = size
        _, q = ctx.policy_step(hi, policy, with_q=True)
        step = worst_case_solve(ctx, policy, q, rhs=np.where(unk, R, 0.0))
        if step.J is None:
            break
        hi, lo = dd_add((hi, lo), (step.J, np.zeros_like(step.J)))
    return hi, lo


def precise_residual_bounds(ctx: SolveContext, Jh: np.ndarray, policy: np.ndarray, optimize: bool, lo=None):
    """:func:`ssprisk.solvers.certification.certify`'s residual bounds from the residuals in difference form
    (:func:`ssprisk.operators.bellman.residuals`), each enlarged by its own round-off scale:
    residuals far below K eps max J, where the values are large and their differences small
    (the values ``Jh + lo``, double-doubles, when ``lo`` is given)."""
    ssp, unk = ctx.ssp, ctx.unknown
    Jf = np.where(ctx.finite, Jh, 0.0)
    lo = None if lo is None else np.where(ctx.finite, lo, 0.0)
    R, err = residuals(ssp, ctx.risk, Jf, policy=policy, lo=lo)
    e = max(0.0, float((R + err)[unk].max()))
    if not optimize:
        return e, max(0.0, float((err - R)[unk].max())), policy
    R, err = residuals(ssp, ctx.risk, Jf, lo=lo)
    ok = ssp.available if ctx.allowed is None else ctx.allowed & ssp.available
    low = np.where(ok, R - err, np.inf).min(axis=1)  # D J - J >= low, state by state
    rows = np.arange(ssp.n_states)
    Rk = np.where(ok, R, np.inf)
    best = np.argmin(Rk, axis=1)
    # the greedy policy where it gains more than both residuals' round-off
    with np.errstate(invalid="ignore"):  # inf - inf on the infinite states
        gain = np.where(unk, Rk[rows, policy] - Rk[rows, best], 0.0)
    greedy = np.where(gain > 2 * (err[rows, best] + err[rows, policy]), best, policy)
    return e, max(0.0, float((-low[unk]).max())), greedy
