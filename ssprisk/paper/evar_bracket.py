r"""Static EVaR's certified bracket closing over :math:`\beta`: the search of :mod:`ssprisk.static.evar` replayed.

:func:`ssprisk.solve_static` computes :math:`\mathrm{EVaR}^*_\varepsilon = \inf_{\beta > 0}
g(\beta)`, :math:`g(\beta) = \mathrm{ERM}^*_\beta + \log(1/\varepsilon)/\beta`, by a branch and
bound over :math:`\beta` (:func:`ssprisk.static.evar.evar_search`): every ERM solve adds a point
with a certified ERM bracket, and the EVaR bracket ``[lower, upper]`` narrows until it meets
``tol``. A :class:`~ssprisk.StaticSolution` records every :math:`\beta` solved with its ERM
bracket (``stats.beta_points``, sorted by :math:`\beta`) and the final EVaR bracket
(``stats.bracket``), not the order of the solves.

The order follows from the record: the search is deterministic given its points' brackets, so
:func:`bracket_trace` runs :func:`~ssprisk.static.evar.evar_search` itself on the recorded
brackets (no ERM is solved again) and checks that the replay asks for exactly the recorded points
and ends on the recorded bracket; replays stopped at looser tolerances give the bracket on the way.
:func:`fig_evar_bracket` draws the result: :math:`g` at the points solved, and the bracket's ends
and relative width against the number of ERM solves.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ssprisk.api import solve
from ssprisk.model.mdp import SSP
from ssprisk.paper import style
from ssprisk.static.entropic import ERMResult
from ssprisk.static.evar import evar_search
from ssprisk.static.result import StaticSolution
from ssprisk.status import ILL_POSED, MAX_ITER, OPTIMAL

__all__ = ["bracket_trace", "solves_needed", "fig_evar_bracket"]


def _recorded(beta: float, lower: float, upper: float) -> ERMResult:
    """An ERM result with a recorded bracket: certified infinite (``lower = inf``), undecided
    (``upper = inf``) or finite; the search reads only the bracket and whether it is infinite."""
    if lower == np.inf:
        status, value = ILL_POSED, np.inf
    elif upper == np.inf:
        status, value = MAX_ITER, np.inf
    else:
        status, value = OPTIMAL, upper
    return ERMResult(beta, value, lower, upper, np.empty(0), np.empty(0, dtype=np.int64), status, "")


def bracket_trace(ssp: SSP, solution: StaticSolution, *, tols=(1e-3, 1e-4), levels: int = 30) -> pd.DataFrame:
    r"""The ERM solves of a static EVaR solve in the search's order, with the EVaR bracket as it closes.

    The bracket is given after the solves where its relative width first falls to each of
    ``levels`` tolerances, spaced evenly in log between its width after the first five solves
    and its final width, and to each of ``tols`` (one replay each, stopped at that tolerance: the
    row is exact, and no earlier solve reaches it), and after the first five and the last solve.

    Parameters
    ----------
    ssp : SSP
        The model ``solution`` was solved on.
    solution : StaticSolution
        A :func:`ssprisk.solve_static` answer of an EVaR (``method == "evar_bracket"``).
    tols : sequence of float
        Tolerances whose first solve :func:`solves_needed` reads from the trace exactly.
    levels : int
        How many further tolerances to give the bracket at (the curve of :func:`fig_evar_bracket`).

    Returns
    -------
    pandas.DataFrame
        One row per ERM solve, in order (index ``solve``, from 1): ``beta`` (the point solved),
        ``erm_lower, erm_upper`` (its certified ERM bracket, ``inf`` where ERM is infinite or
        undecided), ``g_lower, g_upper`` (the same plus :math:`\log(1/\varepsilon)/\beta`), and
        ``lower, upper, rel_width``: the EVaR bracket after this solve and ``(upper - lower) /
        upper``, at the solves described above (NaN at the others; the search starts from five
        points, so there is none before the fifth).

    Raises
    ------
    ValueError
        When ``solution`` is not a static EVaR solve, or the replay asks for a point the solve did
        not record or ends on another bracket (the record is not this model's).
    """
    if solution.method != "evar_bracket" or not solution.stats.beta_points:
        raise ValueError(f"bracket_trace needs a static EVaR solve with its beta points, got method "
                         f"{solution.method!r}")  # fmt: skip
    eps = float(solution.risk.eps)
    L = float(np.log(1.0 / eps))
    e = solve(ssp, "e", on_failure="return")  # the start's certified expectation, as solve_static's
    j0 = float(e.J[ssp.start])
    e_lower = j0 * (1.0 - e.stats.error_bound)
    points = {float(b): _recorded(float(b), lo, up) for b, lo, up in solution.stats.beta_points}
    order: list[float] = []

    def lookup(beta, warm):
        if beta not in points:
            raise ValueError(f"the replayed search asks for beta = {beta!r}, which the solve did not record")
        order.append(beta)
        return points[beta]

    def replay(tol: float, max_solves: int) -> tuple[int, float, float]:
        order.clear()
        r = evar_search(lookup, e_lower, eps, 1.0 / j0, tol=tol, max_solves=max_solves)
        return len(order), r.lower, r.upper

    n, lo, up = replay(solution.settings.tol_for("evar"), len(points))
    solved = list(order)
    if n != len(points) or (lo, up) != tuple(solution.stats.bracket):
        raise ValueError("the replayed search does not end on the solve's bracket")
    at = {n: (lo, up)}
    k5, lo5, up5 = replay(0.0, 5)
    at[k5] = (lo5, up5)
    first = (up5 - lo5) / abs(up5)  # inf or NaN while no finite upper end is known after five solves
    widths = np.geomspace(first, max((up - lo) / abs(up), 1e-300), levels) if np.isfinite(first) else ()
    for tol in (*widths, *tols):
        k, lo_k, up_k = replay(float(tol), n)
        at[k] = (lo_k, up_k)
    rows = []
    for k, beta in enumerate(solved, start=1):
        r = points[beta]
        lower, upper = at.get(k, (np.nan, np.nan))
        rows.append({"solve": k, "beta": beta, "erm_lower": r.lower, "erm_upper": r.upper,
                     "g_lower": r.lower + L / beta, "g_upper": r.upper + L / beta, "lower": lower, "upper": upper,
                     "rel_width": (upper - lower) / abs(upper)})  # fmt: skip
    return pd.DataFrame(rows).set_index("solve")


def solves_needed(trace: pd.DataFrame, tol: float) -> int | None:
    """The number of ERM solves after which the bracket of :func:`bracket_trace` is within ``tol``
    (relative to its upper end): exact for the trace's ``tols`` (and its own tolerance), an upper
    bound for others; None when it never is."""
    hit = trace.index[trace.rel_width.to_numpy() <= tol]
    return int(hit[0]) if len(hit) else None


def fig_evar_bracket(trace: pd.DataFrame, *, tols=(1e-3, 1e-4), title: str | None = None):
    r"""Static EVaR's search over :math:`\beta` (:func:`bracket_trace`), in three panels.

    Left: :math:`g(\beta) = \mathrm{ERM}^*_\beta + \log(1/\varepsilon)/\beta` at every
    :math:`\beta` solved (colour: the order of the solve; the axis is cut at twice the final value,
    and the :math:`\beta` where ERM is certified infinite are marked along the top), with the final
    EVaR bracket. Middle: the bracket's lower and upper ends against the number of ERM solves (at the
    solves where the trace gives them). Right: its relative width, with a line per tolerance of
    ``tols`` and the number of solves that reach it (:func:`solves_needed`).

    Parameters
    ----------
    trace : pandas.DataFrame
        :func:`bracket_trace`.
    tols : sequence of float
        Tolerances to mark on the right panel.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    finite = np.isfinite(trace.g_upper.to_numpy())
    done = trace.dropna(subset=["upper"])
    lo, up = float(done.lower.iloc[-1]), float(done.upper.iloc[-1])
    with style.figure_style():
        fig = plt.figure(figsize=(12.0, 3.7))
        ax, bx, cx = fig.subplots(1, 3)
        f, inf = trace[finite], trace[~finite]
        top = 2.0 * up
        sc = ax.scatter(f.beta, np.minimum(f.g_upper, top), c=f.index, cmap="viridis", s=14, zorder=3,
                        label="g(β) at a β solved")  # fmt: skip
        ax.axhline(up, **{**style.series(1), "marker": None}, lw=1.0, label=f"EVaR ≤ {up:.6g}")
        if len(inf):
            ax.plot(inf.beta, np.full(len(inf), top), ls="", marker="^", **style.UNCERTIFIED,
                    label="ERM infinite (certified) or undecided")  # fmt: skip
        ax.set_xscale("log")
        ax.set_ylim(0.9 * lo, 1.05 * top)
        ax.set_xlabel("β (1 / cost unit)")
        ax.set_ylabel("g(β) (cost units)")
        ax.set_title("g(β) = ERM*_β + log(1/ε)/β")
        fig.colorbar(sc, ax=ax, label="ERM solve (number)")
        ax.legend(loc="center right", frameon=False)
        bx.plot(done.index, done.upper, **style.series(6), ms=2, label="upper end (a policy's value)")
        bx.plot(done.index, done.lower, **style.series(5), ms=2, label="lower end (certified)")
        bx.set_xlabel("ERM solves (number)")
        bx.set_ylabel("EVaR bracket (cost units)")
        bx.set_title(f"the bracket closes on [{lo:.6g}, {up:.6g}]")
        bx.legend(frameon=False)
        cx.semilogy(done.index, done.rel_width, **style.series(0), ms=2, label="(upper − lower) / upper")
        for i, tol in enumerate(tols, start=1):
            n = solves_needed(trace, tol)
            where = f"after {n} solves" if n is not None else "not reached"
            cx.axhline(tol, **{**style.series(i), "marker": None}, lw=1.0, label=f"tol {tol:g}: {where}")
        cx.set_xlabel("ERM solves (number)")
        cx.set_ylabel("relative width of the bracket (1)")
        cx.set_title("relative width")
        cx.legend(frameon=False)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
    return fig
