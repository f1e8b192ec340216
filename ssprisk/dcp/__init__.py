"""The paper's difference-convex programs (Proposition 3), with cvxpy and dccp.

Owns the sound (``"exact"``) and the paper's Appendix (``"paper"``) formulations and their
solution by the convex-concave procedure (the math is in :mod:`ssprisk.dcp._program`). cvxpy
and dccp load on first use, so that ``import ssprisk`` stays fast: the functions here import
the private module that needs them when first called. May import :mod:`ssprisk.solvers` and
everything below it.
"""

from __future__ import annotations

from ssprisk.dcp.program import FORMULATIONS, DCProgram
from ssprisk.dcp.reduce import check_init, cost_scale, on_finite_part, rescaled
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.risk import RiskMeasure, as_measure
from ssprisk.solvers.settings import DCPSettings
from ssprisk.solvers.solution import Solution
from ssprisk.wellposed import finite_certificate

__all__ = ["DCProgram", "build_dcp", "solve_dcp", "FORMULATIONS"]


def build_dcp(ssp: SSP, risk: RiskMeasure | str, **options) -> DCProgram:
    """Build the difference-convex program of Proposition 3 (see :func:`ssprisk.dcp._program.build_dcp`).

    Options: ``formulation`` (``"exact"`` or ``"paper"``), ``upper``, ``zeta_bounds``,
    ``solver``, ``evar_backend``. ``risk`` may be a spec such as ``"cvar:0.3"``.
    """
    from ssprisk.dcp import _program  # cvxpy and dccp load here, on first use

    return _program.build_dcp(ssp, as_measure(risk), **options)


def solve_dcp(ssp: SSP, risk: RiskMeasure | str, *, settings: DCPSettings | None = None, **options) -> Solution:
    """Solve Proposition 3's program with cvxpy (risk-neutral LP) or dccp (CVaR, EVaR).

    See :func:`ssprisk.dcp._program.solve_dcp` for the options and the statuses; ``risk``
    may be a spec such as ``"cvar:0.3"``. Models whose infinite values the start cannot
    reach are solved on their finite part, and costs far from 1 on a copy scaled by a power
    of two (:mod:`ssprisk.dcp.reduce`).

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> sol = ssprisk.solve_dcp(ssp, "cvar:0.7")
    >>> round(sol.value_at(), 6), sol.status
    (3.5, 'optimal')
    """
    risk = as_measure(risk)
    s = DCPSettings.build(settings, **options)
    check_ssp(ssp)
    check_init(ssp, s.init)  # before building anything
    cert = finite_certificate(ssp, risk)
    if not cert.finite and cert.start_finite:  # infinite values only where the start never goes
        return on_finite_part(ssp, risk, s, cert, _solve_given)
    n = cost_scale(ssp)
    if n:  # costs far from 1: solve a scaled copy (positive homogeneity)
        return rescaled(ssp, risk, s, n, _solve_given)
    return _solve_given(ssp, risk, s)


def _solve_given(ssp: SSP, risk: RiskMeasure, s: DCPSettings) -> Solution:
    """The program of ``ssp`` itself (:func:`ssprisk.dcp._program.solve_dcp`)."""
    from ssprisk.dcp import _program  # cvxpy and dccp load here, on first use

    return _program.solve_dcp(ssp, risk, settings=s)
