r"""Diagrams of the candidate rover models: the stand-in for the paper's missing Figure 2.

The paper's Figure 2 gives the rover's transition probabilities per cell type; our copy lacks it,
so notebook 07 compares nine candidate models (:data:`ssprisk.paper.variants.MODEL_VARIANTS`).
Each is a slip model and an obstacle mode of :mod:`ssprisk.rover.gridworld`. This module draws
what each one does in the place where they differ: a cell **next to an obstacle**, the rover
aiming East with the obstacle to its North.

Every number drawn is read from the model's own SSP (:class:`ssprisk.rover.RoverGrid` on a
3 x 3 grid with one obstacle): the probability of each direction from the centre cell, what
entering the obstacle does (its cost and where the run goes on), and the slip of a cell with no
obstacle next to it, where the ``"celltype"`` model does not slip.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import FancyArrowPatch, Rectangle

from ssprisk.paper import style
from ssprisk.paper.variants import MODEL_VARIANTS
from ssprisk.rover.grid import ACTIONS, RoverGrid
from ssprisk.rover.gridworld import step_targets

__all__ = ["CellTransitions", "cell_transitions", "fig_model_diagrams", "DIAGRAM_OBSTACLE", "DIAGRAM_ACTION"]

#: The diagram's 3 x 3 grid (row 0 at the bottom): the rover in the centre, one obstacle to its North.
_SHAPE = (3, 3)
_CENTRE = (1, 1)
#: The obstacle cell of the diagram, as (row, col).
DIAGRAM_OBSTACLE = (2, 1)
#: The action drawn: the rover aims East, so the obstacle lies across its slip, not ahead.
DIAGRAM_ACTION = "E"
#: A cell of the diagram's grid with no obstacle among its neighbours (the bottom-left corner).
_AWAY = (0, 0)


@dataclass(frozen=True)
class CellTransitions:
    """What one model does next to an obstacle (:func:`cell_transitions`).

    Attributes
    ----------
    probabilities : dict of str to float
        Direction (``"E"``, ``"W"``, ``"N"``, ``"S"``) to the probability that the aimed move
        ends up going that way, from a cell whose North neighbour is an obstacle; they sum to one.
    obstacle_mode : str
        The mode (:data:`ssprisk.rover.gridworld.OBSTACLE_MODES`).
    obstacle_cost : float
        The cost of a collision: the obstacle cell's step cost (``"passable"``, ``"crash"``,
        ``"reset"``), the blocked move's extra cost (``"wall"``), the entering step's outcome cost
        (``"fail"``).
    after : str
        Where the run goes from the obstacle: ``"moves on"`` (passable), ``"goal"`` (crash: the run
        ends), ``"start"`` (reset), ``"stays"`` (wall: the move is blocked), ``"ends"`` (fail: a
        terminal failure).
    slip_away : float
        The probability that the aimed move does not happen in a cell with no obstacle next to it.
    """

    probabilities: dict
    obstacle_mode: str
    obstacle_cost: float
    after: str
    slip_away: float

    @property
    def slip_here(self) -> float:
        """The probability that the aimed move does not happen next to the obstacle."""
        return 1.0 - self.probabilities[DIAGRAM_ACTION]

    def effect(self) -> str:
        """One line on what entering the obstacle does, with its cost."""
        c = f"{self.obstacle_cost:g}"
        return {
            "passable": f"passable: costs {c} a step",
            "crash": f"crash: pays {c}, run ends",
            "fail": f"failure: pays {c}, run ends",
            "reset": f"reset: pays {c}, back to start",
            "wall": f"wall: blocked, stays, pays +{c}",
        }[self.obstacle_mode]


def cell_transitions(options: dict) -> CellTransitions:
    """The transitions of one candidate model next to an obstacle, read from its SSP.

    Parameters
    ----------
    options : dict
        :class:`~ssprisk.rover.RoverGrid` options (``slip``, ``slip_model``, ``obstacle_mode``,
        ``collision_cost``), e.g. a value of :data:`ssprisk.paper.variants.MODEL_VARIANTS`.

    Returns
    -------
    CellTransitions

    Examples
    --------
    >>> t = cell_transitions({"slip": 0.1, "slip_model": "toward_obstacles"})
    >>> {k: round(v, 3) for k, v in t.probabilities.items()}
    {'E': 0.9, 'W': 0.0, 'N': 0.1, 'S': 0.0}
    >>> t.effect(), round(t.slip_away, 12)
    ('passable: costs 5 a step', 0.1)
    """
    grid = RoverGrid(*_SHAPE, obstacles=[DIAGRAM_OBSTACLE], progress=False, **options)
    ssp = grid.ssp
    a = ACTIONS.index(DIAGRAM_ACTION)
    targets = step_targets(*_SHAPE)
    s, obs = grid.state(*_CENTRE), grid.state(*DIAGRAM_OBSTACLE)
    succ, prob = ssp.succ[s, a], ssp.prob[s, a]
    walls = grid.bumps is not None
    blocked = grid.bumps[s, a] if walls else np.zeros(prob.shape, bool)
    # the centre has no off-grid move, so its only blocked move is the one into the obstacle
    probs = {}
    for k, d in enumerate(ACTIONS):
        to = targets[s, k]
        hit = blocked if walls and to == obs else (succ == to) & ~blocked
        probs[d] = float(prob[hit].sum())
    mode = grid.obstacle_mode
    if mode == "wall":
        cost = float(ssp.outcome_cost[s, a][blocked].max())
    elif mode == "fail":
        enter = (succ == obs) & (prob > 0)
        cost = float(ssp.outcome_cost[s, a][enter].max())
    else:
        cost = float(ssp.cost[obs, a])
    live = ssp.prob[obs, a] > 0
    nxt = set(ssp.succ[obs, a][live].tolist())
    after = {"wall": "stays", "fail": "ends"}.get(mode)
    if after is None:
        after = "goal" if nxt == {ssp.goal} else "start" if nxt == {ssp.start} else "moves on"
    away = grid.state(*_AWAY)
    a_to = targets[away, a]
    slip_away = 1.0 - float(ssp.prob[away, a][ssp.succ[away, a] == a_to].sum())
    return CellTransitions(probs, mode, cost, after, slip_away)


def _panel(ax, name: str, t: CellTransitions) -> None:
    """One model's 3 x 3 neighbourhood: the rover in the centre, arrows labelled with probabilities."""
    rows, cols = _SHAPE
    for r in range(rows):
        for c in range(cols):
            obstacle = (r, c) == DIAGRAM_OBSTACLE
            face = style.CELL_COLORS[1] if obstacle else style.CELL_COLORS[0]
            ax.add_patch(Rectangle((c, r), 1, 1, facecolor=face, edgecolor="0.6", lw=0.8,
                                   hatch="//" if obstacle else None))  # fmt: skip
    cx, cy = _CENTRE[1] + 0.5, _CENTRE[0] + 0.5
    ax.text(cx, cy, "rover\naims E", ha="center", va="center", fontsize=style.MIN_FONT)
    offsets = {"E": (1, 0), "W": (-1, 0), "N": (0, 1), "S": (0, -1)}
    for d, p in t.probabilities.items():
        if p <= 0:
            continue
        dx, dy = offsets[d]
        blocked = d == "N" and t.after == "stays"
        reach = 0.5 if blocked else 0.8  # into the neighbour cell, or to the wall
        color = style.COLORS[5] if d == DIAGRAM_ACTION else style.COLORS[6]
        ax.add_patch(FancyArrowPatch((cx + 0.3 * dx, cy + 0.3 * dy), (cx + reach * dx, cy + reach * dy),
                                     arrowstyle="-[" if blocked else "-|>", mutation_scale=10, lw=0.8 + 2.2 * p,
                                     color=color))  # fmt: skip
        # labels beside the arrows: above a horizontal one, in the neighbour cell of a vertical one
        lx, ly = (cx + 1.0 * dx, cy + 0.2) if dx else (cx, cy + (1.05 if dy > 0 else 1.0) * dy)
        ax.text(lx, ly, f"{p:.3g}", ha="center", va="center", fontsize=style.MIN_FONT,
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none"})  # fmt: skip
    ox, oy = DIAGRAM_OBSTACLE[1] + 0.5, DIAGRAM_OBSTACLE[0] + 0.82
    ax.text(ox, oy, "obstacle", ha="center", va="center", fontsize=style.MIN_FONT, color="white")
    ax.set_title(name, fontsize=9)
    ax.text(1.5, -0.12, t.effect(), ha="center", va="top", fontsize=style.MIN_FONT)
    away = "no slip" if t.slip_away == 0 else f"slip {t.slip_away:.3g}"
    ax.text(1.5, -0.5, f"away from obstacles: {away}", ha="center", va="top", fontsize=style.MIN_FONT)
    ax.set_xlim(0, cols)
    ax.set_ylim(-0.9, rows)
    ax.set_aspect("equal")
    ax.axis("off")


def fig_model_diagrams(variants: dict | None = None, *, ncols: int = 3):
    """Each candidate model's transitions from a cell next to an obstacle, one small panel each.

    The rover aims East; the obstacle is its North neighbour. Arrows show where the move goes,
    their width and label its probability (blue: the aimed move; vermillion: slips). Below each
    panel: what entering the obstacle does (:meth:`CellTransitions.effect`) and the slip of a cell
    with no obstacle next to it.

    Parameters
    ----------
    variants : dict, optional
        Name -> :class:`~ssprisk.rover.RoverGrid` options (default
        :data:`ssprisk.paper.variants.MODEL_VARIANTS`, the nine models of notebook 07).
    ncols : int
        Panels per row.

    Returns
    -------
    matplotlib.figure.Figure
    """
    variants = MODEL_VARIANTS if variants is None else variants
    n = len(variants)
    nrows = -(-n // ncols)
    with style.figure_style():
        fig = plt.figure(figsize=(2.45 * ncols, 2.75 * nrows))
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax, (name, opts) in zip(axes.flat, variants.items(), strict=False):
            _panel(ax, name, cell_transitions(opts))
        for ax in axes.flat[n:]:
            fig.delaxes(ax)
        fig.suptitle("Transition probabilities next to an obstacle, per candidate model (aiming East)")
        fig.tight_layout()
    return fig
