"""Policy maps: a policy drawn on its grid, the cells where it differs from a reference policy
(the risk-neutral one) framed, and its most likely path from the start.

* **Cells** take :data:`ssprisk.paper.style.CELL_COLORS` (free, obstacle, uncertain obstacle,
  start, goal), which differ in lightness; obstacles are hatched (:data:`HATCH`) and the goal
  dotted (:data:`GOAL_HATCH`) too, so obstacle and uncertain obstacle, start and goal stay apart
  in greyscale.
* **Arrows** show the policy's action at every non-goal cell (white on the dark obstacles).
* **Differs from E**: :func:`differing_cells` are the non-goal cells whose action differs from the
  reference's; each is framed by :data:`FRAME` (a vermillion frame on a white halo, visible on
  every cell colour and in greyscale). The frames carry the gid ``"differs"``.
* **The most likely path** (:func:`most_likely_path`): from the start, the most likely successor
  under the policy, until the goal, a repeated state or a step cap; drawn as one line with the
  gid ``"path"`` through the cells' centres.

:func:`plot_policy` draws a :class:`~ssprisk.rover.RoverGrid`, :func:`render_policy` any
grid-shaped SSP (a text grid too); :func:`fig_policies` and :func:`fig_static_policies` are the
paper's maps. They draw inside :func:`ssprisk.paper.style.figure_style`.
"""

from __future__ import annotations

import matplotlib.patheffects as pe
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from ssprisk.api import solve
from ssprisk.paper import style
from ssprisk.paper.reproduction import PAPER_RISKS
from ssprisk.paper.static_compare import EVAR_TOL
from ssprisk.rover.grid import RoverGrid, paper_grid
from ssprisk.static import StaticPolicy, solve_static

__all__ = [
    "CELL_TYPES",
    "FRAME",
    "PATH",
    "cell_legend_handles",
    "map_legend_handles",
    "most_likely_path",
    "differing_cells",
    "plot_policy",
    "render_policy",
    "fig_policies",
    "fig_static_policies",
]

#: Names of the rover's cell types, in the order of :meth:`ssprisk.rover.RoverGrid.as_array`.
CELL_TYPES = ("free", "obstacle", "uncertain obstacle", "start", "goal")
#: The hatch of obstacle cells (light lines on the dark obstacle colour) and of the goal (dots),
#: which keep them apart from the uncertain obstacle and the start in greyscale.
HATCH = "///"
GOAL_HATCH = ".."
_HATCH_COLOR = "#a0a0a0"
#: How a cell that differs from the reference is framed: a vermillion frame on a white halo.
FRAME = {"edgecolor": style.COLORS[6], "linewidth": 2.0, "halo": 3.6}
#: How the most likely path is drawn: a blue line on a white halo, under the arrows.
PATH = {"color": style.COLORS[5], "linewidth": 2.4, "halo": 4.2, "alpha": 0.85}
_ARROW_DARK, _ARROW_LIGHT = "#222222", "#ffffff"
_DXY = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)])  # the rover's actions E, W, N, S as (dx, dy)


def _cell_patch(color: str, label: str, hatch: str = "") -> Patch:
    return Patch(facecolor=color, label=label, hatch=hatch, edgecolor=_HATCH_COLOR if hatch else "#999999")


def cell_legend_handles() -> list[Patch]:
    """Legend patches for the rover's cell types (the colours and the hatches of :func:`plot_policy`)."""
    hatches = {"obstacle": HATCH, "goal": GOAL_HATCH}
    return [_cell_patch(c, n, hatches.get(n, "")) for c, n in zip(style.CELL_COLORS, CELL_TYPES, strict=True)]


def map_legend_handles(*, differs: bool = True, path: bool = True, reference: str = "E") -> list:
    """The cell types, then the frame of a cell that differs from ``reference`` and the path's line."""
    handles = cell_legend_handles()
    if differs:
        handles.append(Patch(facecolor="none", edgecolor=FRAME["edgecolor"], lw=FRAME["linewidth"],
                             label=f"action differs from {reference}"))  # fmt: skip
    if path:
        handles.append(Line2D([], [], color=PATH["color"], lw=PATH["linewidth"], label="most likely path"))
    return handles


def most_likely_path(ssp, policy, *, paid: int = 0, max_steps: int | None = None) -> np.ndarray:
    """The most likely path of ``policy`` from the start.

    From :attr:`ssprisk.SSP.start`, step to the most likely successor of the policy's action
    (the probabilities of a successor listed twice add up; a tie goes to the smaller state), until
    a goal, a state already on the path (not repeated) or ``max_steps`` steps (default: the
    number of states, which no path without repetition exceeds).

    Parameters
    ----------
    ssp : SSP
    policy : array_like of int, shape (n_states,), or StaticPolicy
        A budget-dependent :class:`~ssprisk.StaticPolicy` acts on the grid units of cost paid so
        far (:meth:`~ssprisk.StaticPolicy.actions_at`), starting from ``paid``.
    paid : int, optional
        Grid units already paid at the start (a budget-dependent policy only).
    max_steps : int, optional

    Returns
    -------
    ndarray of int, shape (n_visited,)
        The states, the start first; every next state is the most likely successor of the one
        before under the policy.
    """
    budget = isinstance(policy, StaticPolicy) and not policy.is_stationary
    pol = None if budget else ssp.check_policy(np.asarray(policy))
    cap = ssp.n_states if max_steps is None else int(max_steps)
    s, units, path = int(ssp.start), int(paid), [int(ssp.start)]
    seen = {s}
    while not ssp.is_goal[s] and len(path) <= cap:
        a = int(policy.actions_at(units)[s] if budget else pol[s])
        succ, prob = ssp.succ[s, a], ssp.prob[s, a]
        states, inverse = np.unique(succ, return_inverse=True)
        nxt = int(states[np.argmax(np.bincount(inverse, weights=prob))])  # first maximum: the smaller state
        if nxt in seen:
            break
        if budget:
            units += int(policy.units(ssp.cost[s, a]))
        path.append(nxt)
        seen.add(nxt)
        s = nxt
    return np.asarray(path, dtype=np.int64)


def differing_cells(policy, reference, is_goal) -> np.ndarray:
    """The non-goal states whose action in ``policy`` differs from ``reference`` (sorted), over the
    first ``len(is_goal)`` states."""
    n = len(is_goal)
    pol, ref = np.asarray(policy)[:n], np.asarray(reference)[:n]
    return np.flatnonzero((pol != ref) & ~np.asarray(is_goal, bool))


def _frame_cells(ax, cols, rows) -> None:
    halo = [pe.Stroke(linewidth=FRAME["halo"], foreground="white"), pe.Normal()]
    for c, r in zip(cols, rows, strict=True):
        ax.add_patch(Rectangle((c - 0.42, r - 0.42), 0.84, 0.84, fill=False, edgecolor=FRAME["edgecolor"],
                               lw=FRAME["linewidth"], zorder=4, gid="differs", path_effects=halo))  # fmt: skip


def _hatch_cells(ax, cols, rows, hatch: str = HATCH) -> None:
    for c, r in zip(cols, rows, strict=True):
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, hatch=hatch, edgecolor=_HATCH_COLOR, lw=0,
                               zorder=1, gid="hatch"))  # fmt: skip


def _draw_path(ax, cols, rows) -> None:
    halo = [pe.Stroke(linewidth=PATH["halo"], foreground="white"), pe.Normal()]
    ax.plot(cols, rows, color=PATH["color"], lw=PATH["linewidth"], alpha=PATH["alpha"], solid_capstyle="round",
            solid_joinstyle="round", zorder=2, gid="path", path_effects=halo)  # fmt: skip


def _grid_lines(ax, rows: int, cols: int) -> None:
    ax.set_xticks(np.arange(-0.5, cols, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, rows, 1), minor=True)
    ax.grid(which="minor", color="#cccccc", lw=0.5)
    ax.tick_params(which="both", bottom=False, left=False, labelbottom=False, labelleft=False)


def plot_policy(
    grid: RoverGrid,
    policy=None,
    *,
    ax=None,
    title: str | None = None,
    legend: bool = True,
    reference=None,
    path=True,
    reference_name: str = "E",
):
    """Draw the rover grid, the policy's arrows, the cells that differ from ``reference`` and the
    most likely path.

    Parameters
    ----------
    grid : RoverGrid
    policy : array_like of int, shape (n_states,), optional
        One arrow per non-goal cell. States beyond the grid's cells (a crash state) are not drawn.
    ax : matplotlib Axes, optional
    title : str, optional
    legend : bool
        A legend of the cell types (and of the frame and the path, when drawn) to the right of the map
        (:func:`fig_policies` draws one for all panels instead).
    reference : array_like of int, shape (n_states,), optional
        Frame the cells where ``policy`` differs from it (:func:`differing_cells`).
    path : bool or array_like of int
        True: draw :func:`most_likely_path` of ``policy``; an array: draw these states; False: none.
    reference_name : str
        The reference's name in the legend.

    Returns
    -------
    matplotlib Axes
    """
    with style.figure_style():
        own = ax is None
        ax = _plot_policy(grid, policy, ax, legend, reference, path, reference_name)
        if title:
            ax.set_title(title)
        if own:  # the legend right of the map stays inside the figure
            ax.figure.tight_layout()
        style.finish(ax.figure)
    return ax


def _plot_policy(grid, policy, ax, legend, reference, path, reference_name):
    if ax is None:
        _, ax = plt.subplots(figsize=(0.4 * grid.N + (2.8 if legend else 0.6), 0.4 * grid.M + 0.8))
    cells = grid.as_array()
    ax.imshow(cells, origin="lower", cmap=ListedColormap(style.CELL_COLORS), vmin=0, vmax=4, interpolation="nearest",
              zorder=0)  # fmt: skip
    kind = cells.ravel()
    r, c = grid.coords(np.arange(grid.n_states))
    _hatch_cells(ax, c[kind == 1], r[kind == 1])
    _hatch_cells(ax, c[kind == 4], r[kind == 4], GOAL_HATCH)
    drawn_path = policy is not None and path is not False
    if policy is not None:
        pol = np.asarray(policy)[: grid.n_states]
        free = ~grid.ssp.is_goal[: grid.n_states]
        d = _DXY[pol[free]]
        colors = np.where(kind[free] == 1, _ARROW_LIGHT, _ARROW_DARK)
        # arrows in data units (0.6 of a cell), so they keep their size on wide maps
        ax.quiver(c[free] - 0.3 * d[:, 0], r[free] - 0.3 * d[:, 1], d[:, 0], d[:, 1], angles="xy",
                  scale_units="xy", scale=1 / 0.6, width=0.12, units="xy", headwidth=3.5, headlength=3.5,
                  headaxislength=3, color=list(colors), zorder=3)  # fmt: skip
        if reference is not None:
            diff = differing_cells(pol, reference, grid.ssp.is_goal[: grid.n_states])
            _frame_cells(ax, c[diff], r[diff])
        if drawn_path:
            states = most_likely_path(grid.ssp, policy) if path is True else np.asarray(path)
            states = states[states < grid.n_states]
            _draw_path(ax, c[states], r[states])
    _grid_lines(ax, grid.M, grid.N)
    if legend:
        handles = map_legend_handles(differs=reference is not None, path=drawn_path, reference=reference_name)
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return ax


def _kinds(ssp, rows: int, cols: int, marks: dict) -> tuple[np.ndarray, dict]:
    kind = np.zeros(rows * cols, dtype=np.int64)  # 0 free, 1.. marks, then start, goal
    letter = {}
    for i, (name, states) in enumerate(marks.items(), start=1):
        idx = np.asarray(states, dtype=np.int64)
        kind[idx[idx < rows * cols]] = i
        letter[i] = name[:1].upper()
    kind[ssp.start] = len(marks) + 1
    kind[np.flatnonzero(ssp.is_goal[: rows * cols])] = len(marks) + 2
    return kind, letter


def _text_grid(kind, letter, pol, arrows, rows: int, cols: int, origin: str, start_k: int, goal_k: int) -> str:
    lines = []
    for r in range(rows) if origin == "upper" else range(rows - 1, -1, -1):
        cells = []
        for c in range(cols):
            k = kind[r * cols + c]
            sym = "G" if k == goal_k else letter.get(k, arrows[pol[r * cols + c]])
            cells.append(f"[{sym}]" if k == start_k else f" {sym} ")
        lines.append("".join(cells))
    return "\n".join(lines)


#: Colours of :func:`render_policy`'s marks, in order: the obstacle's (hatched), the uncertain
#: obstacle's, then the palette's vermillion, reddish purple and orange.
MARK_COLORS = (style.CELL_COLORS[1], style.CELL_COLORS[2], style.COLORS[6], style.COLORS[7], style.COLORS[1])


def render_policy(
    ssp, policy, shape, *, arrows=None, origin: str = "upper", marks=None, ax=None, title: str | None = None,
    reference=None, path: bool = False,
):  # fmt: skip
    """A policy on any grid-shaped model: a text grid and a matplotlib figure with a legend.

    State ``s < rows * cols`` is cell ``divmod(s, cols)``; further states (a terminal goal added
    by :meth:`ssprisk.SSP.from_transitions`) are not drawn.

    Parameters
    ----------
    ssp : SSP
    policy : array_like of int, shape (n_states,)
    shape : (int, int)
        ``(rows, cols)``.
    arrows : sequence of str, optional
        One symbol per action (FrozenLake: ``"←↓→↑"``; CliffWalking: ``"↑→↓←"``; the rover:
        ``"→←↑↓"``). Default: the action labels' first letters, or the action numbers.
    origin : {"upper", "lower"}
        Where row 0 is drawn (gymnasium: upper; the rover: lower).
    marks : dict of str to sequence of int, optional
        Named sets of special cells (holes, a cliff, obstacles), drawn in their own colour
        (:data:`MARK_COLORS`; the first one hatched) and with the name's first letter in the text.
    ax : matplotlib Axes, optional
    title : str, optional
    reference : array_like of int, shape (n_states,), optional
        Frame the cells where ``policy`` differs from it (the risk-neutral policy, say).
    path : bool
        Draw :func:`most_likely_path` (within the grid's cells).

    Returns
    -------
    text : str
        Rows top first: ``G`` the goal, the marks' first letters, the policy's symbol
        elsewhere; the start cell shows its symbol in brackets, ``[→]``.
    ax : matplotlib Axes
        The map: free cells white, marks coloured, the start green, the goal gold; a legend
        names every colour (and the frame and the path, when drawn).
    """
    rows, cols = (int(x) for x in shape)
    if rows * cols > ssp.n_states:
        raise ValueError(f"shape {shape} has {rows * cols} cells but the SSP only {ssp.n_states} states")
    if origin not in ("upper", "lower"):
        raise ValueError(f"origin must be 'upper' or 'lower', got {origin!r}")
    pol = ssp.check_policy(policy)
    if arrows is None:
        labels = ssp.action_labels or tuple(range(ssp.n_actions))
        arrows = [str(a)[:1] for a in labels]
    if len(arrows) < ssp.n_actions:
        raise ValueError(f"arrows has {len(arrows)} symbols for {ssp.n_actions} actions")
    marks = dict(marks or {})
    kind, letter = _kinds(ssp, rows, cols, marks)
    start_k, goal_k = len(marks) + 1, len(marks) + 2
    text = _text_grid(kind, letter, pol, arrows, rows, cols, origin, start_k, goal_k)
    with style.figure_style():
        own = ax is None
        if own:
            _, ax = plt.subplots(figsize=(0.4 * cols + 2.8, 0.4 * rows + 0.8))
        mark_colors = [MARK_COLORS[i % len(MARK_COLORS)] for i in range(len(marks))]
        colors = [style.CELL_COLORS[0], *mark_colors, style.CELL_COLORS[3], style.CELL_COLORS[4]]
        ax.imshow(kind.reshape(rows, cols), origin=origin, cmap=ListedColormap(colors), vmin=0, vmax=goal_k,
                  interpolation="nearest", zorder=0)  # fmt: skip
        c, r = np.arange(rows * cols) % cols, np.arange(rows * cols) // cols
        if marks:
            _hatch_cells(ax, c[kind == 1], r[kind == 1])
        _hatch_cells(ax, c[kind == goal_k], r[kind == goal_k], GOAL_HATCH)
        for s in np.flatnonzero((kind == 0) | (kind == start_k)):
            ax.text(c[s], r[s], arrows[pol[s]], ha="center", va="center", fontsize=style.RC["font.size"], zorder=3)
        if reference is not None:
            diff = differing_cells(pol, reference, ssp.is_goal[: rows * cols])
            _frame_cells(ax, c[diff], r[diff])
        if path:
            states = most_likely_path(ssp, pol)
            states = states[states < rows * cols]
            _draw_path(ax, c[states], r[states])
        _grid_lines(ax, rows, cols)
        names = ["free", *marks, "start", "goal"]
        hatches = {1: HATCH, goal_k: GOAL_HATCH}
        handles = [
            _cell_patch(col, n, hatches.get(i, "")) for i, (col, n) in enumerate(zip(colors, names, strict=True))
        ]
        if reference is not None:
            handles.append(map_legend_handles(path=False)[-1])
        if path:
            handles.append(map_legend_handles(differs=False)[-1])
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        if title:
            ax.set_title(title)
        if own:  # the legend right of the map stays inside the figure
            ax.figure.tight_layout()
        style.finish(ax.figure)
    return text, ax


#: Font size of a map panel's title (three short lines).
TITLE_FONT = 9


def _title(name: str, sol, value: float, n_diff: int | None, note: str = "") -> str:
    """``name [status]`` / ``J*(s0) = value[, note]`` / how many cells differ from E."""
    status = "" if sol.status == "optimal" else f" [{sol.status}]"
    if n_diff is None:
        third = "the reference of the frames"
    else:
        third = f"{n_diff} cell{'s' if n_diff != 1 else ''} differ{'s' if n_diff == 1 else ''} from E"
    return f"{name}{status}\nJ*(s0) = {value:.4g}{note}\n{third}"


def _cell_inches(M: int, N: int, wide: bool) -> float:
    # about a third of an inch per cell, and panels at least 2.3 inches wide for their titles
    return max(0.32 if wide else 0.3, 2.3 / N)


@style.styled
def fig_policies(M: int = 10, N: int = 10, *, risks=None, slip: float = 0.1):
    """The rover map of Table 1 with the optimal policy of each risk measure, and a legend.

    Every risk-averse panel frames the cells whose action differs from the risk-neutral (E)
    policy; every panel draws its policy's most likely path from the start. Square maps sit in
    one row with the legend below; wide maps (N >= 1.5 M, such as 10x20) in two columns, the
    legend in the last panel, so that each cell is about a third of an inch and its arrow
    legible. A title names a status other than ``optimal``.
    """
    risks = PAPER_RISKS if risks is None else risks
    grid = paper_grid(M, N, slip=slip)
    goal = grid.ssp.is_goal[: grid.n_states]
    reference = solve(grid.ssp, "e", on_failure="return").policy
    wide = N >= 1.5 * M
    ncols = 2 if wide else len(risks)
    nrows = -(-len(risks) // ncols)
    cell = _cell_inches(M, N, wide)
    extra = 0.6 if nrows * ncols == len(risks) else 0.0  # room for a legend below the panels
    size = (ncols * (cell * N + 0.3), nrows * (cell * M + 0.75) + 0.4 + extra)
    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    flat = axes.ravel()
    for ax, risk in zip(flat, risks, strict=False):
        sol = solve(grid.ssp, risk, on_failure="return")
        ref = None if risk.name == "E" else reference
        n_diff = None if ref is None else differing_cells(sol.policy, ref, goal).size
        plot_policy(grid, sol.policy, ax=ax, legend=False, reference=ref)
        ax.set_title(_title(risk.name, sol, sol.value_at(), n_diff), fontsize=TITLE_FONT)
    for ax in flat[len(risks) :]:
        ax.axis("off")
    fig.suptitle(f"{M}x{N} rover grid, slip {slip:g} (uniform wind model): the optimal policies")
    top = 1 - 0.3 / fig.get_figheight()  # room for the suptitle
    if len(flat) > len(risks):  # a free panel holds the legend
        flat[-1].legend(handles=map_legend_handles(), loc="center", frameon=False, title="legend")
        fig.tight_layout(rect=(0, 0, 1, top))
    else:
        fig.legend(handles=map_legend_handles(), loc="lower center", ncol=4, frameon=False)
        fig.tight_layout(rect=(0, 0.6 / fig.get_figheight(), 1, top))
    return fig


def _most_changed_paid(policy, goal) -> tuple[int, int]:
    """``(units, n)``: the grid units paid (more than 0, the least such) after which the
    budget-dependent ``policy`` acts differently from its full-budget actions at the most
    cells, and how many (``(0, 0)`` for a stationary policy)."""
    full = policy.actions_at(0)
    paid = range(1, policy.threshold + 1)
    counts = [differing_cells(policy.actions_at(u), full, goal).size for u in paid]
    if not counts:
        return 0, 0
    k = int(np.argmax(counts))  # the first maximum: the least cost paid
    return paid[k], counts[k]


@style.styled
def fig_static_policies(M: int = 10, N: int = 10, *, eps: float = 0.3, slip: float = 0.1):
    """Table 1's map with the optimal policies of E, nested CVaR, static CVaR and static EVaR.

    Static CVaR's policy depends on the cost paid so far: it is drawn twice, with nothing paid
    (the full budget :math:`b^*`, with its most likely path, along which the action at each
    step is the one for the cost paid by then), and after the cost paid (a part of :math:`b^*`)
    after which its actions differ from the full-budget ones at the most cells (its actions
    there, no path). Static EVaR's
    policy is stationary. Every panel but E's frames the cells that differ from E; the sixth
    panel holds the legend.
    """
    grid = paper_grid(M, N, slip=slip)
    e = solve(grid.ssp, "e", on_failure="return")
    nested = solve(grid.ssp, f"cvar:{eps}", on_failure="return")
    scvar = solve_static(grid.ssp, f"cvar:{eps}", on_failure="return")
    sevar = solve_static(grid.ssp, f"evar:{eps}", tol=EVAR_TOL, on_failure="return")
    goal = grid.ssp.is_goal[: grid.n_states]
    units, changed = _most_changed_paid(scvar.policy, goal)
    b_star, paid = scvar.var_threshold, units / scvar.policy.scale
    full, spent = scvar.policy.actions_at(0), scvar.policy.actions_at(units)
    panels = [  # (actions, path, reference, title)
        (e.policy, True, None, ("E", e, e.value_at(), "")),
        (nested.policy, True, e.policy, (f"nested CVaR_{eps:g}", nested, nested.value_at(), "")),
        (full, most_likely_path(grid.ssp, scvar.policy), e.policy,
         (f"static CVaR_{eps:g}, full budget", scvar, scvar.value, f", b* = {b_star:g}")),
        (spent, False, e.policy,
         (f"static CVaR_{eps:g}, {paid:g} of b* paid", scvar, scvar.value, f", {changed} cells changed from b*")),
        (sevar.policy.fallback, True, e.policy, (f"static EVaR_{eps:g}", sevar, sevar.value, "")),
    ]  # fmt: skip
    cell = _cell_inches(M, N, False)
    fig, axes = plt.subplots(2, 3, figsize=(3 * (cell * N + 0.4), 2 * (cell * M + 1.1) + 0.5), squeeze=False)
    flat = axes.ravel()
    for ax, (pol, path, ref, (name, sol, value, note)) in zip(flat, panels, strict=False):
        n_diff = None if ref is None else differing_cells(pol, ref, goal).size
        plot_policy(grid, pol, ax=ax, legend=False, reference=ref, path=path)
        ax.set_title(_title(name, sol, value, n_diff, note), fontsize=TITLE_FONT)
    flat[-1].axis("off")
    flat[-1].legend(handles=map_legend_handles(), loc="center", frameon=False, title="legend")
    fig.suptitle(f"{M}x{N} rover grid, slip {slip:g}: nested and static optimal policies")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / fig.get_figheight()))
    return fig
