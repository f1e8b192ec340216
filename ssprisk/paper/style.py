"""One look for every figure of the package: a colour-blind-safe palette, distinctions that survive
greyscale, fonts readable at the printed size, units on every axis.

* **Palette**: Okabe & Ito's eight colours (*Color Universal Design*, 2008), safe for the common
  colour-vision deficiencies; :data:`COLORS` in a fixed order, black first.
* **Greyscale**: a series is never told apart by colour alone: :func:`series` gives the ``i``-th
  series its colour (:data:`SERIES_COLORS`: the palette without its yellow, which is for fills)
  *and* a marker and a line style (:data:`MARKERS`, :data:`LINESTYLES`).
* **Fonts**: at least :data:`MIN_FONT` points at the size the figure is saved (figures are saved
  at their own size, never scaled down): :data:`RC` sets every text element to that or more.
* **Cells of a rover map**: :data:`CELL_COLORS` (free, obstacle, uncertain obstacle, start, goal)
  differ in lightness as well as hue, and obstacles are hatched in :func:`ssprisk.paper.figures.
  render_policy`'s maps.
* **Uncertified values** (status other than ``"optimal"``) are drawn hollow with
  :data:`UNCERTIFIED` (a grey edge, no face) and named so in the legend (:func:`uncertified_handle`).

Use :func:`figure_style` as a context manager around the drawing and :func:`finish` on the
figure (the figure functions of :mod:`ssprisk.paper.figures` do, through :func:`styled`), or
:func:`apply` once in a notebook.
"""

from __future__ import annotations

import contextlib
import functools

import matplotlib as mpl
from matplotlib.lines import Line2D

__all__ = [
    "COLORS",
    "SERIES_COLORS",
    "MARKERS",
    "LINESTYLES",
    "MIN_FONT",
    "RC",
    "CELL_COLORS",
    "UNCERTIFIED",
    "series",
    "figure_style",
    "finish",
    "styled",
    "apply",
    "uncertified_handle",
]

#: Okabe-Ito: black, orange, sky blue, bluish green, yellow, blue, vermillion, reddish purple.
COLORS = ("#000000", "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7")

#: The colours of lines and markers: :data:`COLORS` without the yellow, too light for a line or a
#: marker on white (it stays for fills).
SERIES_COLORS = tuple(c for c in COLORS if c != "#F0E442")

#: Markers of the series, in order (filled shapes that differ in outline).
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")

#: Line styles in the same order (solid, dashed, dotted, dash-dot, then long patterns).
LINESTYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1)), (0, (1, 3)), (0, (6, 2)))

#: The smallest font size of any text, in points at the saved size.
MIN_FONT = 8

#: Matplotlib settings of :func:`figure_style` (fonts >= MIN_FONT, the palette as the colour cycle).
RC = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "xtick.labelsize": MIN_FONT,
    "ytick.labelsize": MIN_FONT,
    "legend.fontsize": MIN_FONT,
    "legend.title_fontsize": MIN_FONT,
    "figure.titlesize": 11,
    "axes.prop_cycle": mpl.cycler(color=list(SERIES_COLORS)),
    "lines.linewidth": 1.5,
    "lines.markersize": 5,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "savefig.dpi": 150,
}

#: Cells of a rover map: free, obstacle, uncertain obstacle, start, goal (lightness: 1.0, 0.3, 0.65,
#: 0.85, 0.8, so obstacle and uncertain obstacle stay apart in greyscale).
CELL_COLORS = ("#ffffff", "#33415c", "#9aa9c4", "#b9e4b0", "#f5d34b")

#: How an uncertified value is drawn: hollow, grey edge.
UNCERTIFIED = {"mfc": "none", "mec": "#777777"}


def series(i: int) -> dict:
    """The ``i``-th series' colour, marker and line style (cycling), as keyword arguments of
    ``Axes.plot``: ``ax.plot(x, y, **series(i), label=...)``.

    Colours cycle through :data:`SERIES_COLORS` (7), markers and line styles through their 8: the
    first 7 series differ in colour, the first 8 in marker and line style, and the first 56 in
    the (colour, marker) pair."""
    k = i % len(MARKERS)
    return {"color": SERIES_COLORS[i % len(SERIES_COLORS)], "marker": MARKERS[k], "linestyle": LINESTYLES[k]}


@contextlib.contextmanager
def figure_style():
    """A context in which figures follow this module's settings (:data:`RC`).

    The interactive mode set inside the context is kept: a notebook's inline backend loads with
    its first figure and turns interactive mode on; reverting that with the other settings would
    keep every later figure of the notebook from being shown."""
    kept = {}
    try:
        with mpl.rc_context(RC):
            try:
                yield
            finally:
                kept["interactive"] = mpl.is_interactive()
    finally:
        if kept:
            mpl.interactive(kept["interactive"])


def finish(fig):
    """Fix the tick-label size of every axes of ``fig`` to :data:`RC`'s, so that ticks matplotlib
    creates later (when the figure is drawn, outside :func:`figure_style`) keep it; returns ``fig``."""
    for ax in fig.axes:
        ax.tick_params(which="both", labelsize=RC["xtick.labelsize"])
    return fig


def styled(draw):
    """Decorate a function that returns a figure: it draws inside :func:`figure_style` and its
    figure is :func:`finish`-ed."""

    @functools.wraps(draw)
    def wrapper(*args, **kwargs):
        with figure_style():
            return finish(draw(*args, **kwargs))

    return wrapper


def apply() -> None:
    """Set this module's settings for the rest of the session (a notebook's first cell)."""
    mpl.rcParams.update(RC)


def uncertified_handle(label: str = "hollow: not certified (status not 'optimal')") -> Line2D:
    """A legend entry that explains the hollow markers of uncertified values."""
    return Line2D([], [], ls="", marker="o", color="#777777", label=label, **UNCERTIFIED)
