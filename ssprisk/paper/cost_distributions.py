r"""The exact law of the total cost under several policies, drawn side by side.

Every policy of an SSP, stationary (an E or a nested-risk optimum) or budget-dependent (a static
optimum), has an exact distribution of its total cost :math:`C` from the start:
:func:`ssprisk.evaluate_static` and :func:`ssprisk.solve_static` return it as
``.distribution`` (a :class:`~ssprisk.static.distribution.CostDistribution`: atoms ``support``
with probabilities ``probs``, and the mass ``tail`` above ``max_cost`` left unpropagated). The
measures weigh this law differently: the expectation :math:`E[C]` weighs every atom by its
probability, :math:`\mathrm{CVaR}_\varepsilon(C)` is the mean of the worst :math:`\varepsilon`
of it (ε the tail mass). The figures here show the law itself, so that a reader sees what one
policy trades against another.

* :func:`plot_cost_distributions`: one panel per policy (small multiples on shared axes), the
  probability of each total cost as a stem, :math:`E[C]` and :math:`\mathrm{CVaR}_\varepsilon(C)`
  as vertical lines, the failure probability in the panel's title; and, optionally, a last panel
  that overlays their exceedance curves.
* :func:`plot_exceedance`: :math:`P(C > c)` of every policy on one axis (log scale), where tails
  are compared directly.

Both follow :mod:`ssprisk.paper.style` (the ``i``-th policy is ``series(i)``: colour, marker and
line style, so the figure reads in greyscale; fonts of at least 8 pt; units on every axis).
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np

from ssprisk.paper.style import COLORS, figure_style, series
from ssprisk.static.distribution import CostDistribution

__all__ = ["plot_cost_distributions", "plot_exceedance", "as_distribution"]

#: Atoms below this probability are not drawn by default (their total mass is stated in the panel).
MIN_PROB = 1e-4


def as_distribution(item) -> CostDistribution:
    """The :class:`~ssprisk.static.distribution.CostDistribution` of ``item``: the item itself, or
    its ``distribution`` attribute (a :class:`~ssprisk.StaticSolution`).

    Raises
    ------
    TypeError
        When ``item`` is neither (a solution of costs off any grid has no distribution: ``None``).
    """
    dist = item if isinstance(item, CostDistribution) else getattr(item, "distribution", None)
    if not isinstance(dist, CostDistribution):
        raise TypeError(
            f"expected a CostDistribution or a solution with one (evaluate_static(...).distribution), "
            f"got {type(item).__name__}"
        )
    return dist


def _checked(distributions: Mapping) -> dict[str, CostDistribution]:
    if not isinstance(distributions, Mapping) or not distributions:
        raise ValueError("distributions must be a non-empty mapping of policy names to cost distributions")
    return {str(name): as_distribution(d) for name, d in distributions.items()}


def plot_exceedance(distributions: Mapping, *, unit: str = "cost units", ax=None, min_prob: float = MIN_PROB):
    r"""The exceedance curves :math:`P(C > c)` of several policies on one axis, log scale.

    Parameters
    ----------
    distributions : mapping of str to CostDistribution or StaticSolution
        Policy name to the law of its total cost (``evaluate_static(ssp, risk, policy)`` or its
        ``.distribution``), in the order of the series.
    unit : str, optional
        The unit of the costs, for the x-axis label (``"total cost [unit]"``).
    ax : matplotlib.axes.Axes, optional
        Where to draw (default: a new figure).
    min_prob : float, optional
        The lower end of the y-axis: exceedance probabilities below it are cut off.

    Returns
    -------
    matplotlib.axes.Axes

    Notes
    -----
    The curve is a right-continuous step function: at a cost ``c`` it is the probability of the
    atoms above ``c`` plus the unpropagated ``tail`` (counted at ``max_cost``); it is 1 before the
    smallest atom. A ``failure`` mass (runs that end in failure with no cost of their own,
    :func:`~ssprisk.static.distribution.cost_distribution`'s ``fail_atoms``) has no cost to exceed:
    it is not counted, so the curve starts at ``1 - failure``.
    """
    dists = _checked(distributions)
    with figure_style():
        if ax is None:
            _, ax = plt.subplots(figsize=(4.0, 3.0), layout="constrained")
        top = max(float(d.support[-1]) if d.support.size else 0.0 for d in dists.values())
        for i, (name, d) in enumerate(dists.items()):
            # P(C > c) just after each atom: the atoms strictly above it (in increasing order) plus the tail
            above = np.clip(np.cumsum(d.probs[::-1])[::-1] - d.probs, 0.0, 1.0) + d.tail
            start = float(d.probs.sum()) + d.tail  # P(C > c) before the first atom: every run with a cost
            end = above[-1] if above.size else d.tail
            x = np.concatenate([[0.0], d.support, [max(top, 1.0) * 1.05]])
            y = np.concatenate([[start], above, [end]])
            keep = y >= min_prob
            style = series(i)
            ax.step(x[keep], y[keep], where="post", color=style["color"], linestyle=style["linestyle"], label=name)
            atoms = keep[1:-1] & (d.probs >= min_prob)  # a marker where the panels draw a stem
            ax.plot(d.support[atoms], above[atoms], ls="", marker=style["marker"], color=style["color"])
        ax.set_yscale("log")
        ax.set_ylim(min_prob, 1.5)
        ax.set_xlabel(f"total cost c [{unit}]")
        ax.set_ylabel("P(total cost > c) [probability]")
        ax.set_title("tails compared")
        ax.legend(frameon=False)
    return ax


def plot_cost_distributions(
    distributions: Mapping,
    *,
    cvar: float | None = None,
    failure: Mapping | None = None,
    unit: str = "cost units",
    exceedance: bool = True,
    min_prob: float = MIN_PROB,
    panel_size: tuple[float, float] = (3.0, 2.6),
):
    r"""The exact distribution of the total cost of several policies, one panel each, side by side.

    Parameters
    ----------
    distributions : mapping of str to CostDistribution or StaticSolution
        Policy name to the law of its total cost from the start: ``evaluate_static(ssp, "e",
        policy)`` (any measure: the distribution is the policy's) or its ``.distribution``.
    cvar : float, optional
        A tail mass ε: also draw :math:`\mathrm{CVaR}_\varepsilon(C)` (the mean of the worst ε of
        the total cost, :meth:`CostDistribution.cvar`) as a dotted line. :math:`E[C]` is always
        drawn (dashed).
    failure : mapping of str to float, optional
        Each policy's probability of ending in a failure (e.g.
        ``outcome_probabilities(ssp, policy).at_start["failure"]``), written in its panel's title.
    unit : str, optional
        The unit of the costs, for the x-axis labels (``"total cost [unit]"``).
    exceedance : bool, optional
        Add a last panel with every policy's :math:`P(C > c)` (:func:`plot_exceedance`).
    min_prob : float, optional
        Atoms below this probability are not drawn (the y-axis is logarithmic, down to it); the
        panel states the mass they hold together, if any.
    panel_size : (float, float), optional
        Inches per panel.

    Returns
    -------
    matplotlib.figure.Figure
        The policies' panels have the same axes, so heights and positions compare across them.

    Raises
    ------
    ValueError
        For an empty mapping, or ``cvar`` outside (0, 1].
    TypeError
        For an entry that has no cost distribution.

    Notes
    -----
    With ``tail > 0`` (mass left above ``max_cost``) the drawn :math:`E[C]` and CVaR count that
    mass at ``max_cost``: lower bounds, as :class:`CostDistribution` defines them.
    """
    dists = _checked(distributions)
    if cvar is not None and not (isinstance(cvar, int | float) and 0.0 < cvar <= 1.0):
        raise ValueError(f"cvar is a tail mass in (0, 1], got {cvar!r}")
    failure = {} if failure is None else {str(k): float(v) for k, v in failure.items()}
    n = len(dists) + bool(exceedance)
    with figure_style():
        fig, axes = plt.subplots(1, n, figsize=(panel_size[0] * n, panel_size[1]), layout="constrained", squeeze=False)
        axes = axes[0]
        shown = [d.support[d.probs >= min_prob] for d in dists.values()]
        hi = max((float(s.max()) for s in shown if s.size), default=1.0)
        for i, (name, d) in enumerate(dists.items()):
            ax = axes[i]
            _draw_stems(ax, d, i, min_prob, cvar)
            ax.set_xlim(-0.03 * hi, hi * 1.08)
            ax.set_title(name if name not in failure else f"{name}\nP(failure) = {100 * failure[name]:.2g}%")
            ax.set_xlabel(f"total cost [{unit}]")
            ax.set_yscale("log")
            ax.set_ylim(min_prob, 1.5)  # the same axes on every panel: heights compare
            ax.tick_params(labelleft=i == 0)
        axes[0].set_ylabel("P(total cost) [probability]")
        # the lines' legend once, below the panels, where it covers no atom
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=2, frameon=False)
        if exceedance:
            plot_exceedance(dists, unit=unit, ax=axes[-1], min_prob=min_prob)
    return fig


def _draw_stems(ax, d: CostDistribution, i: int, min_prob: float, cvar: float | None) -> None:
    """One policy's atoms as stems from the axis' floor, its mean and CVaR as vertical lines."""
    style = series(i)
    drawn = d.probs >= min_prob
    ax.vlines(d.support[drawn], min_prob, d.probs[drawn], color=style["color"], lw=1.5)
    ax.plot(d.support[drawn], d.probs[drawn], ls="", marker=style["marker"], color=style["color"])
    ax.axvline(d.mean(), color=COLORS[0], ls="--", lw=1.0, label="E[C]")
    if cvar is not None:
        ax.axvline(d.cvar(cvar), color=COLORS[6], ls=":", lw=1.5, label=f"CVaR$_{{{cvar:g}}}$[C]")
    hidden = float(d.probs[~drawn].sum() + d.tail)
    if hidden > 0:  # say how much is not drawn, rather than hide it
        ax.text(0.98, 0.97, f"not drawn: atoms\nbelow {min_prob:.0e},\ntogether {hidden:.2g}", transform=ax.transAxes,
                ha="right", va="top")  # fmt: skip
