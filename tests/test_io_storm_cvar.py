"""An independent check of nested CVaR through Storm: nested CVaR_eps is the robust MDP whose
ambiguity set is the interval [0, min(1, p/eps)] on each successor probability (summing to 1),
which Storm solves as an interval MDP (robust value iteration) with its own code."""

import numpy as np
import pytest

from ssprisk import CVaR, solve
from ssprisk.io.storm import from_prism
from ssprisk.rover.grid import paper_grid

stormpy = pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")


# Storm's robust rewards need graph-preserving intervals (lower bounds > 0): the CVaR envelope's
# lower bound 0 becomes DELTA, which changes the values by about horizon * K * DELTA * J, far
# below the tolerance
DELTA = 1e-12


def interval_drn(ssp, eps: float) -> str:
    """The interval MDP of nested CVaR_eps, in Storm's explicit DRN format."""
    lines = ["@type: MDP", "@value_type: double-interval", "@parameters", "", "@reward_models", "cost",
             "@nr_states", str(ssp.n_states), "@nr_choices", str(int(ssp.available.sum())), "@model"]  # fmt: skip
    for s in range(ssp.n_states):
        labels = " ".join(lab for lab, on in (("init", s == ssp.start), ("goal", ssp.is_goal[s])) if on)
        lines.append(f"state {s} [0] {labels}".rstrip())
        for a in np.flatnonzero(ssp.available[s]):
            lines.append(f"\taction {a} [{float(ssp.cost[s, a])!r}]")
            for t, p in zip(ssp.succ[s, a], ssp.prob[s, a], strict=True):
                if p > 0:
                    lo, hi = (1.0, 1.0) if ssp.is_goal[s] else (DELTA, min(1.0, float(p) / eps))
                    lines.append(f"\t\t{t} : [{lo!r}, {hi!r}]")
    return "\n".join(lines) + "\n"


def storm_robust_rmin(ssp, eps, tmp_path):
    path = tmp_path / "cvar.drn"
    path.write_text(interval_drn(ssp, eps))
    model = stormpy.build_model_from_drn[stormpy.Interval](str(path))
    env = stormpy.Environment()
    env.solver().min_max().precision = stormpy.Rational(1e-12)
    prop = stormpy.parse_properties('R{"cost"}min=? [F "goal"]')[0]
    robust = stormpy.UncertaintyResolutionMode.ROBUST
    result = stormpy.model_checking(model, prop, uncertainty_resolution_mode=robust, environment=env)
    return np.array(result.get_value_vector())


MODELS = {
    "rover10x10": lambda: paper_grid(10, 10).ssp,
    "coin2-2": lambda: from_prism(files.prism_mdp_coin_2_2, target="finished"),
    "slipgrid": lambda: from_prism(files.prism_mdp_slipgrid, target="goal"),
    "maze": lambda: from_prism(files.prism_mdp_maze, target="goal"),
}
# the pairs whose values are finite (the certificate says so) and well conditioned
CASES = [("rover10x10", 0.7), ("rover10x10", 0.3), ("coin2-2", 0.7), ("slipgrid", 0.7), ("slipgrid", 0.5),
         ("maze", 0.7), ("maze", 0.3)]  # fmt: skip


@pytest.mark.parametrize(("name", "eps"), CASES, ids=[f"{n}-{e}" for n, e in CASES])
def test_nested_cvar_equals_storms_interval_mdp(name, eps, tmp_path):
    ssp = MODELS[name]()
    ours = solve(ssp, CVaR(eps), method="pi", on_failure="return")
    assert np.all(np.isfinite(ours.J)) and ours.stats.worst_case_horizon < 1e6  # well conditioned
    storm = storm_robust_rmin(ssp, eps, tmp_path)
    np.testing.assert_allclose(ours.J, storm, rtol=1e-8, atol=1e-9)
    # and the default solver agrees
    np.testing.assert_allclose(solve(ssp, CVaR(eps), on_failure="return").J, storm, rtol=1e-8, atol=1e-9)
