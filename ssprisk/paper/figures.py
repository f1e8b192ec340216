"""Paper-style figures, one function each; :func:`main` writes them all.

Every figure follows :mod:`ssprisk.paper.style` (:func:`~ssprisk.paper.style.styled`): the
Okabe-Ito palette, each series told apart by its marker and line style too (greyscale-safe),
fonts of at least 8 pt at the saved size, units on every axis, hollow markers for values whose
status is not ``optimal``. ε is the tail mass everywhere (ε = 1 is the expectation). The
policy maps live in :mod:`ssprisk.paper.maps` and are re-exported here.

The notebooks call the same functions. The entry points (the CLI, ``python -m
ssprisk.paper.figures``) select the Agg backend; importing this module chooses none. Files are
written with deterministic metadata (no creation date, no software stamp), and every random
choice is a seed argument. Run ``ssprisk figures --out DIR`` or ``python -m ssprisk.paper.figures DIR``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from ssprisk.api import solve
from ssprisk.model.examples import one_state_example
from ssprisk.paper import style
from ssprisk.paper.maps import (
    CELL_TYPES,
    cell_legend_handles,
    differing_cells,
    fig_policies,
    fig_static_policies,
    most_likely_path,
    plot_policy,
    render_policy,
)
from ssprisk.paper.reproduction import QUICK_SLIPS, SLIPS, sensitivity, table1
from ssprisk.paper.safety import safety_panel
from ssprisk.paper.static_compare import TABLE1_MODEL, static_panel
from ssprisk.paper.variants import model_panel, stored_study
from ssprisk.risk import CVaR, EVaR, Expectation, MeanSemideviation
from ssprisk.rover.grid import paper_grid
from ssprisk.runtime.outputs import atomic_path
from ssprisk.solvers.bounds import robust_certificate
from ssprisk.wellposed.certificate import proposition2_bound

__all__ = [
    "render_policy",
    "plot_policy",
    "most_likely_path",
    "differing_cells",
    "fig_policies",
    "fig_static_policies",
    "fig_worst_case",
    "fig_convergence",
    "fig_bounds",
    "fig_failure_vs_value",
    "fig_sensitivity",
    "fig_model_panel",
    "fig_static_vs_nested",
    "fig_safety_frontier",
    "fig_headroom",
    "cell_legend_handles",
    "CELL_TYPES",
    "save",
    "main",
    "FIGURE_NAMES",
]

FIGURE_NAMES = (
    "worst_case",
    "policies_10x10",
    "policies_10x20",
    "vi_convergence",
    "bounds",
    "failure_vs_value",
    "slip_sensitivity",
    "model_panel",
    "headroom",
    "static_vs_nested",
    "safety_frontier",
)
#: Bar hatches of the series of a bar chart (greyscale: told apart without colour).
HATCHES = ("", "///", "...", "xxx", "\\\\\\", "ooo", "+++", "---")
#: The label of a risk value's axis: J*(s0) is a risk of the total cost, in the cost's units.
J_LABEL = "J*(s0) (cost units, log scale)"
_GREY = "#777777"


def save(fig, out: Path | str, name: str) -> list[Path]:
    """Write ``fig`` as ``name.png`` and ``name.pdf`` into ``out`` with deterministic metadata.

    Each file is written atomically (:func:`ssprisk.runtime.outputs.atomic_path`): an interrupted save
    leaves the previous file under that name intact and no partial file.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.png", out / f"{name}.pdf"]
    try:
        with atomic_path(paths[0]) as tmp:
            fig.savefig(tmp, dpi=120, metadata={"Software": None})
        with atomic_path(paths[1]) as tmp:
            fig.savefig(tmp, metadata={"Creator": None, "Producer": None, "CreationDate": None})
    finally:
        plt.close(fig)
    return paths


def _certified(frame) -> np.ndarray:
    """Rows whose value is certified: status ``optimal`` (and a finite value)."""
    return (frame.status == "optimal").to_numpy() & np.isfinite(frame.J.to_numpy(dtype=float))


@style.styled
def fig_worst_case(v=(0.0, 1.0, 2.0, 4.0, 8.0), p=(0.3, 0.3, 0.2, 0.15, 0.05), *, eps=(1.0, 0.7, 0.3, 0.1),
                   kappa=(0.0, 0.25, 0.5, 1.0)):  # fmt: skip
    """The dual representation: the worst-case distributions of CVaR, EVaR and MSD against p.

    One bar per outcome and level (tail mass ε for CVaR and EVaR, ε = 1 the nominal p itself, the
    expectation; κ for the mean-semideviation MSD_κ, κ = 0 the expectation), each series with its
    colour and its hatch.
    """
    v, p = np.asarray(v, float), np.asarray(p, float)
    panels = ((CVaR, "ε", eps), (EVaR, "ε", eps), (MeanSemideviation, "κ", kappa))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    x = np.arange(v.size)
    for ax, (cls, symbol, levels) in zip(axes, panels, strict=True):
        width = 0.8 / (len(levels) + 1)
        ax.bar(x - 0.4 + width / 2, p, width, color="#bbbbbb", edgecolor="#333333", lw=0.6, label="p (nominal)")
        for i, level in enumerate(levels):
            r = cls(level)
            q = r.worst_case(v, p)
            label = f"{symbol} = {level:g}: ρ = {r.value(v, p):.3f}"
            ax.bar(x - 0.4 + width * (i + 1.5), q, width, color=style.series(i + 1)["color"], edgecolor="#333333",
                   lw=0.6, hatch=HATCHES[(i + 1) % len(HATCHES)], label=label)  # fmt: skip
        ax.set_xticks(x, [f"{c:g}" for c in v])
        ax.set_xlabel("cost outcome v (cost units)")
        name = "MSD_κ" if cls is MeanSemideviation else cls.__name__
        ax.set_title(f"{name}: worst-case q in the risk envelope")
        ax.legend()
    axes[0].set_ylabel("probability")
    fig.tight_layout()
    return fig


def _residuals(sol) -> tuple[np.ndarray, np.ndarray]:
    """The iterations and residuals of ``sol``: one per iteration (1..n), or one more for the start (0..n),
    as Newton records it. An exact zero has no logarithm: it is drawn at :data:`RESIDUAL_FLOOR`."""
    res = np.maximum(np.asarray(sol.residuals, dtype=float), RESIDUAL_FLOOR)
    first = 0 if res.size == sol.n_iter + 1 else 1
    return np.arange(first, first + res.size), res


#: Where a residual of exactly 0 is drawn on the log axis of :func:`fig_convergence`.
RESIDUAL_FLOOR = 1e-17


@style.styled
def fig_convergence(*, M: int = 10, N: int = 10, risks=None, seed: int = 0):
    """VI from three starting points, PI and Newton on Table 1's M x N rover grid (log axes).

    The runs are notebook 03's table (:func:`ssprisk.paper.reproduction.iteration_counts`):
    ``solve(grid.ssp, risk, method=m)`` with the default settings (``tol=1e-8``), so each
    legend's iteration counts are the table's; VI also runs from ``J0 = 100`` and from a
    random start (``seed``). The iteration axis is logarithmic beyond 1 (``symlog``: Newton's
    residual at its start is iteration 0; PI and Newton take a handful, VI hundreds); a
    residual of exactly 0 is drawn at :data:`RESIDUAL_FLOOR`. Where Newton takes PI's steps
    (E is linear) their lines coincide; the markers tell them apart.
    """
    risks = (Expectation(), CVaR(0.3), EVaR(0.7)) if risks is None else risks
    ssp = paper_grid(M, N).ssp
    rng = np.random.default_rng(seed)
    starts = (("VI, J0 = 0", None), ("VI, J0 = 100", np.full(ssp.n_states, 100.0)),
              ("VI, J0 random", rng.uniform(0, 50, ssp.n_states)))  # fmt: skip
    fig, axes = plt.subplots(1, len(risks), figsize=(3.9 * len(risks), 4.6), sharey=True, squeeze=False)
    for ax, risk in zip(axes[0], risks, strict=True):
        runs = [(label, solve(ssp, risk, method="vi", J0=J0)) for label, J0 in starts]
        runs += [(name, solve(ssp, risk, method=m)) for name, m in (("PI", "pi"), ("Newton", "newton"))]
        for i, (label, sol) in enumerate(runs):
            it, res = _residuals(sol)
            ax.plot(it, res, **style.series(i), markevery=0.08 if res.size > 20 else 1,
                    label=f"{label}: {sol.n_iter} iterations")  # fmt: skip
        ax.set_xscale("symlog", linthresh=1.0, linscale=0.4)
        ax.set_yscale("log")
        ax.set_title(f"{risk.name}: J*(s0) = {runs[-1][1].value_at():.6g}")
        ax.set_xlabel("iteration (log scale beyond 1)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1, frameon=False)
    axes[0, 0].set_ylabel("relative Bellman residual ‖DJ − J‖∞ / ‖J‖∞")
    fig.suptitle(f"{M}x{N} rover grid (Table 1's map, slip 0.1): residual of every iteration")
    fig.tight_layout()
    return fig


@style.styled
def fig_bounds(*, p_loop: float = 0.5):
    """Proposition 2's bound and the robust bound against the exact CVaR and EVaR values (one-state SSP).

    On this SSP the robust bound is tight (it equals J*), so the exact values are lines and
    the bounds open markers on them; Proposition 2's constant bound lies below both.
    """
    ssp = one_state_example(p_loop=p_loop)
    nominal = proposition2_bound(ssp).bound
    eps = np.linspace(p_loop + 0.02, 1.0, 60)
    fig, ax = plt.subplots(figsize=(6.0, 3.9))
    for cls, color, ls, marker in ((CVaR, style.COLORS[5], "-", "o"), (EVaR, style.COLORS[6], "--", "s")):
        exact = [solve(ssp, cls(e)).value_at() for e in eps]
        robust = [robust_certificate(ssp, cls(e), method="tau").bound for e in eps]
        ax.semilogy(eps, exact, color=color, ls=ls, lw=1.6, label=f"{cls.__name__}: exact J*")
        ax.semilogy(eps[::4], robust[::4], marker, mfc="none", mec=color, ms=5,
                    label=f"{cls.__name__}: robust bound (= J* here)")  # fmt: skip
    ax.axhline(nominal, color="k", ls=":", lw=1.4, label=f"Proposition 2 bound ({nominal:g})")
    ax.axvspan(0.45, p_loop, color="#dddddd", lw=0)
    ax.axvline(p_loop, color=_GREY, lw=1.0, ls="-.")
    ax.text(0.475, nominal * 4, f"J* = +∞ for ε ≤ {p_loop:g}", color="#333333", fontsize=style.MIN_FONT,
            rotation=90, ha="center", va="bottom")  # fmt: skip
    ax.set_xlim(0.45, 1.01)
    ax.set_xlabel("tail mass ε")
    ax.set_ylabel("J*(s0) (steps, log scale)")
    ax.set_title(f"One-state SSP: self-loop {p_loop:g}, cost 1 per step")
    ax.legend(loc="upper right")
    fig.tight_layout()
    return fig


@style.styled
def fig_failure_vs_value(table):
    """The failure probability against J*(s0) per grid, ours next to the paper's.

    One marker shape per risk measure (named in the legend, so no label can overlap):
    filled for ours (``fr_exact``, the exact failure probability averaged over the sampled
    maps), hollow for the paper's (Monte Carlo), and a dotted line from the paper's point to
    ours for the same measure.
    """
    grids = list(dict.fromkeys(table.grid))
    risks = list(dict.fromkeys(table.risk))
    look = {r: style.series(i) for i, r in enumerate(risks)}
    fig, axes = plt.subplots(1, len(grids), figsize=(3.6 * len(grids) + 2.0, 3.5), sharey=True, squeeze=False)
    for ax, grid in zip(axes[0], grids, strict=True):
        for r in table[table.grid == grid].itertuples():
            m, color = look[r.risk]["marker"], look[r.risk]["color"]
            ax.plot([r.J_paper, r.J], [r.fr_paper, r.fr_exact], ":", color=color, lw=0.8)
            ax.scatter(r.J, r.fr_exact, marker=m, color=color, s=40, zorder=3)
            ax.scatter(r.J_paper, r.fr_paper, marker=m, facecolors="none", edgecolors=color, s=40, zorder=3)
        ax.set_xscale("log")
        ax.set_title(f"{grid} grid")
        ax.set_xlabel(J_LABEL)
        ax.set_ylim(-0.05, 1.08)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("failure probability")
    handles = [Line2D([], [], ls="", marker=look[r]["marker"], color=look[r]["color"], label=r) for r in risks]
    handles += [
        Line2D([], [], ls="", marker="o", color=_GREY, label="filled: ours (fr_exact, mean over sampled maps)"),
        Line2D([], [], ls="", marker="o", mfc="none", color=_GREY, label="hollow: paper"),
    ]
    fig.legend(handles=handles, loc="center right", frameon=False)
    fig.tight_layout(rect=(0, 0, 1 - 2.4 / fig.get_figwidth(), 1))
    return fig


def _sensitivity_series(ax, x, y, ok, look, label) -> None:
    """Certified points joined by the series' line, the others hollow and on their own."""
    y = np.where(np.isfinite(y), y, np.nan)
    ax.plot(x[ok], y[ok], **look, label=label)
    if (~ok).any():
        ax.plot(x[~ok], y[~ok], ls="", marker=look["marker"], color=_GREY, zorder=4, **style.UNCERTIFIED)


@style.styled
def fig_sensitivity(sens):
    """J*(s0) and the failure probability ``fr_exact`` as functions of the slip probability, per measure.

    ``sens`` is :func:`ssprisk.paper.reproduction.sensitivity`'s frame. A value whose status is
    not ``optimal`` (or infinite) carries no certified digit: it is drawn hollow
    (:data:`ssprisk.paper.style.UNCERTIFIED`) and not joined by the line, and so is the failure
    probability of its policy. The paper's values (its slip is unknown) stand in their own
    column, right of the slips.
    """
    grids = list(dict.fromkeys(sens.grid))
    fig, axes = plt.subplots(2, len(grids), figsize=(3.7 * len(grids), 5.8), sharex=True, squeeze=False)
    slips = np.sort(sens.slip.unique())
    x_paper = slips[-1] + 1.5 * (np.diff(slips).min() if slips.size > 1 else 0.05)
    any_uncertified = False
    for j, grid in enumerate(grids):
        g = sens[sens.grid == grid]
        for i, (risk, h) in enumerate(g.groupby("risk", sort=False)):
            h = h.sort_values("slip")
            ok = _certified(h)
            any_uncertified |= bool((~ok).any())
            look = style.series(i)
            _sensitivity_series(axes[0, j], h.slip.to_numpy(), h.J.to_numpy(dtype=float), ok, look, risk)
            _sensitivity_series(axes[1, j], h.slip.to_numpy(), h.fr_exact.to_numpy(dtype=float), ok, look, risk)
            for row, col in ((0, "J_paper"), (1, "fr_paper")):
                axes[row, j].plot([x_paper], [h[col].iloc[0]], ls="", marker=look["marker"], color=look["color"])
        axes[0, j].set_yscale("log")
        axes[0, j].set_title(f"{grid} grid")
        axes[1, j].set_xlabel("slip probability")
        axes[1, j].set_ylim(-0.03, 1.05)
        for row in (0, 1):
            axes[row, j].axvline((slips[-1] + x_paper) / 2, color="#bbbbbb", lw=0.8)
            axes[row, j].set_xticks([*slips, x_paper], [*(f"{s:g}" for s in slips), "paper"])
            axes[row, j].grid(alpha=0.3)
    for j in range(len(grids)):  # the grids' values differ by orders of magnitude: no shared y-axis
        axes[0, j].set_ylabel(J_LABEL)
        axes[1, j].set_ylabel("failure probability (fr_exact)")
    handles = axes[0, 0].get_legend_handles_labels()[0]
    if any_uncertified:
        handles.append(style.uncertified_handle())
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), frameon=False)
    fig.tight_layout(rect=(0, 0.45 / fig.get_figheight(), 1, 1))
    return fig


@style.styled
def fig_model_panel(panel):
    """The failure probability of each measure's optimal policy, one small panel per candidate model.

    ``panel`` is :func:`ssprisk.paper.variants.model_panel`'s frame. Every panel has the same
    axes: the measures as categories (markers only: they are not an ordered scale), the exact
    failure probability on the nominal map on the shared y-axis, one marker and colour per
    grid, and each grid's collision floor as a line in the grid's line style (no policy goes
    below it, so a model whose E point sits on its floor cannot show a falling failure rate).
    Values whose status is not ``optimal`` are hollow.
    """
    grids = list(dict.fromkeys(panel.grid))
    variants = list(dict.fromkeys(panel.variant))
    risks = list(dict.fromkeys(panel.risk))
    ncols = 3
    nrows = -(-len(variants) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.0 * ncols + 0.4, 2.25 * nrows + 1.1), sharex=True,
                             sharey=True, squeeze=False)  # fmt: skip
    x = np.arange(len(risks))
    dodge = (np.arange(len(grids)) - (len(grids) - 1) / 2) * 0.2
    any_uncertified = False
    for ax, v in zip(axes.ravel(), variants, strict=False):
        for i, grid in enumerate(grids):
            g = panel[(panel.grid == grid) & (panel.variant == v)].set_index("risk").loc[risks]
            look = style.series(i)
            ok = _certified(g)
            any_uncertified |= bool((~ok).any())
            ax.axhline(float(g.floor.iloc[0]), color=look["color"], ls=look["linestyle"], lw=0.9, zorder=1)
            ax.plot(x[ok] + dodge[i], g.fr.to_numpy()[ok], ls="", marker=look["marker"], color=look["color"],
                    ms=5, zorder=3)  # fmt: skip
            if (~ok).any():
                ax.plot(x[~ok] + dodge[i], g.fr.to_numpy()[~ok], ls="", marker=look["marker"], ms=5, zorder=3,
                        color=_GREY, **style.UNCERTIFIED)  # fmt: skip
        ax.set_title(v)
        ax.set_ylim(-0.04, 1.04)
        ax.set_xlim(-0.5, len(risks) - 0.5)
        ax.grid(alpha=0.3, axis="y")
    for ax in axes.ravel()[len(variants) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xticks(x, risks, rotation=35, ha="right")
        ax.set_xlabel("risk measure")
    for ax in axes[:, 0]:
        ax.set_ylabel("failure probability")
    handles = []
    for i, g in enumerate(grids):  # one legend column per grid: its points, then its floor
        look = style.series(i)
        handles.append(Line2D([], [], ls="", marker=look["marker"], color=look["color"], label=f"{g}: fr_nominal"))
        handles.append(Line2D([], [], color=look["color"], ls=look["linestyle"], lw=0.9, label=f"{g}: collision floor"))
    if any_uncertified:
        handles.append(style.uncertified_handle())
    fig.suptitle("Exact failure probability on the nominal map (fr_nominal) per candidate model")
    fig.legend(handles=handles, loc="lower center", ncol=len(grids) + int(any_uncertified), frameon=False)
    fig.tight_layout(rect=(0, 0.55 / fig.get_figheight(), 1, 1))
    return fig


@style.styled
def fig_static_vs_nested(static):
    """The failure probability (exact, nominal map) of the nested and the static optimal policies, per grid.

    ``static`` is :func:`ssprisk.paper.static_compare.static_panel`'s frame; Table 1's model is
    drawn (the first model when it is absent). Markers only (the measures are categories, not
    an ordered scale): both objectives share E's point; the dashed line is the map's collision
    floor.
    """
    names = list(dict.fromkeys(static.variant))
    variant = next((v for v in names if "Table 1" in v), names[0])
    rows = static[static.variant == variant]
    grids = list(dict.fromkeys(rows.grid))
    risks = [r for r in dict.fromkeys(rows.risk) if r != "E"]
    fig, axes = plt.subplots(1, len(grids), figsize=(3.6 * len(grids), 3.6), sharey=True, squeeze=False)
    x = np.arange(len(risks) + 1)
    for ax, grid in zip(axes[0], grids, strict=True):
        g = rows[rows.grid == grid]
        fr_e = float(g.fr[g.objective == "E"].iloc[0])
        for k, (obj, dx) in enumerate((("nested", -0.12), ("static", 0.12))):
            h = g[g.objective == obj].set_index("risk").loc[risks]
            look = style.series(k)
            ax.plot(x + np.r_[0.0, np.full(len(risks), dx)], [fr_e, *h.fr], ls="", marker=look["marker"],
                    color=look["color"], ms=5, label=obj)  # fmt: skip
        ax.axhline(float(g.floor.iloc[0]), color=_GREY, ls="--", lw=0.9, label="collision floor")
        ax.set_xticks(x, ["E", *risks], rotation=35, ha="right")
        ax.set_xlabel("risk measure")
        ax.set_title(f"{grid} grid")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].set_ylabel("failure probability (fr_nominal)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.suptitle(f"Nested and static risk of the total cost: model {variant}", y=0.99)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.93), ncol=3, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.86))
    return fig


# Okabe-Ito colours and distinct markers: the measures tell apart without colour
_POINT_STYLE = {("nested", "E"): ("o", style.COLORS[0]), ("nested", "CVaR_0.7"): ("^", style.COLORS[1]),
                ("nested", "CVaR_0.3"): ("v", style.COLORS[6]), ("nested", "EVaR_0.7"): ("s", style.COLORS[2]),
                ("nested", "EVaR_0.3"): ("D", style.COLORS[5]), ("static", "CVaR_0.3"): ("P", style.COLORS[3]),
                ("static", "EVaR_0.3"): ("X", style.COLORS[7])}  # fmt: skip


@style.styled
def fig_safety_frontier(front=None, points=None):
    """The exact frontier of expected cost against the failure probability of every model of
    :func:`ssprisk.paper.safety.safety_panel`, with the measures' optimal policies as points.

    Below and left of the frontier no policy exists; the frontier's vertices are deterministic
    policies, its edges mixtures (one randomized state). The points are open, in their
    measure's colour and marker, so that coinciding ones stay visible. Computed when not given.
    """
    if front is None or points is None:
        front, points = safety_panel()
    models = list(dict.fromkeys(front.model))
    cols = (len(models) + 1) // 2
    fig, axes = plt.subplots(2, cols, figsize=(3.3 * cols, 6.6), sharex=True, squeeze=False)
    for ax, model in zip(axes.T.ravel(), models, strict=False):
        fr = front[front.model == model]
        G, F = [*fr.p_failure, 1.0], [*fr.expected_cost, float(fr.expected_cost.iloc[-1])]  # flat once unconstrained
        ax.plot(G[:-1], F[:-1], color="#404040", lw=1.6, marker=".", ms=5, label="frontier (exact)")
        ax.plot(G[-2:], F[-2:], color="#404040", lw=1.0, ls="--", label="frontier, no constraint binding")
        top = float(np.nanmax([max(F), points[points.model == model].expected_cost.max()]))
        ax.fill_between(G, F, top * 1.05, color="#d9d9d9", alpha=0.5, lw=0, label="achievable")
        for _, r in points[(points.model == model) & points.p_failure.notna()].iterrows():
            marker, color = _POINT_STYLE.get((r.objective, r.risk), ("*", _GREY))
            ax.plot(r.p_failure, r.expected_cost, marker=marker, color=color, ms=7, ls="none", mfc="none", mew=1.4,
                    label=f"{r.objective} {r.risk}" if r.objective == "static" else r.risk)  # fmt: skip
        ax.set_title(model)
        ax.set_xlim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("failure probability (exact, nominal model)")
    for ax in axes.ravel():  # the models' costs differ: no shared y-axis
        ax.set_ylabel("expected total cost (cost units)")
    for ax in axes.T.ravel()[len(models) :]:
        ax.set_visible(False)
    seen = {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    fig.legend(list(seen.values()), list(seen), loc="upper center", ncol=5, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    return fig


@style.styled
def fig_headroom(study):
    """Headroom (the risk-neutral policy's exact failure probability minus the collision floor)
    over random maps, per model and grid."""
    grids = list(dict.fromkeys(study.grid))
    variants = list(dict.fromkeys(study.variant))
    fig, axes = plt.subplots(1, len(grids), figsize=(3.9 * len(grids), 4.0), sharey=True, squeeze=False)
    for ax, grid in zip(axes[0], grids, strict=True):
        data = [study[(study.grid == grid) & (study.variant == v)].headroom for v in variants]
        ax.boxplot(data, orientation="horizontal", widths=0.6,
                   flierprops={"markersize": 2.5, "markeredgecolor": "#333333"},
                   medianprops={"color": style.COLORS[6], "linewidth": 1.6})  # fmt: skip
        ax.axvline(0.05, color=style.COLORS[5], lw=1.0, ls="--")
        ax.set_yticks(range(1, len(variants) + 1), variants)
        ax.set_xlabel("headroom (failure probability)")
        ax.set_title(f"{grid}: {study[study.grid == grid].map_seed.nunique()} random maps")
        ax.grid(alpha=0.3, axis="x")
    axes[0, 0].set_ylabel("candidate model")
    axes[0, 0].invert_yaxis()
    fig.suptitle("Headroom = E's failure probability − collision floor; a 5-point fall needs 5 points (dashed)")
    fig.tight_layout()
    return fig


def main(
    out: Path | str = "figures",
    *,
    table=None,
    sens=None,
    panel=None,
    static=None,
    safety=None,
    runs: int = 2000,
    quick: bool = False,
    progress=None,
) -> list[Path]:
    """Regenerate every figure into ``out``; returns the written paths.

    ``table``, ``sens``, ``panel``, ``static`` and ``safety`` (from :func:`ssprisk.paper.table1`,
    :func:`ssprisk.paper.sensitivity`, :func:`ssprisk.paper.model_panel`,
    :func:`ssprisk.paper.static_compare.static_panel` of Table 1's model and
    :func:`ssprisk.paper.safety.safety_panel`) are computed when not given,
    with ``runs`` Monte Carlo runs (``progress``: their bars); the headroom figure draws the
    stored random-map study (:func:`ssprisk.paper.variants.stored_study`).
    """
    if table is None:
        table = table1(runs=runs, include_dcp=False, progress=progress)
    if sens is None:
        slips = QUICK_SLIPS if quick else SLIPS
        sens = sensitivity(slips=slips, runs=max(200, runs // 4), progress=progress)
    paths = save(fig_worst_case(), out, "worst_case")
    paths += save(fig_policies(10, 10), out, "policies_10x10")
    paths += save(fig_policies(10, 20), out, "policies_10x20")
    paths += save(fig_convergence(), out, "vi_convergence")
    paths += save(fig_bounds(), out, "bounds")
    paths += save(fig_failure_vs_value(table), out, "failure_vs_value")
    paths += save(fig_sensitivity(sens), out, "slip_sensitivity")
    panel = model_panel(progress=progress) if panel is None else panel
    paths += save(fig_model_panel(panel), out, "model_panel")
    paths += save(fig_headroom(stored_study()), out, "headroom")
    static = static_panel(TABLE1_MODEL) if static is None else static
    paths += save(fig_static_vs_nested(static), out, "static_vs_nested")
    safety = safety_panel() if safety is None else safety
    paths += save(fig_safety_frontier(*safety), out, "safety_frontier")
    return paths


if __name__ == "__main__":  # pragma: no cover
    matplotlib.use("Agg")  # scripts render off-screen (the CLI chooses the same)
    for p in main(sys.argv[1] if len(sys.argv) > 1 else "figures"):
        print(p)
