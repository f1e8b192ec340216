r"""Maps of per-cell quantities on a rover grid: the optimal values and the expected visits.

Two pictures that the notebooks ask for, both drawn by :func:`plot_cell_values`:

* :func:`fig_value_map` (notebook 03): the heat map of :math:`J^*(s)`, the nested risk of the
  cost to go from every cell, one panel per measure.
* :func:`fig_occupancy` (notebook 02): how the adversary of the risk envelope compounds. Nested
  risk is a robust MDP: :math:`J^*` is the expected total cost of the optimal policy under the
  worst-case kernels :math:`q_s \in \mathcal Q(p_s)` that maximize each step
  (:meth:`ssprisk.RiskMeasure.worst_case`, :func:`ssprisk.rover.analyses.worst_case_chain`).
  The expected visits :math:`x(s)` of each cell before the goal, under the nominal kernel and
  under the worst-case one, show where the adversary holds the rover and for how long
  (:math:`\sum_s x(s)` is the expected number of steps).

Cells are drawn as in :func:`ssprisk.paper.figures.plot_policy`: cell ``(row, col)`` is state
``row * N + col``, row 0 at the bottom. The colour maps are perceptually uniform and monotone in
lightness (viridis), so a map reads in greyscale; obstacles are hatched (``//`` certain, ``..``
uncertain), the start and the goal lettered, and every colour bar names its quantity and unit
(the rover's cost is 1 per step, 5 per step in an obstacle; :mod:`ssprisk.rover.grid`).
Uncertified values (status not ``"optimal"``) are named so in their panel's title.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patheffects
from matplotlib.colors import LogNorm, Normalize
from matplotlib.patches import Patch, Rectangle

from ssprisk.api import solve
from ssprisk.paper.style import figure_style
from ssprisk.risk import Expectation, as_measure
from ssprisk.rover.analyses import WorstCaseChain, worst_case_chain
from ssprisk.rover.grid import RoverGrid

__all__ = ["COST_UNIT", "plot_cell_values", "cell_legend_handles", "fig_value_map", "occupancies", "fig_occupancy"]

#: The unit of the rover's costs, for colour bars and axes.
COST_UNIT = "cost (1 per step, 5 in an obstacle)"

_CMAP = "viridis"
_BAD = "#d9d9d9"  # cells without a value: the goal of a log map, cells never visited
_HATCH = {"obstacle": "////", "uncertain obstacle": "...."}


def _cmap():
    return plt.get_cmap(_CMAP).with_extremes(bad=_BAD)


def cell_legend_handles() -> list[Patch]:
    """Legend patches for the hatches of :func:`plot_cell_values` and the cells without a value."""
    handles = [Patch(facecolor="white", edgecolor="#333333", hatch=h, label=n) for n, h in _HATCH.items()]
    return [*handles, Patch(facecolor=_BAD, edgecolor="#999999", label="no value (goal, or never visited)")]


def plot_cell_values(
    grid: RoverGrid,
    values,
    *,
    ax=None,
    norm=None,
    label: str = "",
    title: str | None = None,
    colorbar: bool = True,
):
    """Draw one value per cell of ``grid`` as a heat map, with obstacles hatched and a colour bar.

    Parameters
    ----------
    grid : RoverGrid
    values : array_like of float, shape (n_states,)
        One value per state (cell ``divmod(s, N)``). Values that are not finite, and values
        ``<= 0`` on a logarithmic ``norm``, are drawn in the "no value" grey; an infinite value
        is lettered ``∞``.
    ax : matplotlib Axes, optional
    norm : matplotlib Normalize, optional
        The colour scale (default: linear over the finite values); pass a shared one to compare
        panels.
    label : str, optional
        The colour bar's label: the quantity and its unit.
    title : str, optional
    colorbar : bool, optional
        Draw the colour bar (default True).

    Returns
    -------
    matplotlib Axes
        Its first image is the heat map.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (grid.n_states,):
        raise ValueError(f"values must have shape ({grid.n_states},), got {v.shape}")
    if ax is None:
        _, ax = plt.subplots(figsize=(0.4 * grid.N + 1.6, 0.4 * grid.M + 0.6))
    shown = np.isfinite(v) & ((v > 0) if isinstance(norm, LogNorm) else True)
    if norm is None:
        finite = v[np.isfinite(v)]
        norm = Normalize(float(finite.min(initial=0.0)), float(finite.max(initial=1.0)))
    image = ax.imshow(np.ma.masked_where(~shown, v).reshape(grid.M, grid.N), origin="lower", cmap=_cmap(),
                      norm=norm, interpolation="nearest")  # fmt: skip
    kinds = grid.as_array().ravel()  # 0 free, 1 obstacle, 2 uncertain, 3 start, 4 goal
    row, col = grid.coords(np.arange(grid.n_states))
    for s in np.flatnonzero((kinds == 1) | (kinds == 2)):
        hatch = _HATCH["obstacle" if kinds[s] == 1 else "uncertain obstacle"]
        ax.add_patch(Rectangle((col[s] - 0.5, row[s] - 0.5), 1, 1, fill=False, hatch=hatch, lw=0, edgecolor="white"))
    outline = [patheffects.withStroke(linewidth=2.0, foreground="black")]
    letters = {grid.start_state: "S", grid.goal_state: "G"}
    letters |= {int(s): "∞" for s in np.flatnonzero(np.isinf(v))}
    for s, text in letters.items():
        ax.text(col[s], row[s], text, ha="center", va="center", color="white", fontsize=9, fontweight="bold",
                path_effects=outline)  # fmt: skip
    ax.set_xticks(np.arange(-0.5, grid.N, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, grid.M, 1), minor=True)
    ax.grid(which="minor", color="#ffffff", lw=0.4, alpha=0.6)
    ax.tick_params(which="both", bottom=False, left=False, labelbottom=False, labelleft=False)
    if colorbar:
        ax.figure.colorbar(image, ax=ax, label=label, fraction=0.05, pad=0.03)
    if title:
        ax.set_title(title)
    return ax


def _status_note(sol) -> str:
    return "" if sol.status == "optimal" else f" (not certified: {sol.status})"


def fig_value_map(grid: RoverGrid, risks, *, solutions=None, log: bool = False):
    r"""Heat maps of :math:`J^*(s)` on ``grid``, one panel per measure, each with its colour bar.

    Parameters
    ----------
    grid : RoverGrid
    risks : sequence of RiskMeasure or spec
    solutions : sequence of Solution, optional
        ``solve(grid.ssp, risk)`` for each measure (solved here if not given).
    log : bool, optional
        Logarithmic colour scales (for values over several orders of magnitude; the goal, of
        value 0, is then drawn as "no value").

    Returns
    -------
    matplotlib Figure
        Each panel's title gives the measure, :math:`J^*(s_0)` and the status when it is not
        ``"optimal"``.
    """
    risks = [as_measure(r) for r in risks]
    if solutions is None:
        solutions = [solve(grid.ssp, r, on_failure="return") for r in risks]
    if len(solutions) != len(risks):
        raise ValueError(f"{len(risks)} measures but {len(solutions)} solutions")
    with figure_style():
        width = 0.3 * grid.N + 1.6
        fig, axes = plt.subplots(1, len(risks), figsize=(width * len(risks), 0.3 * grid.M + 1.3), squeeze=False,
                                 layout="constrained")  # fmt: skip
        for ax, risk, sol in zip(axes[0], risks, solutions, strict=True):
            J = np.asarray(sol.J, dtype=np.float64)
            finite = J[np.isfinite(J) & (J > 0)]
            norm = LogNorm(finite.min(), finite.max()) if log and finite.size else None
            title = f"{risk.name}: J*(s0) = {sol.value_at():#.4g}{_status_note(sol)}"
            plot_cell_values(grid, J, ax=ax, norm=norm, label=f"J*(s), {COST_UNIT}", title=title)
        fig.legend(handles=cell_legend_handles()[:2], loc="outside lower center", ncol=2, frameon=False)
    return fig


def occupancies(grid: RoverGrid, risk, solution=None) -> tuple[WorstCaseChain, WorstCaseChain]:
    """The chains of ``solution``'s policy under the nominal kernel and under ``risk``'s worst case.

    The nominal chain is :func:`~ssprisk.rover.analyses.worst_case_chain` of the expectation,
    whose worst-case distribution is the nominal one, for the same policy.

    Parameters
    ----------
    grid : RoverGrid
    risk : RiskMeasure or spec
    solution : Solution, optional
        ``solve(grid.ssp, risk)`` (solved here if not given); its value at the start must be finite.

    Returns
    -------
    (WorstCaseChain, WorstCaseChain)
        Nominal, then worst case; ``occupancy`` is the expected visits of each state before the
        goal and ``horizon`` their sum, the expected number of steps.
    """
    risk = as_measure(risk)
    sol = solve(grid.ssp, risk) if solution is None else solution
    return worst_case_chain(grid, Expectation(), sol), worst_case_chain(grid, risk, sol)


def fig_occupancy(grid: RoverGrid, risk, *, solution=None):
    """Expected visits of each cell before the goal: nominal kernel against ``risk``'s worst case.

    Both panels follow the same policy (``solution``'s, the optimum of ``risk`` by default) and
    share one logarithmic colour scale, so the cells where the adversary holds the rover stand
    out; each title gives the expected number of steps (the chain's horizon).

    Parameters
    ----------
    grid : RoverGrid
    risk : RiskMeasure or spec
    solution : Solution, optional
        ``solve(grid.ssp, risk)`` (solved here if not given).

    Returns
    -------
    matplotlib Figure
    """
    risk = as_measure(risk)
    sol = solve(grid.ssp, risk) if solution is None else solution
    chains = occupancies(grid, risk, sol)
    visits = np.concatenate([c.occupancy for c in chains])
    top = float(visits.max())
    # one shared scale over the visited cells, at most 8 decades deep (fainter cells are all "rare")
    norm = LogNorm(max(float(visits[visits > 0].min()), top * 1e-8), top, clip=True)
    titles = (
        f"nominal kernel: {chains[0].horizon:,.1f} steps expected",
        f"worst case of {risk.name}: {chains[1].horizon:,.4g} steps expected",
    )
    with figure_style():
        width = 0.3 * grid.N + 0.4
        fig, axes = plt.subplots(1, 2, figsize=(2 * width + 1.2, 0.3 * grid.M + 1.6), layout="constrained")
        for ax, chain, title in zip(axes, chains, titles, strict=True):
            plot_cell_values(grid, chain.occupancy, ax=ax, norm=norm, title=title, colorbar=False)
        fig.colorbar(axes[1].images[0], ax=list(axes), label="expected visits before the goal (steps)", shrink=0.9)
        given = f"the policy of the given {sol.risk.name} solution"
        policy = f"the {risk.name}-optimal policy" if solution is None else given
        fig.suptitle(f"{grid.M}x{grid.N} rover grid, {policy}{_status_note(sol)}")
        fig.legend(handles=cell_legend_handles(), loc="outside lower center", ncol=3, frameon=False)
    return fig
