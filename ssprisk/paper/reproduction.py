r"""The paper's Table 1, reproduced; the sensitivity to the unknown slip; the notebooks' tables.

:func:`table1` rebuilds the 15 rows of Table 1 (three grids times E, CVaR_0.7, CVaR_0.3,
EVaR_0.7, EVaR_0.3) with our exact solver, the two DCP formulations, the robust
certificate and the Monte Carlo robustness test, next to the paper's numbers (kept in
``ssprisk/paper/data/table1_paper.csv``). :func:`paper_claims` checks the paper's qualitative
claims on our numbers and reports each as true or false. :func:`sensitivity` shows how the
values and failure rates depend on the slip probability, which the paper's missing Figure 2
would have fixed; we do not tune it.
"""

from __future__ import annotations

import time
from importlib.resources import files

import numpy as np
import pandas as pd

from ssprisk.api import solve
from ssprisk.batch.sweep import sweep
from ssprisk.dcp import solve_dcp
from ssprisk.errors import IllPosedError, SolverError
from ssprisk.model.examples import one_state_example
from ssprisk.model.mdp import SSP
from ssprisk.montecarlo import simulate
from ssprisk.risk import CVaR, EVaR, Expectation, RiskMeasure
from ssprisk.rover.grid import PAPER_SIZES, RoverGrid, paper_grid, paper_grid_spec
from ssprisk.runtime.progress import bar
from ssprisk.solvers.bounds import robust_certificate
from ssprisk.solvers.methods import brute_force, value_iteration
from ssprisk.wellposed.certificate import check_assumption1, proposition2_bound

__all__ = [
    "PAPER_RISKS",
    "SLIPS",
    "QUICK_SLIPS",
    "TABLE1_SEED",
    "SENSITIVITY_SEED",
    "paper_table",
    "table1",
    "paper_claims",
    "sensitivity",
    "table1_markdown",
    "bound_table",
    "assumption_table",
    "vi_start_agreement",
    "brute_force_table",
    "iteration_counts",
    "near_improper_table",
    "dcp_comparison",
    "paper_dcp_table",
    "dcp_timings",
]

#: Slip probabilities of the sensitivity study (full run, and ``--quick``).
SLIPS = (0.0, 0.05, 0.1, 0.15, 0.2)
QUICK_SLIPS = (0.0, 0.1, 0.2)
#: The Monte Carlo seeds of :func:`table1` and :func:`sensitivity` (each row derives its own).
TABLE1_SEED = 2021
SENSITIVITY_SEED = 7

#: The five risk measures of Table 1, in the paper's order.
PAPER_RISKS: tuple[RiskMeasure, ...] = (Expectation(), CVaR(0.7), CVaR(0.3), EVaR(0.7), EVaR(0.3))


def paper_table() -> pd.DataFrame:
    """The paper's Table 1 as a DataFrame.

    Columns ``M, N, risk, J_paper, time_paper_s, n_uncertain, failure_rate_paper``.
    """
    with files("ssprisk.paper").joinpath("data", "table1_paper.csv").open() as fh:
        return pd.read_csv(fh)


def _dcp_cell(grid: RoverGrid, risk: RiskMeasure, formulation: str) -> tuple[float, str, float]:
    try:
        sol = solve_dcp(grid.ssp, risk, formulation=formulation)
    except (SolverError, IllPosedError) as exc:
        return np.nan, f"failed: {exc}"[:120], np.nan
    # cvxpy/dccp's own status, and whether J sits at the artificial box (ssprisk's "unbounded")
    status = sol.info["solver_status"] + (" (at bound U)" if sol.info["at_bound"] else "")
    return sol.value_at(), status, sol.wall_time


def table1(
    *,
    runs: int = 10_000,
    paper_runs: int = 100,
    include_dcp: bool = True,
    seed: int = TABLE1_SEED,
    slip: float = 0.1,
    slip_model: str = "uniform",
    sizes=PAPER_SIZES,
    risks=PAPER_RISKS,
    progress: bool | None = None,
) -> pd.DataFrame:
    """Reproduce Table 1.

    Parameters
    ----------
    runs : int, optional
        Monte Carlo runs for the headline failure rate (default 10,000).
    paper_runs : int, optional
        Runs of the paper-sized test (default 100, as in the paper).
    include_dcp : bool, optional
        Also solve both DCP formulations (default True).
    seed : int, optional
        Seed of the Monte Carlo runs (the maps are fixed by :func:`ssprisk.rover.grid.paper_grid`).
    slip, slip_model
        The assumed transition model (see :mod:`ssprisk.rover`).
    sizes, risks
        Subsets of the paper's grids and measures.
    progress : None, True or False, optional
        A bar over the rows (None: only on a terminal; see :mod:`ssprisk.runtime.progress`).

    Returns
    -------
    pandas.DataFrame
        One row per (grid, risk measure) with the columns

        ``grid, risk, n_uncertain`` — the row;
        ``J, time_s, n_iter`` — our exact :math:`J^*(s_0)` (policy iteration) and its cost;
        ``finite, bound`` — the robust certificate's verdict and bound;
        ``J_dcp_exact, status_dcp_exact, time_dcp_exact`` and the same for ``paper`` —
        the two DCP formulations (if ``include_dcp``), and ``gap_dcp_paper``, the paper
        formulation's excess over :math:`J^*(s_0)`;
        ``fr_paper_runs`` — failure rate over ``paper_runs`` runs;
        ``fr, fr_lo, fr_hi`` — failure rate over ``runs`` runs and its 95% Wilson interval;
        ``fr_exact, fr_exact_se`` — the Rao-Blackwellized failure rate (exact per map, averaged
        over the ``runs`` sampled maps) and its standard error;
        ``J_paper, time_paper_s, fr_paper`` — the paper's numbers.
    """
    ref = paper_table()
    rows = []
    pbar = bar(total=len(sizes) * len(risks), desc="Table 1", unit="row", progress=progress)
    for M, N in sizes:
        grid = paper_grid(M, N, slip=slip, slip_model=slip_model)  # raises for a size not in Table 1
        for k, risk in enumerate(risks):
            pbar.set_postfix_str(f"{M}x{N} {risk.name}")
            row = {"grid": f"{M}x{N}", "risk": risk.name, "n_uncertain": len(grid.uncertain)}
            cert = robust_certificate(grid.ssp, risk)
            row["finite"], row["bound"] = cert.finite, cert.bound
            t0 = time.perf_counter()
            sol = solve(grid.ssp, risk, on_failure="return", certificate=cert)
            row["time_s"] = time.perf_counter() - t0
            row["J"], row["n_iter"] = sol.value_at(), sol.n_iter
            if include_dcp:
                for f in ("exact", "paper"):
                    row[f"J_dcp_{f}"], row[f"status_dcp_{f}"], row[f"time_dcp_{f}"] = _dcp_cell(grid, risk, f)
                row["gap_dcp_paper"] = row["J_dcp_paper"] - row["J"]  # the relaxation's excess over J*
            pol = np.where(sol.policy >= 0, sol.policy, 0)
            small = simulate(grid, pol, runs=paper_runs, seed=seed + 1000 * k + M * N, exact=False, progress=False)
            big = simulate(grid, pol, runs=runs, seed=seed + 1000 * k + M * N + 1, exact=True, progress=False)
            row["fr_paper_runs"] = small.failure_rate
            row["fr"], (row["fr_lo"], row["fr_hi"]) = big.failure_rate, big.ci
            row["fr_exact"], row["fr_exact_se"] = big.exact_failure, big.exact_failure_se
            p = ref[(ref.M == M) & (ref.N == N) & (ref.risk == risk.name)]
            row["J_paper"] = float(p.J_paper.iloc[0]) if len(p) else np.nan
            row["time_paper_s"] = float(p.time_paper_s.iloc[0]) if len(p) else np.nan
            row["fr_paper"] = float(p.failure_rate_paper.iloc[0]) if len(p) else np.nan
            rows.append(row)
            pbar.update()
    pbar.close()
    return pd.DataFrame(rows)


def paper_claims(table: pd.DataFrame) -> pd.DataFrame:
    """Check the paper's qualitative claims on a :func:`table1` result.

    Claims (per grid): (1) :math:`\\mathbb E \\le \\mathrm{CVaR}_\\varepsilon \\le
    \\mathrm{EVaR}_\\varepsilon` for both :math:`\\varepsilon`; (2) :math:`\\varepsilon =
    0.3` costs more than :math:`\\varepsilon = 0.7`; (3) failure rates fall as risk aversion
    grows (E, then level 0.7, then 0.3, for CVaR and for EVaR), judged on the exact
    (Rao-Blackwellized) rates.

    Returns
    -------
    pandas.DataFrame with columns ``grid, claim, holds, detail``.
    """
    out = []
    for grid, g in table.groupby("grid", sort=False):
        J = dict(zip(g.risk, g.J, strict=True))
        fr = dict(zip(g.risk, g.fr_exact, strict=True))
        for eps in ("0.7", "0.3"):
            c, e = f"CVaR_{eps}", f"EVaR_{eps}"
            if {c, e, "E"} <= J.keys():
                ok = J["E"] <= J[c] * (1 + 1e-12) and J[c] <= J[e] * (1 + 1e-12)
                out.append((grid, f"E <= {c} <= {e}", ok, f"{J['E']:.4g} <= {J[c]:.4g} <= {J[e]:.4g}"))
        for m in ("CVaR", "EVaR"):
            lo, hi = f"{m}_0.7", f"{m}_0.3"
            if {lo, hi} <= J.keys():
                out.append((grid, f"{hi} costs more than {lo}", J[hi] > J[lo], f"{J[hi]:.4g} vs {J[lo]:.4g}"))
                if "E" in fr:
                    seq = [fr["E"], fr[lo], fr[hi]]
                    ok = seq[0] >= seq[1] >= seq[2]
                    out.append(
                        (grid, f"failure rate falls: E >= {lo} >= {hi}", ok, " >= ".join(f"{x:.3f}" for x in seq))
                    )
    return pd.DataFrame(out, columns=["grid", "claim", "holds", "detail"])


def sensitivity(
    *,
    slips=SLIPS,
    sizes=PAPER_SIZES,
    risks=PAPER_RISKS,
    slip_model: str = "uniform",
    runs: int = 2000,
    seed: int = SENSITIVITY_SEED,
    executor="serial",
    out=None,
    progress: bool | None = None,
) -> pd.DataFrame:
    """:math:`J^*(s_0)` and the failure rate as functions of the unknown slip probability.

    A :func:`ssprisk.batch.sweep.sweep` over the paper's maps (their layout seeds and uncertain
    obstacles), ``slips`` and ``risks``, with ``runs`` Monte Carlo runs per row whose seeds
    derive from ``seed`` and the row. ``executor`` and ``out`` are the sweep's (default:
    serially in this process, nothing written; ``executor=None`` uses every core, ``out=``
    makes it resumable); the values do not depend on them. ``progress`` shows a bar over the
    rows (None: only on a terminal).

    Returns
    -------
    pandas.DataFrame
        Columns ``grid, risk, slip, J, finite, rel_accuracy, status, fr_exact, J_paper, fr_paper``;
        ``J`` is ``inf`` where the certificate says the value is infinite, and
        ``rel_accuracy`` is its certified relative error (``Solution.stats.error_bound``):
        values near 1e17, as for EVaR_0.3 at slip 0.2, carry no certified digit (``inf``);
        ``status`` is the solve's (:mod:`ssprisk.status`; ``optimal``: certified to the solver's ``tol``).
    """
    # paper_grid_spec raises for a size that is not in Table 1, as table1 does
    specs = [
        {**paper_grid_spec(M, N), "slip": [float(x) for x in slips], "slip_model": slip_model,
         "risk": [r.name for r in risks], "runs": runs}
        for M, N in sizes
    ]  # fmt: skip
    rec = sweep(specs, executor=executor, out=out, seed=seed, progress=progress)
    failed = rec[rec.status == "error"]
    if len(failed):
        raise SolverError(f"sensitivity: {len(failed)} row(s) failed, the first with {failed.error.iloc[0]}")
    ref = paper_table().assign(grid=lambda t: t.M.astype(str) + "x" + t.N.astype(str))
    ref = ref.rename(columns={"failure_rate_paper": "fr_paper"})[["grid", "risk", "J_paper", "fr_paper"]]
    df = rec.assign(finite=np.isfinite(rec.J), rel_accuracy=rec.error_bound)
    df = df[["grid", "risk", "slip", "J", "finite", "rel_accuracy", "status", "fr_exact"]].merge(
        ref, on=["grid", "risk"], how="left"
    )
    return df


def _fmt(x, digits=4) -> str:
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "–"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, float) and (abs(x) >= 1e5):
        return f"{x:.3e}"
    return f"{x:.{digits}g}"


def table1_markdown(table: pd.DataFrame, *, timings: bool = True) -> str:
    """Ours next to the paper's, as a markdown table (timings optional, as they vary)."""
    cols = ["grid", "risk", "J", "J_paper"]
    names = ["grid", "ρ", "J*(s0) ours", "J*(s0) paper"]
    if "J_dcp_exact" in table:
        cols += ["J_dcp_exact", "J_dcp_paper"]
        names += ["DCP exact", "DCP paper-literal"]
    cols += ["finite", "n_uncertain", "fr_paper_runs", "fr", "fr_exact", "fr_paper"]
    names += ["finite", "# U.O.", "F.R. (100 runs)", "F.R. (all runs)", "F.R. exact", "F.R. paper"]
    if timings:
        cols += ["time_s", "time_paper_s"]
        names += ["time ours [s]", "time paper [s]"]
    lines = ["| " + " | ".join(names) + " |", "|" + "---|" * len(names)]
    for _, r in table.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if c.startswith("fr") and isinstance(v, float) and not np.isnan(v):
                cells.append(f"{100 * v:.1f}%")
            elif c == "time_s":
                cells.append(f"{v * 1e3:.1f} ms")
            else:
                cells.append(_fmt(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bound_table(ssps: dict, risks) -> pd.DataFrame:
    """Proposition 2's bound and the robust bound against the exact values, for several SSPs.

    Parameters
    ----------
    ssps : dict of str to SSP
    risks : sequence of RiskMeasure

    Returns
    -------
    pandas.DataFrame
        Columns ``ssp, risk, tau, prop2_bound, J_max, prop2_holds, finite, robust_bound,
        robust_holds, J_s0``: ``J_max`` is :math:`\\max_s J^*(s)` (``inf`` if infinite).
    """
    rows = []
    for name, ssp in ssps.items():
        p2 = proposition2_bound(ssp)
        for risk in risks:
            # the tau-step bounds, the robust counterpart of Proposition 2 that the table compares
            cert = robust_certificate(ssp, risk, method="tau", all_policies=True)
            if cert.finite:
                sol = solve(ssp, risk, certificate=cert, on_failure="return")  # certified or not
                J_max, J0 = float(sol.J.max()), sol.value_at()
            else:
                J_max = J0 = np.inf
            rows.append(
                {
                    "ssp": name,
                    "risk": risk.name,
                    "tau": p2.tau_min,
                    "prop2_bound": p2.bound,
                    "J_max": J_max,
                    "prop2_holds": bool(J_max <= p2.bound * (1 + 1e-9)),
                    "finite": cert.finite,
                    "robust_bound": cert.bound,
                    "robust_holds": bool(J_max <= cert.bound * (1 + 1e-9)) if cert.finite else None,
                    "J_s0": J0,
                }
            )
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- the notebooks' tables
def assumption_table(ssps: dict) -> pd.DataFrame:
    """Assumption 1 and Proposition 2 for several SSPs (notebook 02).

    Returns
    -------
    pandas.DataFrame
        One row per SSP: ``holds``, ``tau`` (Assumption 1), ``prop2 p(tau)`` (rounded to 6
        digits) and ``prop2 bound`` (to 4).
    """
    rows = {}
    for name, ssp in ssps.items():
        chk, p2 = check_assumption1(ssp), proposition2_bound(ssp)
        rows[name] = {"holds": chk.holds, "tau": chk.tau, "prop2 p(tau)": round(p2.p, 6),
                      "prop2 bound": round(p2.bound, 4)}  # fmt: skip
    return pd.DataFrame(rows).T


def vi_start_agreement(ssp: SSP, risk: RiskMeasure, starts: dict, *, tol: float = 1e-12) -> pd.Series:
    """Value iteration from several starting points against policy iteration (notebook 03).

    Returns
    -------
    pandas.Series
        Per start, :math:`\\max_s |J_{VI}(s) - J_{PI}(s)| / \\max_s J_{PI}(s)`.
    """
    J_pi = solve(ssp, risk, method="pi").J
    diff = {k: float(np.max(np.abs(value_iteration(ssp, risk, J0=J0, tol=tol).J - J_pi)) / J_pi.max())
            for k, J0 in starts.items()}  # fmt: skip
    return pd.Series(diff, name="max rel. difference to PI")


def brute_force_table(ssp: SSP, risks, *, atol: float = 1e-9) -> pd.DataFrame:
    """Exhaustive enumeration of the stationary policies against :func:`ssprisk.solve` (notebook 03).

    Returns
    -------
    pandas.DataFrame
        One row per measure: ``policies with finite value``, ``best = J* (atol)`` (whether the
        best enumerated policy matches :math:`J^*` within ``atol`` everywhere) and ``J*(s0)``.
    """
    rows = {}
    for r in risks:
        bf = brute_force(ssp, r)
        best, n_finite = bf.J, bf.info["n_finite"]
        J_star = solve(ssp, r).J
        rows[r.name] = {"policies with finite value": n_finite,
                        "best = J* (atol)": float(np.max(np.abs(best - J_star))) < atol,
                        "J*(s0)": round(float(J_star[ssp.start]), 6)}  # fmt: skip
    return pd.DataFrame(rows).T


def iteration_counts(ssp: SSP, risks, methods=("vi", "pi", "newton")) -> pd.DataFrame:
    """Iterations of each method per measure, and :math:`J^*(s_0)` to 6 digits (notebook 03)."""
    rows = {}
    for r in risks:
        rows[r.name] = {m: solve(ssp, r, method=m).n_iter for m in methods}
        rows[r.name]["J*(s0)"] = round(solve(ssp, r).value_at(), 6)
    return pd.DataFrame(rows).T


def near_improper_table(levels, *, p_loop: float = 0.5) -> pd.DataFrame:
    """CVaR_eps on the one-state SSP as eps approaches ``p_loop``: PI against VI (notebook 03).

    Returns
    -------
    pandas.DataFrame
        One row per eps: the closed form :math:`1/(1 - p_{loop}/\\varepsilon)`, PI's value,
        PI's iterations and VI's sweeps (tolerance 1e-10).
    """
    ssp = one_state_example(p_loop=p_loop)
    rows = {}
    for eps in levels:
        pi = solve(ssp, CVaR(eps), method="pi")
        vi = value_iteration(ssp, CVaR(eps), tol=1e-10, max_iter=100_000)
        rows[eps] = {f"exact 1/(1-{p_loop:g}/eps)": round(1 / (1 - p_loop / eps), 6), "PI": round(pi.value_at(), 6),
                     "PI iterations": pi.n_iter, "VI sweeps": vi.n_iter}  # fmt: skip
    return pd.DataFrame(rows).T


def dcp_comparison(ssp: SSP, risks, *, rtol: float = 1e-5) -> pd.DataFrame:
    """The exact DCP against policy iteration, per measure (notebook 04).

    Returns
    -------
    pandas.DataFrame
        One row per measure: both :math:`J^*(s_0)` to 6 digits, whether they agree within
        ``rtol`` (relative to :math:`\\max J^*`) everywhere, the DCP's status and its
        convex-concave iterations.
    """
    rows = {}
    for r in risks:
        ref = solve(ssp, r, method="pi")
        sol = solve_dcp(ssp, r)
        rows[r.name] = {"J*(s0) PI": round(ref.value_at(), 6), "J*(s0) DCP": round(sol.value_at(), 6),
                        "DCP = PI (rtol)": float(np.max(np.abs(sol.J - ref.J)) / ref.J.max()) < rtol,
                        "status": sol.status, "CCP iterations": sol.n_iter}  # fmt: skip
    return pd.DataFrame(rows).T


def paper_dcp_table(ssp: SSP, risks) -> pd.DataFrame:
    """The Appendix's (relaxed) DCP against :math:`J^*`, per measure (notebook 04).

    Returns
    -------
    pandas.DataFrame
        One row per measure: :math:`J^*(s_0)`, the paper DCP's value, whether it sits at the
        artificial bound, the shared :math:`\\zeta` and the status, or the failure message.
    """
    rows = {}
    for r in risks:
        J_star = round(solve(ssp, r).value_at(), 4)
        try:
            s = solve_dcp(ssp, r, formulation="paper")
        except SolverError as exc:
            rows[r.name] = {"J*(s0)": J_star, "status": str(exc)[:60]}
            continue
        rows[r.name] = {"J*(s0)": J_star, "paper DCP": round(s.value_at(), 4), "at bound U": s.info["at_bound"],
                        "zeta": round(s.info["zeta"], 4), "status": s.status}  # fmt: skip
    return pd.DataFrame(rows).T


def dcp_timings(ssp: SSP, risks) -> pd.DataFrame:
    """Milliseconds of policy iteration and of the exact DCP, per measure (notebook 04; varies by run)."""
    rows = {}
    for r in risks:
        t0 = time.perf_counter()
        solve(ssp, r, method="pi")
        t1 = time.perf_counter()
        solve_dcp(ssp, r)
        t2 = time.perf_counter()
        rows[r.name] = {"PI [ms]": round(1e3 * (t1 - t0), 1), "exact DCP [ms]": round(1e3 * (t2 - t1), 1)}
    return pd.DataFrame(rows).T
