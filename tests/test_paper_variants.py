"""The model panel and the random-map study (variants.py), checked against direct computations."""

import numpy as np
import pytest

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, solve
from ssprisk.paper.variants import (
    MODEL_VARIANTS,
    STUDY_EVAR_TOL,
    corridor_drift,
    model_panel,
    panel_verdicts,
    random_map_study,
    study_summary,
)
from ssprisk.rover import RoverGrid
from ssprisk.rover.analyses import (
    collision_floor,
    exact_failure_probability,
    static_failure_probability,
    worst_case_chain,
)
from ssprisk.rover.grid import PAPER_SEEDS, PAPER_UNCERTAIN

RISKS = {"E": Expectation(), "CVaR_0.7": CVaR(0.7), "CVaR_0.3": CVaR(0.3), "EVaR_0.7": EVaR(0.7), "EVaR_0.3": EVaR(0.3)}
SMALL = {k: MODEL_VARIANTS[k] for k in ("uniform 0.1 (Table 1)", "celltype 0.05", "crash C=100", "wall C=5")}


@pytest.fixture(scope="module")
def panel():
    return model_panel(SMALL, sizes=((4, 5),))


def test_the_panel_rows_equal_direct_solves_floors_and_chains(panel):
    assert len(panel) == len(SMALL) * len(RISKS)
    for r in panel.itertuples():
        g = RoverGrid(4, 5, seed=PAPER_SEEDS[(4, 5)], n_uncertain=PAPER_UNCERTAIN[(4, 5)], **SMALL[r.variant])
        sol = solve(g.ssp, RISKS[r.risk], on_failure="return")
        assert r.J == sol.value_at()
        pol = np.where(sol.policy >= 0, sol.policy, 0)
        assert r.fr == pytest.approx(exact_failure_probability(g, pol), abs=1e-14)
        assert r.floor == pytest.approx(collision_floor(g).probability, abs=1e-14)
        chain = worst_case_chain(g, RISKS[r.risk], sol)
        assert (r.horizon, r.effective_slip) == pytest.approx((chain.horizon, chain.effective_slip), rel=1e-12)
        assert r.floor <= r.fr + 1e-12  # no policy collides less often than the floor


def test_the_panel_flags(panel):
    for (variant, _), g in panel.groupby(["variant", "grid"]):
        J = dict(zip(g.risk, g.J, strict=True))
        assert g.J_over_E[g.risk == "E"].item() == 1.0
        assert g.orderings.all()  # theorems: they hold under every model
        assert g.same_order.iloc[0] == (max(J.values()) <= 10 * J["E"]), variant
        fr = dict(zip(g.risk, g.fr, strict=True))
        assert g.headroom.iloc[0] == pytest.approx(fr["E"] - g.floor.iloc[0])
    verdicts = panel_verdicts(panel).set_index("variant")
    assert verdicts.loc["crash C=100", "same_order"] == 1 and verdicts.loc["uniform 0.1 (Table 1)", "same_order"] == 0


def test_a_map_with_headroom_shows_a_falling_failure_rate_and_one_without_does_not():
    """celltype 0.1, 10x10, layout 11: the CVaR policies avoid collisions the E policy risks
    (44.5% -> 44.5% -> 38.3%, a 6-point drop); under Table 1's uniform model the rate does
    not fall on the same layout."""
    variants = {k: MODEL_VARIANTS[k] for k in ("celltype 0.1", "uniform 0.1 (Table 1)")}
    st = random_map_study(1, sizes=((10, 10),), variants=variants, first_seed=11, executor="serial").set_index(
        "variant"
    )
    g = RoverGrid(10, 10, seed=11, n_uncertain=4, **variants["celltype 0.1"])
    fr = {k: exact_failure_probability(g, solve(g.ssp, r, on_failure="return").policy) for k, r in RISKS.items()}
    row = st.loc["celltype 0.1"]
    assert [row[f"fr_{k}"] for k in RISKS] == pytest.approx(list(fr.values()), abs=1e-14)
    assert fr["E"] >= fr["CVaR_0.7"] >= fr["CVaR_0.3"] and fr["E"] - fr["CVaR_0.3"] >= 0.05
    assert row.falls_cvar and not row.falls_evar  # EVaR_0.3 crashes: 100%
    assert not st.loc["uniform 0.1 (Table 1)"].falls_cvar
    assert row.headroom == pytest.approx(fr["E"] - collision_floor(g).probability)


def test_the_study_summary_and_bad_arguments():
    st = random_map_study(3, sizes=((4, 5),), variants={"u": {"slip": 0.1}}, executor="serial")
    assert list(st.map_seed) == [0, 1, 2] and (st.errors == 0).all()
    summary = study_summary(st)
    assert summary.maps.item() == 3 and summary.share_falls_cvar.item() == st.falls_cvar.mean()
    assert summary.headroom_max.item() == st.headroom.max()
    with pytest.raises(ValueError, match="n_maps"):
        random_map_study(0)


def test_the_study_with_static_measures_gives_the_static_policies_exact_failure_rates():
    st = random_map_study(2, sizes=((4, 5),), variants={"u": {"slip": 0.1}}, static_risks=("cvar:0.3", "evar:0.3"),
                          executor="serial")  # fmt: skip
    for row in st.itertuples():
        g = RoverGrid(4, 5, seed=row.map_seed, n_uncertain=PAPER_UNCERTAIN[(4, 5)], slip=0.1)
        cvar = ssprisk.solve_static(g.ssp, "cvar:0.3")
        evar = ssprisk.solve_static(g.ssp, "evar:0.3", tol=STUDY_EVAR_TOL)
        assert st.loc[row.Index, "fr_static_CVaR_0.3"] == static_failure_probability(g, cvar.policy)
        assert st.loc[row.Index, "fr_static_EVaR_0.3"] == static_failure_probability(g, evar.policy)
    assert "share_falls_static_cvar" in study_summary(st) and (st.errors == 0).all()


def test_corridor_drift_has_its_closed_form_and_reverses_at_three_quarters_eps():
    """CVaR_eps in a uniform-slip corridor: drift 1 - 4 sigma / (3 eps), zero at sigma = 3 eps / 4."""
    slips = [0.05, 0.1, 0.2, 0.22, 0.23, 0.25]
    d = corridor_drift(CVaR(0.3), slips)
    assert d.values == pytest.approx([1 - 4 * x / 0.9 for x in slips], abs=1e-12)
    assert (d[d.index < 0.225] > 0).all() and (d[d.index > 0.225] < 0).all()
    assert corridor_drift(Expectation(), [0.1]).item() == pytest.approx(0.9 - 0.1 / 3)  # nominal: E minus W
