"""Tests of the Table 1 experiment (experiments.py) and the figures (figures.py)."""

import numpy as np
import pandas as pd
import pytest

import ssprisk
from ssprisk.paper import figures
from ssprisk.paper.reproduction import PAPER_RISKS, paper_claims, paper_table, sensitivity, table1, table1_markdown
from ssprisk.rover.grid import paper_grid

pytestmark = pytest.mark.xdist_group("table1")  # one worker computes the module's table once

COLUMNS = {
    "grid", "risk", "n_uncertain", "J", "time_s", "n_iter", "finite", "bound",
    "J_dcp_exact", "status_dcp_exact", "time_dcp_exact", "J_dcp_paper", "status_dcp_paper", "time_dcp_paper",
    "fr_paper_runs", "fr", "fr_lo", "fr_hi", "fr_exact", "J_paper", "time_paper_s", "fr_paper",
}  # fmt: skip


@pytest.fixture(scope="module")
def small_table():
    return table1(runs=300, paper_runs=100, include_dcp=True)


def test_paper_table_has_15_rows():
    t = paper_table()
    assert len(t) == 15 and set(t.risk) == {r.name for r in PAPER_RISKS}
    assert t.loc[(t.M == 4) & (t.risk == "E"), "J_paper"].item() == 13.25


def test_table1_rows_and_columns(small_table):
    t = small_table
    assert len(t) == 15 and COLUMNS <= set(t.columns)
    assert list(t.grid.unique()) == ["4x5", "10x10", "10x20"]
    assert t.n_uncertain.tolist() == [2] * 5 + [4] * 5 + [8] * 5


def test_table1_numbers_come_from_the_tested_functions(small_table):
    t = small_table
    for _, r in t.iloc[[0, 7, 13]].iterrows():
        M, N = map(int, r.grid.split("x"))
        risk = ssprisk.parse_risk(r.risk.replace("_", ":"))
        assert r.J == pytest.approx(ssprisk.solve(paper_grid(M, N).ssp, risk).value_at(), rel=1e-12)
    exact = t[t.status_dcp_exact == "optimal"]
    assert len(exact) >= 9
    np.testing.assert_allclose(exact.J_dcp_exact, exact.J, rtol=1e-5)
    assert np.all((t.fr_lo <= t.fr) & (t.fr <= t.fr_hi))
    # the paper formulation is a relaxation: never below J*
    ok = t.J_dcp_paper.notna()
    assert np.all(t.J_dcp_paper[ok] >= t.J[ok] * (1 - 1e-6))


def test_table1_is_deterministic():
    a = table1(runs=100, include_dcp=False, sizes=[(4, 5)])
    b = table1(runs=100, include_dcp=False, sizes=[(4, 5)])
    pd.testing.assert_frame_equal(a.drop(columns=["time_s"]), b.drop(columns=["time_s"]))


def test_paper_claims_reported_not_asserted(small_table):
    c = paper_claims(small_table)
    assert set(c.columns) == {"grid", "claim", "holds", "detail"} and len(c) == 18
    # the ordering of the nested values holds by theory (rho_E <= CVaR <= EVaR pointwise)
    assert c[c.claim.str.startswith("E <=")].holds.all()
    assert c.holds.dtype == bool


def test_markdown_table(small_table):
    md = table1_markdown(small_table, timings=False)
    assert md.count("\n") == 16 and "J*(s0) paper" in md and "ms" not in md


def test_sensitivity_shape_and_monotone_in_slip():
    s = sensitivity(slips=(0.0, 0.1), sizes=[(4, 5)], runs=100)
    assert len(s) == 10 and {"grid", "risk", "slip", "J", "finite", "fr_exact", "J_paper"} <= set(s.columns)
    # more slip never makes the optimal value smaller here (deterministic vs noisy)
    for _, g in s.groupby("risk"):
        assert g.sort_values("slip").J.is_monotonic_increasing


@pytest.mark.xdist_group("two_runs")  # on the worker that computes the shared quick run: no wait
def test_figures_are_written(quick_run):
    """figures.main, as ``reproduce --quick`` calls it, writes every figure as PNG and PDF."""
    paths = [p for p in quick_run.out.iterdir() if p.suffix in (".png", ".pdf")]
    assert {p.stem for p in paths} == set(figures.FIGURE_NAMES) and len(paths) == 2 * len(figures.FIGURE_NAMES)
    assert all(p.stat().st_size > 1000 for p in paths)


def test_figure_files_are_deterministic(tmp_path):
    a = figures.save(figures.fig_bounds(), tmp_path / "a", "bounds")
    b = figures.save(figures.fig_bounds(), tmp_path / "b", "bounds")
    for x, y in zip(a, b, strict=True):
        assert x.read_bytes() == y.read_bytes()


def test_committed_figures_are_the_full_set():
    from pathlib import Path

    from ssprisk.runtime.outputs import MANIFEST, verify_manifest

    fig_dir = Path(__file__).resolve().parents[1] / "figures"
    expected = {f"{n}.{e}" for n in figures.FIGURE_NAMES for e in ("png", "pdf")}
    assert {p.name for p in fig_dir.iterdir()} == expected | {MANIFEST}
    assert verify_manifest(fig_dir) == []  # the committed files are one complete `ssprisk figures` run


# ----------------------------------------------------------------------------- the notebooks' tables
def test_assumption_table_matches_the_checks():
    from ssprisk.paper.reproduction import assumption_table

    ssps = {f"{M}x{N}": paper_grid(M, N).ssp for M, N in [(4, 5), (10, 10)]}
    t = assumption_table(ssps)
    assert list(t.index) == list(ssps) and list(t.columns) == ["holds", "tau", "prop2 p(tau)", "prop2 bound"]
    for name, ssp in ssps.items():
        chk, p2 = ssprisk.wellposed.check_assumption1(ssp), ssprisk.wellposed.proposition2_bound(ssp)
        assert t.loc[name, "holds"] == chk.holds and t.loc[name, "tau"] == chk.tau
        assert t.loc[name, "prop2 bound"] == round(p2.bound, 4)


def test_vi_start_agreement():
    from ssprisk.model.examples import random_ssp
    from ssprisk.paper.reproduction import vi_start_agreement

    ssp = random_ssp(20, 2, 3, seed=0)
    starts = {"zero": np.zeros(20), "100": np.full(20, 100.0)}
    tight = vi_start_agreement(ssp, ssprisk.CVaR(0.3), starts)
    assert tight.name == "max rel. difference to PI" and list(tight.index) == ["zero", "100"]
    assert (tight < 1e-9).all()


def test_brute_force_and_iteration_tables():
    from ssprisk.model.examples import random_ssp
    from ssprisk.paper.reproduction import brute_force_table, iteration_counts

    tiny = random_ssp(5, 2, 3, seed=1)
    risks = [ssprisk.Expectation(), ssprisk.CVaR(0.3)]
    t = brute_force_table(tiny, risks)
    assert t["policies with finite value"].tolist() == [16, 16] and t["best = J* (atol)"].all()
    assert t.loc["CVaR_0.3", "J*(s0)"] == round(ssprisk.solve(tiny, risks[1]).value_at(), 6)
    it = iteration_counts(paper_grid(4, 5).ssp, risks)
    assert (it.pi <= it.vi).all() and (it.newton <= it.vi).all()
    assert it.loc["E", "J*(s0)"] == round(ssprisk.solve(paper_grid(4, 5).ssp, "e").value_at(), 6)


def test_near_improper_table_matches_the_closed_form():
    from ssprisk.paper.reproduction import near_improper_table

    t = near_improper_table([0.7, 0.51])
    np.testing.assert_allclose(t.PI.astype(float), t["exact 1/(1-0.5/eps)"].astype(float), rtol=1e-6)
    assert t.loc[0.51, "VI sweeps"] > t.loc[0.7, "VI sweeps"]  # VI slows down near eps = 0.5


def test_dcp_tables():
    from ssprisk.model.examples import one_state_example, random_ssp
    from ssprisk.paper.reproduction import dcp_comparison, dcp_timings, paper_dcp_table

    ssp = random_ssp(8, 2, 3, seed=0)
    t = dcp_comparison(ssp, [ssprisk.Expectation(), ssprisk.CVaR(0.3)])
    assert t["DCP = PI (rtol)"].all() and (t.status == "optimal").all()
    lit = paper_dcp_table(one_state_example(), [ssprisk.CVaR(0.7)])
    assert lit.loc["CVaR_0.7", "paper DCP"] >= lit.loc["CVaR_0.7", "J*(s0)"]  # a relaxation
    times = dcp_timings(ssp, [ssprisk.CVaR(0.3)])
    assert list(times.columns) == ["PI [ms]", "exact DCP [ms]"] and (times.to_numpy() >= 0).all()


def test_render_policy_on_grid_models():
    from ssprisk.paper.figures import render_policy

    g = paper_grid(4, 5)
    sol = ssprisk.solve(g.ssp, "e")
    text, ax = render_policy(g.ssp, sol.policy, (4, 5), arrows="→←↑↓", origin="lower", marks={"obstacle": g.obstacles})
    lines = text.splitlines()
    assert len(lines) == 4 and lines[0].rstrip().endswith("G") and lines[-1].startswith("[")  # goal top right
    assert text.count("O") == len(g.obstacles)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["free", "obstacle", "start", "goal"]
    with pytest.raises(ValueError, match="cells but the SSP only"):
        render_policy(g.ssp, sol.policy, (5, 5))
    with pytest.raises(ValueError, match="symbols for 4 actions"):
        render_policy(g.ssp, sol.policy, (4, 5), arrows="→←")
