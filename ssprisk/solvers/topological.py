r"""The risk-neutral SSP in topological order, compiled from the arrays to the certified answer.

For the expectation, :math:`J^* = \min_\mu \mathbb E_\mu[\text{total cost}]` over the proper
policies (Storm's ``Rmin=? [F goal]``). :func:`topological` solves it the way Storm's
topological solver does, compiled (:mod:`ssprisk.kernels.topological`):
the states with a proper policy (almost-sure reachability), the longest runs of free
actions, the strongly connected components of the allowed graph, each component solved
once its exits are known (one state in closed form, a few by dense policy iteration, more by
Gauss-Seidel value iteration or, where that mixes slowly, policy iteration with sparse LU),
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
settings, and ``Solution.stats.methods`` says so: the model is one Newton would solve with AMG
(:func:`~ssprisk.operators.linalg.resolve_linear_solver`: a grid world of at least
``AMG_MIN_UNKNOWNS`` states, decided before any pass of the pipeline), some state has no proper policy (the ill-posed
answer and its message are Newton's), the free actions form a cycle (zero-cost end components:
:func:`ssprisk.solve` collapses them first), a component has more than :data:`MAX_STATES` states
or is a grid of at least :data:`~ssprisk.operators.linalg.AMG_MIN_UNKNOWNS` (rover grids from
300×300 cells on, where Newton's AMG-preconditioned solves scale), a component solved exactly
does not settle within :data:`EXACT_MAX_ITER` improvements, or the bound misses ``tol``.
Options that ask for Newton's own machinery (``policy0``, ``certificate``,
``check_wellposed=False``, a ``linear_solver`` other than ``"auto"``) go straight to Newton.

A component that Gauss-Seidel does not settle within :data:`COMPONENT_SWEEPS` sweeps (or whose
changes stop shrinking) is solved
exactly in Python (policy iteration, each evaluation one sparse LU of the component) and the
compiled loop resumes after it. Otherwise a model costs O(1) Python-level calls: the flat arrays
of an SSP (:attr:`ssprisk.SSP.row_arrays`) are built once and cached.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp

from ssprisk.model.mdp import SSP
from ssprisk.operators.bellman import TIE_RTOL
from ssprisk.operators.linalg import (
    AMG_MIN_SYMMETRY,
    AMG_MIN_UNKNOWNS,
    AbsorbingSolver,
    SingularSystemError,
    resolve_linear_solver,
)
from ssprisk.risk import Expectation, RiskMeasure, as_measure
from ssprisk.runtime.progress import check_progress
from ssprisk.solvers.evaluation import model_symmetry
from ssprisk.solvers.methods import newton
from ssprisk.solvers.settings import NewtonSettings
from ssprisk.solvers.solution import Solution, SolverStats
from ssprisk.status import OPTIMAL
from ssprisk.wellposed.certificate import RobustCertificate

__all__ = [
    "topological",
    "applies",
    "pipeline",
    "COMPONENT_SWEEPS",
    "EXACT_MAX_ITER",
    "MAX_STATES",
    "DENSE_STATES",
    "STOP_RELATIVE",
]

#: Gauss-Seidel sweeps allowed per strongly connected component; one that does not settle
#: within them is solved exactly (policy iteration with sparse LU, from the greedy rows of the
#: last sweep).
COMPONENT_SWEEPS = 100

#: Policy improvements allowed on one component solved exactly, before Newton takes over.
EXACT_MAX_ITER = 50

#: Models with a component of more states are left to Newton at once, as are those with a
#: grid-like component of at least ``AMG_MIN_UNKNOWNS`` states (see :func:`_grid_like`): its
#: AMG-preconditioned solves scale better than sweeps or a sparse LU of the component.
MAX_STATES = 250_000

#: Components of at most this many states are solved exactly by dense policy iteration: slowly
#: mixing small components then cost no sweeps. Larger ones iterate first: on Table 1's 10×20 grid
#: (one component of 199 states) 36 sweeps took 0.5 ms against 4.4 ms for dense policy iteration
#: from the search's policy, and leader4 2.1 ms against 4.1 ms with 256 (benchmarks/HISTORY.md).
DENSE_STATES = 64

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


def topological(
    ssp: SSP, risk: RiskMeasure | str = "E", *, settings: NewtonSettings | None = None, **options
) -> Solution:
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
    >>> from ssprisk.solvers.topological import topological
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> sol = topological(ssp)
    >>> round(sol.value_at(), 12), sol.status, sol.stats.methods
    (2.0, 'optimal', ('topological',))
    """
    risk = as_measure(risk)
    check_expectation(risk, "topological")
    s = NewtonSettings.build(settings, **options)
    if not applies(s):
        return newton(ssp, risk, settings=s)
    sol = pipeline(ssp, risk, s)
    return sol if sol is not None else with_first(newton(ssp, risk, settings=s), "topological")


def pipeline(ssp: SSP, risk: Expectation, s: NewtonSettings) -> Solution | None:
    """The compiled pipeline's certified solution, or None when it declines (see the module docstring)."""
    from ssprisk.kernels import topological as kt  # compiled: loads numba on first use

    t0 = time.perf_counter()
    check_progress(s.progress)
    n_unknowns = ssp.n_states - int(ssp.is_goal.sum())
    if (
        resolve_linear_solver("auto", n_unknowns, model_symmetry(ssp) if n_unknowns >= AMG_MIN_UNKNOWNS else None)
        == "amg"
    ):
        return None  # a grid world of AMG size: Newton's rule for its own linear solver, before any pass here
    rows = ssp.row_arrays
    model = (rows.state_ptr, rows.atom_ptr, rows.succ, rows.prob, rows.cost)
    acyclic, finite, allowed, enter, rank, layer, g, comp_ptr, comp_states, rev_ptr, rev_row = kt.prepare(
        rows.state_ptr, rows.state, rows.atom_ptr, rows.succ, rows.cost, ssp.is_goal
    )
    if not acyclic or not finite.all() or _grid_like(rows, allowed, comp_ptr, comp_states):
        return None
    unknown = ~ssp.is_goal
    J = np.zeros(ssp.n_states)
    row_policy = np.full(ssp.n_states, -1, dtype=np.int64)
    kt.start_values(J, unknown, layer, allowed, rows.cost)
    positive = rows.cost[allowed & (rows.cost > 0)]
    scale = float(positive.min()) if positive.size else 1.0
    options = np.array([STOP_RELATIVE * scale, COMPONENT_SWEEPS, DENSE_STATES, TIE_RTOL])
    counts = np.zeros(4)  # sweeps, dense components, largest component, closed forms
    c, exact, lin = 0, 0, AbsorbingSolver("direct")
    while True:
        try:  # a singular dense evaluation (round-off made a policy improper) raises numpy's error
            code, c = kt.solve_components(
                c, comp_ptr, comp_states, rank, enter, J, row_policy, *model, allowed, options, counts
            )
        except np.linalg.LinAlgError:
            return None
        if code == kt.OK:
            break
        if code != kt.NOT_CONVERGED or not _exact_component(
            comp_states[comp_ptr[c] : comp_ptr[c + 1]], J, row_policy, model, allowed, lin
        ):
            return None
        exact, c = exact + 1, c + 1
    proper, st = kt.residuals(
        J, row_policy, unknown, g, rows.state_ptr, rows.state, *model[1:], allowed, rev_ptr, rev_row, TIE_RTOL
    )
    rho, e, c_min, c_mu, c_pos, c_pos_mu, G, slack = st.tolist()
    relative, unit = _bound(J[unknown], g[unknown], rho, e, c_min, c_mu, c_pos, c_pos_mu, G)
    if not proper or not relative <= s.tol:
        return None  # Newton, and its refinements, may still certify it
    sweeps, dense, largest, closed = (int(x) for x in counts)
    n_comp = comp_ptr.size - 1
    message = (
        f"solved in topological order: {n_comp} strongly connected component(s), the largest of {largest} "
        f"state(s); {closed} in closed form, {dense} by dense policy iteration, {n_comp - closed - dense - exact} "
        f"by {sweeps} Gauss-Seidel sweep(s) in all, {exact} by policy iteration with sparse LU"
    )
    if unknown.any():
        message += f"; certified: |J - J*| <= {relative:.1e} {unit}"
    top = float(J.max(initial=0.0))
    pos = ssp.step_cost_min[unknown]
    pos = pos[pos > 0]
    horizon = top / float(pos.min()) if pos.size else 0.0
    return Solution(
        J=J, policy=np.where(row_policy >= 0, rows.action[np.maximum(row_policy, 0)], 0), n_iter=sweeps + lin.solves,
        residuals=np.array([max(max(rho, e) - slack, 0.0) / max(1.0, top)]), method="topological", risk=risk,
        start=ssp.start, state_labels=ssp.state_labels, action_labels=ssp.action_labels, message=message,
        status=OPTIMAL, wall_time=time.perf_counter() - t0,
        stats=SolverStats(worst_case_horizon=horizon, linear=lin.stats(), error_bound=relative,
                          methods=("topological",)),
        certificate=_certificate(ssp, risk, rows, finite, allowed, enter, layer), settings=s,
    )  # fmt: skip


def _grid_like(rows, allowed, comp_ptr, comp_states) -> bool:
    """Whether some component has more than :data:`MAX_STATES` states, or at least
    :data:`~ssprisk.operators.linalg.AMG_MIN_UNKNOWNS` and moves that mostly go both ways (a grid
    world, :data:`~ssprisk.operators.linalg.AMG_MIN_SYMMETRY`): Newton's AMG-preconditioned solves
    are then faster than sweeps or a sparse LU of the component."""
    sizes = np.diff(comp_ptr)
    if sizes.max(initial=0) > MAX_STATES:
        return True
    from ssprisk.kernels.topological import symmetry

    inside = np.zeros(rows.state_ptr.size - 1, bool)
    for c in np.flatnonzero(sizes >= AMG_MIN_UNKNOWNS):
        states = comp_states[comp_ptr[c] : comp_ptr[c + 1]]
        inside[states] = True
        if symmetry(states, inside, rows.state_ptr, rows.atom_ptr, rows.succ, allowed) >= AMG_MIN_SYMMETRY:
            return True
        inside[states] = False
    return False


def _exact_component(states, J, row_policy, model, allowed, lin: AbsorbingSolver) -> bool:
    """Policy iteration on one component from its greedy rows, each evaluation by sparse LU
    (:class:`~ssprisk.operators.linalg.AbsorbingSolver`); False if it does not settle or a
    system is singular (an improper policy)."""
    from ssprisk.kernels.topological import component_system, improve

    n = states.size
    for _ in range(EXACT_MAX_ITER):
        i, k, v, b = component_system(states, row_policy, J, *model)
        try:
            x = lin.solve(sp.csc_array((v, (i, k)), shape=(n, n)), b)
        except SingularSystemError:
            return False
        if not np.all(np.isfinite(x)):
            return False
        J[states] = x
        if improve(states, J, row_policy, *model, allowed, TIE_RTOL) == 0:
            return True
    return False


def _certificate(ssp: SSP, risk, rows, finite, allowed, enter, layer) -> RobustCertificate:
    """The finiteness certificate of E from the pipeline's almost-sure reachability."""
    S, A = ssp.n_states, ssp.n_actions
    allowed_sa = np.zeros(S * A, bool)
    allowed_sa[rows.pair[allowed]] = True
    return RobustCertificate(
        finite=True, all_policies_finite=None, bound=np.inf, all_policies_bound=None, tau=int(layer.max(initial=0)),
        offending_states=np.empty(0, np.int64), finite_states=finite, allowed=allowed_sa.reshape(S, A),
        policy=np.where(enter >= 0, rows.action[np.maximum(enter, 0)], 0), u_bar=float("nan"),
        traps=np.empty(0, np.int64), risk=risk,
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
