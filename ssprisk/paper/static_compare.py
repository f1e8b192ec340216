r"""Nested and static risk side by side on the paper's maps: does risk aversion lower the failure rate?

The paper claims that risk-averse policies collide less. Under nested risk that fails on
every model of notebook 07 (:mod:`ssprisk.paper.variants`). :func:`static_panel` asks the
same question of the *static* CVaR and EVaR of the total cost (:func:`ssprisk.solve_static`;
static CVaR's optimal policies act on the cost paid so far, static EVaR's are stationary): for
each candidate model and each of Table 1's maps it reports the risk-neutral, nested and static
values, and the exact collision probability of each optimal policy on the nominal map
(:func:`ssprisk.rover.exact_failure_probability`, :func:`ssprisk.rover.static_failure_probability`)
next to the map's collision floor.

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

__all__ = [
    "static_panel",
    "static_verdicts",
    "panel_view",
    "certified_digits",
    "STATIC_LEVELS",
    "STATIC_MEASURES",
    "EVAR_TOL",
]

#: The tail masses of the comparison (Table 1's).
STATIC_LEVELS = (0.7, 0.3)

#: The measures compared, each nested and static.
STATIC_MEASURES = ("cvar", "evar")

#: The certified relative accuracy of the static EVaR values of the panel (its bracket over beta
#: closes like the square root of the work: :mod:`ssprisk.static.evar`).
EVAR_TOL = 1e-3

_NAMES = {"cvar": "CVaR", "evar": "EVaR"}

#: Table 1's model alone (uniform slip 0.1, passable obstacles): what ``reproduce --quick`` and the
#: figure compare.
TABLE1_MODEL = {name: opts for name, opts in MODEL_VARIANTS.items() if "Table 1" in name}


def _rows(name: str, grid: RoverGrid, size: str, levels, measures) -> list[dict]:
    ssp = grid.ssp
    e = solve(ssp, "e", on_failure="return")
    floor = collision_floor(grid).probability
    base = {"variant": name, "grid": size, "floor": floor}
    rows = [{**base, "objective": "E", "risk": "E", "J": e.value_at(), "status": e.status,
             "bound": e.stats.error_bound, "fr": exact_failure_probability(grid, e.policy)}]  # fmt: skip
    for measure, eps in itertools.product(measures, levels):
        label = f"{_NAMES[measure]}_{eps:g}"
        nested = solve(ssp, f"{measure}:{eps}", on_failure="return")
        fin = bool(np.isfinite(nested.value_at()))
        fr = exact_failure_probability(grid, nested.policy) if fin else np.nan
        rows.append({**base, "objective": "nested", "risk": label, "J": nested.value_at(), "status": nested.status,
                     "bound": nested.stats.error_bound, "fr": fr})  # fmt: skip
        tol = EVAR_TOL if measure == "evar" else None
        static = solve_static(ssp, f"{measure}:{eps}", tol=tol, on_failure="return")
        fr = static_failure_probability(grid, static.policy) if np.isfinite(static.value) else np.nan
        rows.append({**base, "objective": "static", "risk": label, "J": static.value, "status": static.status,
                     "bound": static.error_bound, "fr": fr})  # fmt: skip
    return rows


def static_panel(
    variants: dict | None = None, *, sizes=PAPER_SIZES, levels=STATIC_LEVELS, measures=STATIC_MEASURES
) -> pd.DataFrame:
    """E, nested and static CVaR and EVaR on Table 1's maps under each candidate model.

    Parameters
    ----------
    variants : dict, optional
        Name -> :class:`~ssprisk.rover.RoverGrid` options (default
        :data:`ssprisk.paper.variants.MODEL_VARIANTS`, the nine models of notebook 07).
    sizes : sequence of (M, N)
        Table 1's grids (their layout seeds and uncertain obstacles).
    levels : sequence of float
        The tail masses.
    measures : sequence of {"cvar", "evar"}
        The measures, each nested and static (static EVaR certified to :data:`EVAR_TOL`).

    Returns
    -------
    pandas.DataFrame
        One row per (variant, grid, objective, risk), ``risk`` such as ``"EVaR_0.3"``: ``J``,
        ``status``, ``bound`` (its certified relative error), ``fr`` (the exact collision
        probability of the optimal policy on the nominal map; policies of an infinite value have
        none), ``floor`` (the lowest collision probability of any policy).
    """
    variants = MODEL_VARIANTS if variants is None else variants
    rows = []
    for name, opts in variants.items():
        for M, N in sizes:
            grid = RoverGrid(M, N, seed=PAPER_SEEDS[(M, N)], n_uncertain=PAPER_UNCERTAIN[(M, N)], progress=False,
                             **opts)  # fmt: skip
            rows += _rows(name, grid, f"{M}x{N}", levels, measures)
    return pd.DataFrame(rows)


def certified_digits(value: float, bound: float) -> str:
    """``value`` with the significant digits its certified relative ``bound`` supports (at most
    six; ``"≈"`` and two digits when the bound is above 1e-2 or absent)."""
    if not np.isfinite(value):
        return str(value)
    if not (np.isfinite(bound) and bound <= 1e-2):
        return f"≈{value:.2g}"
    digits = int(min(6, np.floor(-np.log10(max(bound, 1e-300))) + 1))
    return f"{value:.{digits}g}"


def panel_view(panel: pd.DataFrame, variant: str, grids=None) -> pd.DataFrame:
    """The rows of one model (and ``grids``), indexed by (grid, objective, risk): ``J`` with its
    certified digits (:func:`certified_digits`), ``status``, ``fr`` and ``floor`` to four places."""
    rows = panel[panel.variant == variant]
    if grids is not None:
        rows = rows[rows.grid.isin(list(grids))]
    J = [certified_digits(v, b) for v, b in zip(rows.J, rows.bound, strict=True)]
    view = rows.assign(J=J, fr=rows.fr.round(4), floor=rows.floor.round(4))
    return view.set_index(["grid", "objective", "risk"])[["J", "status", "fr", "floor"]]


def static_verdicts(panel: pd.DataFrame, levels=STATIC_LEVELS, measures=STATIC_MEASURES) -> pd.DataFrame:
    """Per (variant, grid), objective and measure, whether the failure rate falls with risk aversion.

    Returns
    -------
    pandas.DataFrame
        Columns ``variant, grid, headroom`` (the risk-neutral ``fr`` minus the floor), and for
        each measure ``m`` (``cvar``, ``evar``): ``falls_nested_m, falls_static_m`` and
        ``drop_static_m`` (``fr`` of E minus that of the most risk-averse static policy).
    """
    rows = []
    for (variant, grid), g in panel.groupby(["variant", "grid"], sort=False):
        fr_e = float(g.fr[g.objective == "E"].iloc[0])
        row = {"variant": variant, "grid": grid, "headroom": fr_e - float(g.floor.iloc[0])}
        for measure, obj in itertools.product(measures, ("nested", "static")):
            name = _NAMES[measure]
            frs = (float(g.fr[(g.objective == obj) & (g.risk == f"{name}_{e:g}")].iloc[0]) for e in levels)
            seq = [fr_e, *frs]
            monotone = all(np.isfinite(seq)) and all(b <= a + 1e-12 for a, b in itertools.pairwise(seq))
            row[f"falls_{obj}_{measure}"] = bool(monotone and seq[0] - seq[-1] >= FALL_MARGIN)
            if obj == "static":
                row[f"drop_static_{measure}"] = seq[0] - seq[-1]
        rows.append(row)
    return pd.DataFrame(rows)
