r"""Table 1's claims under the candidate rover models: what the missing figures decide.

The paper's Figure 2 (the transition probabilities per cell type) is missing, and so is
Figure 1 (the map). Which of Table 1's claims depend on them? This module answers with
numbers instead of guesses:

* :func:`model_panel` solves the paper's three grids under a fixed set of candidate models
  (:data:`MODEL_VARIANTS`: slip models, slip sizes and obstacle modes of
  :mod:`ssprisk.rover.gridworld`) for every measure of Table 1 and reports, per row, the value,
  its ratio to the risk-neutral value, the worst-case chain's horizon and effective slip,
  the exact collision probability of the optimal policy on the nominal map, the map's
  collision floor, and three flags: (1) the failure rate falls with risk aversion, (2)
  :math:`J^*` stays of the order of :math:`J^*_{\mathbb E}` (at most 10 times), (3) the
  theorem orderings hold.
* :func:`random_map_study` repeats the question on many seeded random layouts at the paper's
  25% density: on what share of maps does the failure rate fall by at least five points
  with risk aversion, and how much headroom (risk-neutral failure rate minus floor) do maps
  have? It runs through :func:`ssprisk.batch.sweep.sweep`, and asks it of the static risk of
  the total cost too (:data:`STUDY_STATIC_RISKS`, :func:`ssprisk.solve_static`).

Every variant's parameters are round values fixed before looking at any result; none is
tuned to the paper's numbers.
"""

from __future__ import annotations

import argparse
from importlib.resources import files

import numpy as np
import pandas as pd

from ssprisk.api import solve
from ssprisk.batch.sweep import sweep
from ssprisk.risk import RiskMeasure
from ssprisk.rover.grid import PAPER_SIZES, PAPER_UNCERTAIN, RoverGrid, paper_grid_spec
from ssprisk.static import parse_static
from ssprisk.status import CONVERGED

__all__ = [
    "MODEL_VARIANTS",
    "PANEL_RISKS",
    "model_panel",
    "panel_verdicts",
    "random_map_study",
    "study_summary",
    "stored_study",
    "corridor_drift",
    "STUDY_STATIC_RISKS",
]

#: The candidate models: name -> RoverGrid options (slip, slip_model, obstacle_mode, collision_cost).
MODEL_VARIANTS: dict[str, dict] = {
    "uniform 0.02": {"slip": 0.02},
    "uniform 0.1 (Table 1)": {"slip": 0.1},
    "lateral 0.1": {"slip": 0.1, "slip_model": "lateral"},
    "celltype 0.05": {"slip": 0.05, "slip_model": "celltype"},
    "celltype 0.1": {"slip": 0.1, "slip_model": "celltype"},
    "toward_obstacles 0.1": {"slip": 0.1, "slip_model": "toward_obstacles"},
    "crash C=100": {"slip": 0.1, "obstacle_mode": "crash", "collision_cost": 100.0},
    "reset C=20": {"slip": 0.1, "obstacle_mode": "reset", "collision_cost": 20.0},
    "wall C=5": {"slip": 0.1, "obstacle_mode": "wall", "collision_cost": 5.0},
}
#: Table 1's measures, in order of risk aversion within each family.
PANEL_RISKS = ("E", "CVaR_0.7", "CVaR_0.3", "EVaR_0.7", "EVaR_0.3")
#: A relative accuracy worse than this makes a value "order of magnitude only".
APPROX_ACCURACY = 1e-3
#: J* "of the order of" E's: at most this many times J*_E.
SAME_ORDER = 10.0
#: The drop in failure rate (E to the most risk-averse level) that counts as "falls".
FALL_MARGIN = 0.05
#: The static measures of the stored random-map study; static EVaR is certified to
#: :data:`STUDY_EVAR_TOL` (its bracket over beta closes like the square root of the work).
STUDY_STATIC_RISKS = ("cvar:0.7", "cvar:0.3", "evar:0.7", "evar:0.3")
STUDY_EVAR_TOL = 1e-3


def _risk_names(risks) -> list[str]:
    return [r.name if isinstance(r, RiskMeasure) else str(r) for r in risks]


def _family_falls(fr: dict, margin: float) -> dict[str, bool]:
    """Per family (CVaR, EVaR): fr_E >= fr_0.7 >= fr_0.3 (to 1e-12) and fr_E - fr_0.3 >= margin."""
    out = {}
    for fam in ("CVaR", "EVaR"):
        seq = [fr.get("E"), fr.get(f"{fam}_0.7"), fr.get(f"{fam}_0.3")]
        if any(x is None or not np.isfinite(x) for x in seq):
            out[fam] = False
            continue
        mono = seq[0] + 1e-12 >= seq[1] and seq[1] + 1e-12 >= seq[2]
        out[fam] = bool(mono and seq[0] - seq[2] >= margin)
    return out


def _orderings(J: dict) -> bool:
    ok = True
    for eps in ("0.7", "0.3"):
        c, e = J.get(f"CVaR_{eps}"), J.get(f"EVaR_{eps}")
        if None not in (c, e) and "E" in J:
            ok &= J["E"] <= c * (1 + 1e-9) and c <= e * (1 + 1e-9)
    for fam in ("CVaR", "EVaR"):
        lo, hi = J.get(f"{fam}_0.7"), J.get(f"{fam}_0.3")
        if None not in (lo, hi):
            ok &= hi >= lo * (1 - 1e-9)
    return bool(ok)


def model_panel(
    variants: dict | None = None,
    *,
    sizes=PAPER_SIZES,
    risks=PANEL_RISKS,
    executor="serial",
    out=None,
    progress: bool | None = None,
) -> pd.DataFrame:
    """Table 1's grids under each candidate model (see the module docstring).

    Parameters
    ----------
    variants : dict, optional
        Name -> :class:`~ssprisk.rover.RoverGrid` options (default :data:`MODEL_VARIANTS`).
    sizes, risks
        The paper's grids (their layout seeds and uncertain obstacles) and measures.
    executor, out, progress
        As in :func:`ssprisk.batch.sweep.sweep` (default: serially, nothing written).

    Returns
    -------
    pandas.DataFrame
        One row per (variant, grid, risk): ``J, J_over_E, status, rel_accuracy, approx`` (True:
        the value's certified accuracy is worse than :data:`APPROX_ACCURACY`, order of magnitude
        only; cells walled in by ``"wall"`` obstacles, which the start never reaches, have
        infinite values and leave the status ``optimal``),
        ``horizon, effective_slip, fr, floor, headroom`` (``fr`` the exact collision probability
        on the nominal map, ``headroom`` the risk-neutral policy's ``fr`` minus the floor), and
        per (variant, grid) the flags ``falls_cvar, falls_evar, same_order, orderings``.
    """
    variants = MODEL_VARIANTS if variants is None else variants
    specs = [
        {**paper_grid_spec(M, N), "risk": _risk_names(risks), "floor": True, "chain": True, **opts}
        for opts in variants.values() for M, N in sizes
    ]  # fmt: skip
    rec = sweep(specs, executor=executor, out=out, progress=progress)
    names = [name for name in variants for _ in sizes for _ in risks]
    df = rec.assign(variant=names, rel_accuracy=rec.error_bound, fr=rec.fr_nominal)
    rows = []
    for (variant, grid), g in df.groupby(["variant", "grid"], sort=False):
        J = dict(zip(g.risk, g.J, strict=True))
        fr = dict(zip(g.risk, g.fr, strict=True))
        falls = _family_falls(fr, FALL_MARGIN)
        flags = {
            "falls_cvar": falls["CVaR"],
            "falls_evar": falls["EVaR"],
            "same_order": bool(all(np.isfinite(v) and v <= SAME_ORDER * J["E"] for v in J.values())),
            "orderings": _orderings(J),
        }
        for r in g.itertuples():
            certified = r.status in CONVERGED and np.isfinite(r.J)
            approx = not (certified and r.rel_accuracy <= APPROX_ACCURACY)
            rows.append({
                "variant": variant, "grid": grid, "risk": r.risk, "J": r.J, "J_over_E": r.J / J["E"],
                "status": r.status, "rel_accuracy": r.rel_accuracy, "approx": approx, "horizon": r.horizon,
                "effective_slip": r.effective_slip, "fr": r.fr, "floor": r.floor, "headroom": fr["E"] - r.floor,
                **flags,
            })  # fmt: skip
    return pd.DataFrame(rows)


def panel_verdicts(panel: pd.DataFrame) -> pd.DataFrame:
    """Per variant: on how many of the grids each flag holds (from :func:`model_panel`)."""
    per_grid = panel.drop_duplicates(["variant", "grid"])
    agg = per_grid.groupby("variant", sort=False)[["falls_cvar", "falls_evar", "same_order", "orderings"]].sum()
    agg["grids"] = per_grid.groupby("variant", sort=False).size()
    agg["max_headroom"] = per_grid.groupby("variant", sort=False).headroom.max()
    return agg.reset_index()


def random_map_study(
    n_maps: int = 100,
    *,
    sizes=PAPER_SIZES,
    variants: dict | None = None,
    risks=PANEL_RISKS,
    static_risks=(),
    first_seed: int = 0,
    executor=None,
    out=None,
    progress: bool | None = None,
) -> pd.DataFrame:
    """Table 1's question on ``n_maps`` seeded random layouts per size and variant.

    Layouts ``first_seed, ..., first_seed + n_maps - 1`` at the paper's density (25% obstacles,
    the paper's numbers of uncertain obstacles) for every size and variant (default: all of
    :data:`MODEL_VARIANTS`), solved for every measure through :func:`ssprisk.batch.sweep.sweep`
    (``executor`` and ``out`` are the sweep's: the local pool by default, ``out=`` makes it
    resumable). ``static_risks`` (e.g. :data:`STUDY_STATIC_RISKS`) adds the static risk of the
    total cost: :func:`ssprisk.solve_static`'s optimal policies (EVaR to :data:`STUDY_EVAR_TOL`).

    Returns
    -------
    pandas.DataFrame
        One row per (variant, grid, map): the exact nominal collision probability of each
        measure's policy (``fr_E, fr_CVaR_0.7, ...``; static ones ``fr_static_CVaR_0.7, ...``),
        the ``floor``, the ``headroom`` (``fr_E - floor``), and ``falls_cvar`` / ``falls_evar``
        (with static measures also ``falls_static_cvar`` / ``falls_static_evar``): the rate
        falls monotonically from E through level 0.7 to level 0.3 by at least
        :data:`FALL_MARGIN` (five points).
    """
    if isinstance(n_maps, bool) or not isinstance(n_maps, int | np.integer) or n_maps < 1:
        raise ValueError(f"n_maps must be a positive integer, got {n_maps!r}")
    variants = MODEL_VARIANTS if variants is None else variants
    names = _risk_names(risks)
    seeds = list(range(int(first_seed), int(first_seed) + int(n_maps)))
    base = [({"grid": f"{M}x{N}", "map_seed": seeds, "n_uncertain": PAPER_UNCERTAIN.get((M, N), 0), **opts}, name)
            for name, opts in variants.items() for M, N in sizes]  # fmt: skip
    rec = _labelled(sweep([{**b, "risk": names, "floor": True} for b, _ in base], executor=executor, out=out,
                          progress=progress), base, len(names))  # fmt: skip
    static = pd.DataFrame(columns=["variant", "grid", "map_seed", "risk", "fr_nominal"])
    if static_risks:
        groups = [[r for r in static_risks if parse_static(r)[0] != "evar"],
                  [r for r in static_risks if parse_static(r)[0] == "evar"]]  # fmt: skip
        frames = []
        for group, tol in zip(groups, (None, STUDY_EVAR_TOL), strict=True):
            if group:
                extra = {"objective": "static", **({"tol": tol} if tol else {})}
                specs = [{**b, "risk": list(group), **extra} for b, _ in base]
                frames.append(_labelled(sweep(specs, executor=executor, out=out, progress=progress), base, len(group)))
        static = pd.concat(frames, ignore_index=True)
    return _study_rows(rec, static)


def _labelled(rec: pd.DataFrame, base: list, n_risks: int) -> pd.DataFrame:
    # the sweep keeps the order of its expanded specs: (spec, map, risk)
    labels = [name for spec, name in base for _ in spec["map_seed"] for _ in range(n_risks)]
    return rec.assign(variant=labels)


def _static_label(spec: str) -> str:
    kind, eps = parse_static(spec)
    return f"{ {'cvar': 'CVaR', 'evar': 'EVaR', 'var': 'VaR', 'erm': 'ERM'}.get(kind, kind) }_{eps:g}"


def _study_rows(rec: pd.DataFrame, static: pd.DataFrame) -> pd.DataFrame:
    by_map = {k: g for k, g in static.groupby(["variant", "grid", "map_seed"], sort=False)} if len(static) else {}
    rows = []
    for (variant, grid, seed), g in rec.groupby(["variant", "grid", "map_seed"], sort=False):
        fr = dict(zip(g.risk, g.fr_nominal, strict=True))
        floor = float(g.floor.iloc[0])
        falls = _family_falls(fr, FALL_MARGIN)
        row = {"variant": variant, "grid": grid, "map_seed": int(seed), **{f"fr_{k}": v for k, v in fr.items()},
               "floor": floor, "headroom": fr["E"] - floor, "falls_cvar": falls["CVaR"], "falls_evar": falls["EVaR"],
               "errors": int((g.status == "error").sum())}  # fmt: skip
        st = by_map.get((variant, grid, seed))
        if st is not None:
            sfr = {_static_label(r): v for r, v in zip(st.risk, st.fr_nominal, strict=True)}
            row.update({f"fr_static_{k}": v for k, v in sfr.items()})
            sfalls = _family_falls({"E": fr["E"], **sfr}, FALL_MARGIN)
            row.update(falls_static_cvar=sfalls["CVaR"], falls_static_evar=sfalls["EVaR"])
            row["errors"] += int((st.status == "error").sum())
        rows.append(row)
    return pd.DataFrame(rows)


def study_summary(study: pd.DataFrame) -> pd.DataFrame:
    """Per (variant, grid): the share of maps where the failure rate falls, and the headroom's quartiles."""
    g = study.groupby(["variant", "grid"], sort=False)
    cols = {
        "maps": g.size(),
        "share_falls_cvar": g.falls_cvar.mean(),
        "share_falls_evar": g.falls_evar.mean(),
        "headroom_median": g.headroom.median(),
        "headroom_q90": g.headroom.quantile(0.9),
        "headroom_max": g.headroom.max(),
    }
    for fam in ("cvar", "evar"):  # the static measures, when the study has them
        if f"falls_static_{fam}" in study:
            cols[f"share_falls_static_{fam}"] = g[f"falls_static_{fam}"].mean()
    return pd.DataFrame(cols).reset_index()


def corridor_drift(risk, slips, *, length: int = 12) -> pd.Series:
    r"""Drift of the worst-case chain in an obstacle-free corridor, as a function of the slip.

    A 1 x ``length`` corridor, goal at the East end, uniform slip :math:`\sigma`; the optimal
    policy aims East. The drift at an interior cell is the worst-case kernel's mass on the East
    neighbour minus its mass on the West one: negative means the adversary's chain moves away
    from the goal. For CVaR_ε (with :math:`\sigma \le \varepsilon`) the kernel puts
    :math:`\sigma/(3\varepsilon)` on West, :math:`2\sigma/(3\varepsilon)` on staying and the
    rest on East, so the drift is :math:`1 - 4\sigma/(3\varepsilon)`, negative for
    :math:`\sigma > 3\varepsilon/4`. The values stay finite: the goal is still reached, only
    the worst-case horizon grows.

    Returns
    -------
    pandas.Series
        The drift per slip (index ``slip``).
    """
    out = {}
    s = length // 2
    for slip in slips:
        g = RoverGrid(1, length, obstacles=[], slip=float(slip))
        sol = solve(g.ssp, risk, on_failure="return")  # large values: certified to ~1e-7 only
        succ, prob = g.ssp.policy_kernel(sol.policy)
        q = np.asarray(risk.worst_case(sol.J[succ], prob))
        out[float(slip)] = float(q[s][succ[s] == s + 1].sum() - q[s][succ[s] == s - 1].sum())
    return pd.Series(out, name=risk.name).rename_axis("slip")


def stored_study() -> pd.DataFrame:
    """The full random-map study shipped with the package (``ssprisk/paper/data/random_map_study.csv``).

    It is :func:`random_map_study` with its defaults and ``static_risks=STUDY_STATIC_RISKS``: 100
    layouts per size (seeds 0-99), the three paper sizes, every variant of :data:`MODEL_VARIANTS`,
    Table 1's five measures nested and four static ones; regenerate it with ``python -m
    ssprisk.paper.variants --out ssprisk/paper/data/random_map_study.csv`` (resumable with
    ``--sweep-dir``; 2026-12-21: about 35 minutes on 2 cores shared with other work, 21 of them
    for the static EVaR tasks). The values are exact (no Monte Carlo), so a rerun gives the same numbers (the
    collision floors to about 5e-12).
    """
    with files("ssprisk.paper").joinpath("data", "random_map_study.csv").open() as fh:
        return pd.read_csv(fh)


def _main(argv=None) -> None:  # pragma: no cover - the data file's generator
    p = argparse.ArgumentParser(description="Run the random-map study of Table 1's claims.")
    p.add_argument("--maps", type=int, default=100, help="layouts per size (default 100)")
    p.add_argument("--out", required=True, help="the CSV to write")
    p.add_argument("--sweep-dir", default=None, help="a folder for the sweep's records (makes it resumable)")
    args = p.parse_args(argv)
    study = random_map_study(args.maps, static_risks=STUDY_STATIC_RISKS, out=args.sweep_dir, progress=True)
    study.to_csv(args.out, index=False, float_format="%.17g")


if __name__ == "__main__":  # pragma: no cover
    _main()
