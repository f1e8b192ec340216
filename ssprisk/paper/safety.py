r"""Trading cost for safety: the exact frontier of expected cost against the probability of failing.

The paper's only empirical criterion is Table 1's failure rate, and its claim is that risk
aversion lowers it. The question a practitioner asks is a constrained one: *the cheapest policy
that fails at most* :math:`\delta` *of the time*. This module answers it on Table 1's three maps
and on FrozenLake 8x8, exactly (:func:`ssprisk.pareto`, :func:`ssprisk.solve_constrained`):

* **The crash model.** Entering an obstacle ends the episode as a failure (the rover's
  ``obstacle_mode="fail"``, :mod:`ssprisk.rover.gridworld`) at a stated cost :math:`C`:
  :data:`CRASH_COSTS` are the paper's obstacle cost 5 and a penalty of 100 (the model panel's
  crash). A failure that costs little is the cheapest way to end an episode: the risk-neutral
  optimum then crashes on purpose (its failure probability is near 1), and so do the risk-averse
  ones, whose tail prefers the sure cost of a crash to a long walk among obstacles.
* **The frontier** :math:`f(\delta) = \min\{E[C] : P(\text{failure}) \le \delta\}`, exact and
  piecewise linear (:func:`frontier_table`: its vertices), and the policies of the measures of
  Table 1 (nested E, CVaR, EVaR; static CVaR, EVaR) as points :math:`(P(\text{failure}), E[C])`
  of the same model (:func:`policy_points`), every number exact: the failure probability by
  :func:`ssprisk.outcome_probabilities` on the nominal map, the expected cost by an exact policy
  evaluation. A point on the frontier is as safe as its cost allows; a point above it pays for
  safety it does not get.
* **FrozenLake 8x8** (slippery), with its holes as failures (``from_gymnasium(failure="auto")``)
  at no extra cost and at :data:`HOLE_COSTS`.

The failure probability here is the *exact rate of a policy on one model* (the nominal map):
:func:`ssprisk.outcome_probabilities`, the ``fr_nominal`` of the model panel; Table 1's
``fr_exact`` averages the exact rate over sampled maps, and ``fr`` is Monte Carlo.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ssprisk.api import solve
from ssprisk.constrained import outcome_probabilities, pareto, solve_constrained
from ssprisk.constrained.functionals import expected_cost
from ssprisk.constrained.pareto import frontier_value
from ssprisk.io.gym import from_gymnasium
from ssprisk.model.mdp import SSP
from ssprisk.operators.additive import evaluate_linear
from ssprisk.rover.grid import PAPER_SIZES, RoverGrid, paper_grid_spec
from ssprisk.static import evaluate_static, solve_static
from ssprisk.status import HAS_VALUES

__all__ = [
    "CRASH_COSTS",
    "QUICK_SAFETY_SIZES",
    "HOLE_COSTS",
    "SAFETY_NESTED",
    "SAFETY_STATIC",
    "SAFETY_BOUNDS",
    "crash_grid",
    "frozen_lake",
    "policy_points",
    "frontier_table",
    "safety_panel",
    "safety_summary",
    "constrained_check",
]

#: The maps of ``reproduce --quick`` (the 10x20 frontier takes longest).
QUICK_SAFETY_SIZES = ((4, 5), (10, 10))
#: The crash's cost on Table 1's maps: the paper's obstacle cost, and a stated penalty.
CRASH_COSTS = (5.0, 100.0)
#: The cost of falling into a hole of FrozenLake 8x8, beside the step's (1 a step, the last free).
HOLE_COSTS = (0.0, 100.0)
#: The nested measures of Table 1, drawn as points.
SAFETY_NESTED = ("e", "cvar:0.7", "cvar:0.3", "evar:0.7", "evar:0.3")
#: The static measures of the total cost, drawn as points.
SAFETY_STATIC = ("cvar:0.3", "evar:0.3")
#: The failure bounds at which the summary reads the frontier.
SAFETY_BOUNDS = (0.05, 0.1, 0.2, 0.5)
#: Static EVaR's tolerance here (its default, 1e-4, as elsewhere).
EVAR_TOL = 1e-4


def crash_grid(M: int, N: int, collision_cost: float, *, slip: float = 0.1) -> RoverGrid:
    """Table 1's ``M x N`` map (its layout seed and uncertain obstacles) under the crash model:
    entering an obstacle ends the episode as a failure at cost ``collision_cost``."""
    spec = paper_grid_spec(M, N)
    return RoverGrid(int(M), int(N), slip=slip, n_uncertain=spec["n_uncertain"], seed=spec["map_seed"],
                     obstacle_mode="fail", collision_cost=float(collision_cost))  # fmt: skip


def frozen_lake(hole_cost: float = 0.0) -> SSP:
    """FrozenLake-v1 8x8, slippery, its holes failures costing ``hole_cost`` more than a step."""
    import gymnasium  # the optional dependency, on first use

    env = gymnasium.make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    return from_gymnasium(env, failure="auto", failure_cost=hole_cost)


def policy_points(ssp: SSP, *, nested=SAFETY_NESTED, static=SAFETY_STATIC) -> pd.DataFrame:
    """The optimal policies of the measures as points of the model: one row per measure with
    ``objective`` (nested or static), ``risk``, ``status``, ``p_failure`` (exact, from the start)
    and ``expected_cost`` (exact); NaN for a measure whose value is infinite (no point)."""
    f = expected_cost(ssp).cost
    rows = []
    for spec in nested:
        sol = solve(ssp, spec, on_failure="return")
        row = {"objective": "nested", "risk": sol.risk.name, "status": sol.status}
        if sol.status in HAS_VALUES:
            ev = evaluate_linear(ssp, sol.policy, [f])
            row.update(p_failure=outcome_probabilities(ssp, sol.policy).at_start["failure"],
                       expected_cost=float(ev.values[0, ssp.start]))  # fmt: skip
        rows.append(row)
    for spec in static:
        opts = {"tol": EVAR_TOL} if spec.startswith("evar") else {}
        sol = solve_static(ssp, spec, on_failure="return", **opts)
        row = {"objective": "static", "risk": sol.risk.name, "status": sol.status}
        if sol.status in HAS_VALUES:
            row.update(p_failure=outcome_probabilities(ssp, sol.policy).at_start["failure"],
                       expected_cost=evaluate_static(ssp, "e", sol.policy).value)  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows, columns=["objective", "risk", "status", "p_failure", "expected_cost"])


def frontier_table(ssp: SSP) -> pd.DataFrame:
    """The vertices of the exact frontier of ``ssp`` (:func:`ssprisk.pareto`): ``p_failure``,
    ``expected_cost`` and the ``multiplier`` of the edge to the next vertex (the marginal cost of
    a unit of failure probability there)."""
    front = pareto(ssp, "e", "P(failure)")
    return front.to_frame().rename(columns={"P(failure)": "p_failure", "e": "expected_cost"})


def safety_panel(sizes=PAPER_SIZES, costs=CRASH_COSTS, *, hole_costs=HOLE_COSTS) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(frontiers, points)`` of every model: Table 1's maps under the crash model at each cost,
    and FrozenLake 8x8 at each hole cost; both tables carry ``model`` (e.g. ``"10x10 C=100"``)."""
    models = [(f"{M}x{N} C={c:g}", crash_grid(M, N, c).ssp) for M, N in sizes for c in costs]
    models += [(f"FrozenLake 8x8 hole={c:g}", frozen_lake(c)) for c in hole_costs]
    fronts, points = [], []
    for name, ssp in models:
        fronts.append(frontier_table(ssp).assign(model=name))
        points.append(policy_points(ssp).assign(model=name))
    front = pd.concat(fronts, ignore_index=True)[["model", "p_failure", "expected_cost", "multiplier"]]
    pts = pd.concat(points, ignore_index=True)[["model", "objective", "risk", "status", "p_failure",
                                                 "expected_cost"]]  # fmt: skip
    return front, pts


def safety_summary(front: pd.DataFrame, points: pd.DataFrame, bounds=SAFETY_BOUNDS) -> pd.DataFrame:
    """One row per model: the least failure probability any policy attains (``p_min``) and its
    least cost, the risk-neutral optimum's failure probability and cost, the cost of the cheapest
    policy at each bound of ``bounds`` (``cost@0.05``, ...; inf below ``p_min``), and the least and
    largest failure probability of the risk-averse optima."""
    rows = []
    for model, fr in front.groupby("model", sort=False):
        G, F = fr.p_failure.to_numpy(), fr.expected_cost.to_numpy()
        pts = points[points.model == model]
        averse = pts[pts.risk != "E"].p_failure.dropna()
        row = {"model": model, "p_min": G[0], "cost_at_p_min": F[0], "p_neutral": G[-1], "cost_neutral": F[-1]}
        for d in bounds:
            row[f"cost@{d:g}"] = frontier_value(G, F, d)
        row.update(p_averse_min=averse.min() if len(averse) else np.nan,
                   p_averse_max=averse.max() if len(averse) else np.nan)  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows)


def constrained_check(ssp: SSP, delta: float) -> dict:
    """The constrained optimum at ``delta`` by :func:`ssprisk.solve_constrained`, as a row (its value,
    status, dual bound, exact failure probability and randomized states): the frontier's point,
    solved on its own."""
    sol = solve_constrained(ssp, "e", {"P(failure)": delta}, on_failure="return")
    return {
        "delta": delta,
        "status": sol.status,
        "expected_cost": sol.value,
        "dual_bound": sol.dual_bound,
        "p_failure": sol.outcomes.get("failure", np.nan),
        "randomized": list(sol.stats.randomized_states),
    }
