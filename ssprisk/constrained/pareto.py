r"""The exact trade-off between the expected cost and a probability (or another expectation).

:math:`f(d) = \min\{F(\pi) : G(\pi) \le d\}` over the proper policies is convex, non-increasing
and piecewise linear on :math:`[G_{\min}, G(\mu_0)]` (and constant beyond, :math:`\mu_0` the
risk-neutral optimum): the lower convex envelope of the points :math:`(G(\mu), F(\mu))` of the
deterministic stationary policies (Altman 1999; mixtures of two adjacent vertices attain the edges,
by one randomized state, :mod:`ssprisk.constrained.lagrangian`). Its vertices are found exactly
by the dichotomic search of Eisner & Severance (1976): for two vertices :math:`a, b`, the SSP
with costs :math:`f + \lambda g` at the slope :math:`\lambda = (F_b - F_a)/(G_a - G_b)` of their
edge either has a policy below the edge (a new vertex between them) or proves the edge is on the
envelope: its certified value :math:`V_\lambda(s_0)` is at least the edge's line, so no policy
lies below it (weak duality). Every vertex costs two SSP solves at most.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ssprisk.constrained.bounds import least_value
from ssprisk.constrained.functionals import expected_cost, parse_constraints
from ssprisk.constrained.lagrangian import MAX_SOLVES, DualPoint, Vertex, WeightedSolver, value_floor
from ssprisk.constrained.result import ConstrainedSettings
from ssprisk.constrained.solve import improper_start
from ssprisk.errors import InfeasibleError
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.risk import Expectation, parse_risk

__all__ = ["ParetoFront", "pareto", "frontier_value"]


def frontier_value(G: np.ndarray, F: np.ndarray, d: float) -> float:
    """The piecewise-linear frontier through the vertices ``(G, F)`` (``G`` increasing, ``F``
    decreasing) at the bound ``d``: ``inf`` below ``G[0]`` (no policy attains it; a bound written
    at the least value is met), ``F[-1]`` beyond ``G[-1]`` (the unconstrained optimum)."""
    d = float(d)
    if d < G[0] - 1e-15 * max(1.0, abs(G[0])):
        return np.inf
    if d >= G[-1]:
        return float(F[-1])
    return float(np.interp(d, G, F))


@dataclass(frozen=True)
class ParetoFront:
    r"""The exact trade-off curve :math:`d \mapsto f(d)` of :func:`pareto`.

    Attributes
    ----------
    constraint, objective : str
        What is traded: the constraint's spec (``"P(failure)"``) and the objective's.
    G, F : ndarray of shape (n_vertices,)
        The vertices, by increasing ``G`` (and decreasing ``F``): exact values from the start.
    policies : tuple of ndarray of int, shape (S,)
        The deterministic policy of each vertex.
    multipliers : ndarray of shape (n_vertices - 1,)
        The slope :math:`-\lambda` of each edge is :math:`-` this: the price of the constraint.
    error_bound : float
        The certified relative distance between the edges and the envelope (every edge's
        Lagrangian solve is at least its line, within this).
    bounds : ndarray, values : ndarray
        The bounds asked for and :math:`f` there (``inf`` below :math:`G_{\min}`).
    wall_time : float
    solves : int
    """

    constraint: str
    objective: str
    G: np.ndarray
    F: np.ndarray
    policies: tuple = field(repr=False)
    multipliers: np.ndarray = field(repr=False)
    error_bound: float
    bounds: np.ndarray = field(repr=False)
    values: np.ndarray = field(repr=False)
    wall_time: float = float("nan")
    solves: int = 0

    def value_at(self, d: float) -> float:
        """:math:`f(d)`: the constrained optimum at the bound ``d`` (``inf`` below the least ``G``)."""
        return frontier_value(self.G, self.F, d)

    def to_frame(self):
        """The vertices as a pandas DataFrame (columns ``G``, ``F``, ``multiplier`` of the edge to the
        next vertex, NaN for the last)."""
        import pandas as pd  # tables only: loads on first use

        lam = np.append(self.multipliers, np.nan)
        return pd.DataFrame({self.constraint: self.G, self.objective: self.F, "multiplier": lam})


def pareto(ssp: SSP, objective="e", constraint: str = "P(failure)", bounds=None, *, costs=None,
           settings: ConstrainedSettings | None = None, **options) -> ParetoFront:  # fmt: skip
    r"""The exact trade-off curve of the expected cost against a probability (or an expectation).

    Parameters
    ----------
    ssp : SSP
    objective : "e"
        The expected total cost (the curve of static CVaR is not piecewise linear in general).
    constraint : str
        A linear constraint spec of :func:`ssprisk.solve_constrained`: ``"P(failure)"``, any
        outcome's probability, ``"e[NAME]"`` with ``costs``.
    bounds : array_like, optional
        Bounds :math:`d` at which to give :math:`f(d)` (``ParetoFront.values``); the vertices are
        computed in any case.
    settings, **options
        Of :class:`~ssprisk.constrained.ConstrainedSettings` (``tol``).

    Returns
    -------
    ParetoFront

    Examples
    --------
    >>> import ssprisk
    >>> rows = [("home", "dash", "dock", 0.8, 1.0), ("home", "dash", "crash", 0.2, 1.0),
    ...         ("home", "crawl", "dock", 1.0, 4.0)]
    >>> ssp = ssprisk.SSP.from_transitions(rows, start="home", goal="dock", failure="crash")
    >>> front = ssprisk.pareto(ssp, "e", "P(failure)", bounds=[0.0, 0.1, 0.3])
    >>> front.G.tolist(), front.F.tolist(), front.values.tolist()  # crawl ... dash: 4 - 15 d
    ([0.0, 0.2], [4.0, 1.0], [4.0, 2.5, 1.0])
    """
    check_ssp(ssp)
    t0 = time.perf_counter()
    if not isinstance(parse_risk(objective), Expectation):
        raise ValueError(f"pareto traces the expected cost against a constraint; got the objective {objective!r}")
    s = ConstrainedSettings.build(settings, **options)
    (con,) = parse_constraints(ssp, {constraint: 1.0 if constraint.upper().startswith("P(") else 0.0}, costs)
    why = improper_start(ssp, "pareto")
    if why is not None:
        raise InfeasibleError(f"pareto: {why}")
    if not con.linear:
        raise ValueError(f"pareto traces a linear constraint (a probability or an expectation), got {constraint!r}")
    ws = WeightedSolver(ssp, expected_cost(ssp), con.functional, s.tol)
    p0 = ws.at(0.0)
    top = ws.vertex(p0)
    _, _, policy = least_value(ssp, con.functional.cost, p0.J, -np.inf, s.tol)
    bottom = ws.vertex(DualPoint(np.inf, p0.J, policy, np.nan, False))
    verts, worst = _envelope(ws, bottom, top)
    G = np.array([v.G for v in verts])
    if con.functional.kind == "probability":  # exact up to round-off: a probability, in [0, 1]
        G = np.clip(G, 0.0, 1.0)
    F = np.array([v.F for v in verts])
    lam = np.array([(F[i] - F[i + 1]) / (G[i + 1] - G[i]) for i in range(len(verts) - 1)])
    front = ParetoFront(con.spec, "e", G, F, tuple(v.policy for v in verts), lam, worst, np.zeros(0), np.zeros(0),
                        time.perf_counter() - t0, ws.solves)  # fmt: skip
    if bounds is not None:
        b = np.atleast_1d(np.asarray(bounds, dtype=float))
        vals = np.array([front.value_at(x) for x in b])
        front = ParetoFront(con.spec, "e", G, F, front.policies, lam, worst, b, vals, front.wall_time, ws.solves)
    return front


def _envelope(ws: WeightedSolver, low: Vertex, high: Vertex) -> tuple[list, float]:
    """The vertices of the lower envelope between ``low`` (least G) and ``high`` (the risk-neutral
    optimum), by increasing G, and the certified relative gap of its edges."""
    if high.G <= low.G:  # the risk-neutral optimum already has the least G: one vertex
        return [high], 0.0
    if low.F <= high.F:  # the least-G policy is no dearer: it dominates
        return [low], 0.0
    floor = value_floor(ws.ssp, ws.f.cost + ws.g.cost)
    out, worst, stack = [low], 0.0, [(low, high)]
    while stack and ws.solves < MAX_SOLVES:
        a, b = stack.pop()  # a.G < b.G, a.F > b.F
        lam = (a.F - b.F) / (b.G - a.G)
        point = ws.at(lam, policy0=b.policy)
        line = b.F + lam * b.G
        J0 = float(point.J[ws.ssp.start])
        if J0 >= line - ws.tol * max(abs(line), floor):
            worst = max(worst, max(line - point.lower, 0.0) / max(abs(line), floor))
            out.append(b)  # the edge (a, b) is on the envelope
            continue
        c = ws.vertex(point)
        if c.G <= a.G and c.F < a.F:  # as safe as a and cheaper: a was not lexicographically least
            out = [v for v in out if v is not a] + [c]
            stack.append((c, b))
        elif a.G < c.G < b.G:
            stack.extend([(c, b), (a, c)])  # (a, c) first
        else:  # round-off: no vertex strictly between them
            out.append(b)
    out = sorted({(v.G, v.F): v for v in out}.values(), key=lambda v: v.G)
    return out, worst
