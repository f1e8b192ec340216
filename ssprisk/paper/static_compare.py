r"""Nested and static risk side by side on the paper's maps: does risk aversion lower the failure rate?

The paper claims that risk-averse policies collide less. Under nested risk that fails on
every model of notebook 07 (:mod:`ssprisk.paper.variants`). :func:`static_panel` asks the
same question of the *static* CVaR of the total cost (:func:`ssprisk.solve_static`), whose
optimal policies act on the cost paid so far: for each candidate model and each of Table 1's
maps it reports the risk-neutral, nested-CVaR and static-CVaR values, and the exact collision
probability of each optimal policy on the nominal map (:func:`ssprisk.rover.exact_failure_probability`,
:func:`ssprisk.rover.static_failure_probability`) next to the map's collision floor.

"Falls" uses notebook 07's rule (:data:`ssprisk.paper.variants.FALL_MARGIN`): the failure rate
does not rise from E to ε = 0.7 to ε = 0.3 (to 1e-12) and drops by at least five points in all.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from ssprisk.api import solve
from ssprisk.paper.variants import FALL_MARGIN, MODEL_VARIANTS
from ssprisk.rover.analyses import collision_floor, exact_failure_probability, static_failure_probability
from ssprisk.rover.grid import PAPER_SEEDS, PAPER_SIZES, PAPER_UNCERTAIN, RoverGrid
from ssprisk.static import solve_static

__all__ = ["static_panel", "static_verdicts", "STATIC_LEVELS"]

#: The tail masses of the comparison (Table 1's).
STATIC_LEVELS = (0.7, 0.3)


def _rows(name: str, grid: RoverGrid, size: str, levels) -> list[dict]:
    ssp = grid.ssp
    e = solve(ssp, "e", on_failure="return")
    floor = collision_floor(grid).probability
    base = {"variant": name, "grid": size, "floor": floor}
    rows = [{**base, "objective": "E", "risk": "E", "J": e.value_at(), "status": e.status,
             "fr": exact_failure_probability(grid, e.policy)}]  # fmt: skip
    for eps in levels:
        nested = solve(ssp, f"cvar:{eps}", on_failure="return")
        fin = bool(np.isfinite(nested.value_at()))
        fr = exact_failure_probability(grid, nested.policy) if fin else np.nan
        rows.append({**base, "objective": "nested", "risk": f"CVaR_{eps:g}", "J": nested.value_at(),
                     "status": nested.status, "fr": fr})  # fmt: skip
        static = solve_static(ssp, f"cvar:{eps}", on_failure="return")
        rows.append({**base, "objective": "static", "risk": f"CVaR_{eps:g}", "J": static.value,
                     "status": static.status, "fr": static_failure_probability(grid, static.policy)})  # fmt: skip
    return rows


def static_panel(variants: dict | None = None, *, sizes=PAPER_SIZES, levels=STATIC_LEVELS) -> pd.DataFrame:
    """E, nested CVaR and static CVaR on Table 1's maps under each candidate model.

    Parameters
    ----------
    variants : dict, optional
        Name -> :class:`~ssprisk.rover.RoverGrid` options (default
        :data:`ssprisk.paper.variants.MODEL_VARIANTS`, the nine models of notebook 07).
    sizes : sequence of (M, N)
        Table 1's grids (their layout seeds and uncertain obstacles).
    levels : sequence of float
        The CVaR tail masses.

    Returns
    -------
    pandas.DataFrame
        One row per (variant, grid, objective, risk): ``J``, ``status``, ``fr`` (the exact
        collision probability of the optimal policy on the nominal map; nested policies of an
        infinite value have none), ``floor`` (the lowest collision probability of any policy).
    """
    variants = MODEL_VARIANTS if variants is None else variants
    rows = []
    for name, opts in variants.items():
        for M, N in sizes:
            grid = RoverGrid(M, N, seed=PAPER_SEEDS[(M, N)], n_uncertain=PAPER_UNCERTAIN[(M, N)], progress=False,
                             **opts)  # fmt: skip
            rows += _rows(name, grid, f"{M}x{N}", levels)
    return pd.DataFrame(rows)


def static_verdicts(panel: pd.DataFrame, levels=STATIC_LEVELS) -> pd.DataFrame:
    """Per (variant, grid) and objective, whether the failure rate falls with risk aversion.

    Returns
    -------
    pandas.DataFrame
        Columns ``variant, grid, headroom`` (the risk-neutral ``fr`` minus the floor),
        ``falls_nested, falls_static`` and ``drop_static`` (``fr`` of E minus that of the most
        risk-averse static CVaR).
    """
    rows = []
    for (variant, grid), g in panel.groupby(["variant", "grid"], sort=False):
        fr_e = float(g.fr[g.objective == "E"].iloc[0])
        row = {"variant": variant, "grid": grid, "headroom": fr_e - float(g.floor.iloc[0])}
        for obj in ("nested", "static"):
            seq = [fr_e, *(float(g.fr[(g.objective == obj) & (g.risk == f"CVaR_{e:g}")].iloc[0]) for e in levels)]
            monotone = all(np.isfinite(seq)) and all(b <= a + 1e-12 for a, b in itertools.pairwise(seq))
            row[f"falls_{obj}"] = bool(monotone and seq[0] - seq[-1] >= FALL_MARGIN)
            if obj == "static":
                row["drop_static"] = seq[0] - seq[-1]
        rows.append(row)
    return pd.DataFrame(rows)
