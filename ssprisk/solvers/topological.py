r"""The risk-neutral SSP in topological order, compiled from the arrays to the certified answer.

For the expectation, :math:`J^* = \min_\mu \mathbb E_\mu[\text{total cost}]` over the proper
policies (Storm's ``Rmin=? [F goal]``). :func:`topological` solves it the way Storm's
topological solver does, in one compiled call (:func:`ssprisk.kernels.topological.solve_expectation`):
the states with a proper policy (almost-sure reachability), the longest runs of free
actions, the strongly connected components of the allowed graph, each component solved
once its exits are known (one state in closed form, more by Gauss-Seidel value iteration),
and the residuals of the result. The answer is then certified by the a-posteriori bound of
:func:`ssprisk.solvers.certification.certify`, applied to the kernel's residuals:

.. math::
    \frac{c_\min}{c_\min + \rho}\, \hat J \;\le\; J^* \;\le\; J_\mu \;\le\;
    \frac{\hat J}{1 - e / c^\mu_\min}

with :math:`\rho = \max_s(\hat J - T\hat J)_+`, :math:`e = \max_s (T_\mu \hat J - \hat J)_+`
(each enlarged by the round-off of one operator evaluation) when every allowed action costs
something, and its free-run form when some cost nothing: with :math:`g` the longest run of
free actions, :math:`G = \max g`, :math:`c_+` and :math:`c^\mu_+` the smallest positive costs,
:math:`J^* \ge \alpha(\hat J - \rho g)` with :math:`\alpha = c_+/(c_+ + \rho(1 + G))` and
:math:`J_\mu \le (\hat J + e(g + 1))/(1 - e(1 + G)/c^\mu_+)`, relative to
:math:`\max(\hat J, c_+)`. The greedy policy :math:`\mu` is checked to be proper on the graph.

Where the pipeline does not apply it hands over to :func:`ssprisk.newton` with the same
settings, and ``Solution.stats.methods`` says so: some state has no proper policy (the ill-posed
answer and its message are Newton's), the free actions form a cycle (zero-cost end components:
:func:`ssprisk.solve` collapses them first), a component's iteration does not settle within its
sweep budget (slowly mixing chains, where exact evaluations are faster), or the bound misses
``tol``. Options that ask for Newton's own machinery (``policy0``, ``certificate``,
``check_wellposed=False``, a ``linear_solver`` other than ``"auto"``) go straight to Newton.

Small models cost O(1) Python-level calls: the flat arrays of an SSP
(:meth:`ssprisk.SSP.row_arrays`) are built once and cached.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ssprisk.model.mdp import SSP
from ssprisk.operators.bellman import TIE_RTOL
from ssprisk.risk import Expectation, RiskMeasure, as_measure
from ssprisk.runtime.progress import check_progress
from ssprisk.solvers.settings import NewtonSettings
from ssprisk.solvers.solution import Solution, SolverStats
from ssprisk.status import OPTIMAL
from ssprisk.wellposed.certificate import RobustCertificate

__all__ = ["topological", "applies", "pipeline", "MAX_WORK", "MAX_STATES", "DENSE_STATES", "STOP_RELATIVE"]

#: The Gauss-Seidel work allowed, in passes over all the model's transitions, before Newton
#: takes over (a component gives up as soon as its measured convergence rate says the rest of
#: the budget cannot be enough). A Newton solve costs the equivalent of a few hundred passes.
MAX_WORK = 100.0

#: Components of more states are left to Newton at once (its sparse LU or AMG solves do not
#: grow with the number of sweeps a large component needs; :data:`ssprisk.operators.linalg.AMG_MIN_UNKNOWNS`).
MAX_STATES = 20_000

#: Components of at most this many states are solved exactly by dense policy iteration (an LU
#: of this size takes about a millisecond).
DENSE_STATES = 256

#: A component's iteration stops when no sweep changes a value by more than this times the
#: smallest positive cost (the bound's residual is then of that order relative to the values).
STOP_RELATIVE = 1e-14


def applies(s: NewtonSettings) -> bool:
    """Whether the settings leave the choice of machinery to the solver (see the module docstring)."""
    return s.policy0 is None and s.certificate is None and s.check_wellposed and s.linear_solver == "auto"


def check_expectation(risk: RiskMeasure, caller: str) -> None:
    """Raise ValueError unless ``risk`` is the expectation."""
    if not isinstance(risk, Expectation):
        raise ValueError(f"{caller} solves the expectation only, got {risk!r}; use method='newton' for nested risk")


def with_first(sol: Solution, method: str) -> Solution:
    """``sol`` with ``method`` put first in ``stats.methods`` (a method that ran and handed over)."""
    return dataclasses.replace(sol, stats=dataclasses.replace(sol.stats, methods=(method, *sol.stats.methods)))


def topological(ssp: SSP, risk: RiskMeasure | str = "E", *, settings: NewtonSettings | None = None, **options) -> Solution:
    r"""The minimal expected total cost, solved in topological order and certified (see the module docstring).

    Parameters
    ----------
    ssp : SSP
    risk : Expectation or "E"
        Only the expectation: nested risk measures are solved by :func:`ssprisk.newton`.
    settings : NewtonSettings, optional
    **options
        The fields of :class:`~ssprisk.solvers.settings.NewtonSettings` (``tol``, ``on_failure``,
        ...); they are Newton's when it takes over.

    Returns
    -------
    Solution
        ``method="topological"`` and ``stats.methods == ("topological",)`` when the pipeline
        answered; otherwise Newton's solution, with ``"topological"`` first in ``stats.methods``
        when the pipeline ran and declined.

    Raises
    ------
    ValueError
        If ``risk`` is not the expectation.

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> sol = ssprisk.topological(ssp)
    >>> round(sol.value_at(), 12), sol.status, sol.stats.methods
    (2.0, 'optimal', ('topological',))
    """
    from ssprisk.solvers.methods import newton  # methods imports nothing of this module

    risk = as_measure(risk)
    check_expectation(risk, "topological")
    s = NewtonSettings.build(settings, **options)
    if not applies(s):
        return newton(ssp, risk, settings=s)
    sol = pipeline(ssp, risk, s)
    return sol if sol is not None else with_first(newton(ssp, risk, settings=s), "topological")


def pipeline(ssp: SSP, risk: Expectation, s: NewtonSettings) -> Solution | None:
    """The compiled pipeline's certified solution, or None when it declines (see the module docstring)."""
    from ssprisk.kernels.topological import OK, solve_expectation  # compiled: loads numba on first use

    t0 = time.perf_counter()
    check_progress(s.progress)
    rows = ssp.row_arrays
    c_pos_all = rows.cost[rows.cost > 0]
    scale = float(c_pos_all.min()) if c_pos_all.size else 1.0
    code, J, row_policy, finite, allowed, enter, g, st = solve_expectation(
        rows.state_ptr, rows.state, rows.atom_ptr, rows.succ, rows.prob, rows.cost, ssp.is_goal,
        STOP_RELATIVE * scale, MAX_WORK, MAX_STATES, DENSE_STATES, TIE_RTOL,
    )  # fmt: skip
    if code != OK or not finite.all():
        return None
    rho, e, c_min, c_mu, c_pos, c_pos_mu, G, sweeps, n_comp, largest, depth, slack, dense = st.tolist()
    unknown = ~ssp.is_goal
    relative, unit = _bound(J[unknown], g[unknown], rho, e, c_min, c_mu, c_pos, c_pos_mu, G)
    if not relative <= s.tol:
        return None  # Newton, and its refinements, may still certify it
    policy = np.where(row_policy >= 0, rows.action[np.maximum(row_policy, 0)], 0)
    top = float(J.max(initial=0.0))
    residual = max(rho, e) - slack
    n_iter = int(sweeps)
    message = (
        f"solved in topological order: {int(n_comp)} strongly connected component(s), the largest of "
        f"{int(largest)} state(s), {int(dense)} solved exactly, {n_iter} Gauss-Seidel sweep(s)"
    )
    if unknown.any():
        message += f"; certified: |J - J*| <= {relative:.1e} {unit}"
    pos = ssp.step_cost_min[unknown]
    pos = pos[pos > 0]
    horizon = top / float(pos.min()) if pos.size else 0.0
    S, A = ssp.n_states, ssp.n_actions
    allowed_sa = np.zeros(S * A, bool)
    allowed_sa[rows.pair[allowed]] = True
    cert = RobustCertificate(
        finite=True, all_policies_finite=None, bound=np.inf, all_policies_bound=None, tau=int(depth),
        offending_states=np.empty(0, np.int64), finite_states=finite, allowed=allowed_sa.reshape(S, A),
        policy=np.where(enter >= 0, rows.action[np.maximum(enter, 0)], 0), u_bar=float("nan"),
        traps=np.empty(0, np.int64), risk=risk,
    )  # fmt: skip
    return Solution(
        J=J, policy=policy.astype(np.int64), n_iter=n_iter,
        residuals=np.array([max(residual, 0.0) / max(1.0, top)]), method="topological", risk=risk,
        start=ssp.start, state_labels=ssp.state_labels, action_labels=ssp.action_labels, message=message,
        status=OPTIMAL, wall_time=time.perf_counter() - t0,
        stats=SolverStats(worst_case_horizon=horizon, error_bound=relative, methods=("topological",)),
        certificate=cert, settings=s,
    )  # fmt: skip


def _bound(J, g, rho, e, c_min, c_mu, c_pos, c_pos_mu, G) -> tuple[float, str]:
    """(relative bound, its unit) of :func:`ssprisk.solvers.certification.certify` from the kernel's residuals."""
    if J.size == 0:
        return 0.0, "|J|"
    if c_min > 0 and c_mu > 0:  # every allowed action costs something
        upper = e / (c_mu - e) if e < c_mu else np.inf
        return max(rho / (c_min + rho), upper), "|J|"
    # free actions: the free-run form, relative to max(J, c_+)
    scale = c_pos if np.isfinite(c_pos) else 1.0  # no positive cost at all: J* = 0, an absolute bound
    unit = f"max(|J|, {scale:g})"
    lam = (1.0 + G) / c_pos_mu  # 0 when every step of the policy is free
    if e * lam >= 1.0:
        return np.inf, unit
    J = np.maximum(J, 0.0)
    upper = (J + e * (g + 1.0)) / (1.0 - e * lam)
    alpha = c_pos / (c_pos + rho * (1.0 + G)) if np.isfinite(c_pos) else 1.0
    lower = alpha * (J - rho * g)
    den = np.maximum(J, scale)
    return float(max(((J - lower) / den).max(), ((upper - J) / den).max())), unit
