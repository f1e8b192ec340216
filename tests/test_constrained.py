"""ssprisk.solve_constrained against the independent reference (tests/reference_constrained.py),
closed forms, Storm's multi-objective queries, and the properties a constrained optimum must have."""

from pathlib import Path

import numpy as np
import pytest
from reference_constrained import brute_force, lagrangian_dual
from reference_constrained_models import frozenlake_model, random_model, storm_multi

import ssprisk
from ssprisk import SSP, InfeasibleError, solve_constrained

DATA = Path(__file__).parent / "data" / "constrained"


def to_ssp(model) -> SSP:
    """The reference's dense model as an SSP with its goal and failure outcomes (expected costs per pair)."""
    terminal = model.goal | model.failure
    cost = np.where(terminal[:, None], 0.0, model.r["cost"])
    return SSP.from_dense(model.P, cost, goal=np.flatnonzero(model.goal), start=model.start,
                          failure=np.flatnonzero(model.failure), available=model.available)  # fmt: skip


def two_routes() -> SSP:
    """Action 0 reaches the goal surely at cost 3, action 1 costs 1 and fails w.p. 1/2."""
    P = [[[0, 1, 0], [0, 1, 0], [0, 0, 1]], [[0, 0.5, 0.5], [0, 1, 0], [0, 0, 1]]]
    return SSP.from_dense(P, [[3.0, 1.0], [0, 0], [0, 0]], goal=1, start=0, failure=2)


@pytest.mark.parametrize("method", ["lagrangian", "lp"])
@pytest.mark.parametrize(("delta", "value"), [(0.0, 3.0), (0.25, 2.0), (0.4, 1.4), (0.5, 1.0), (1.0, 1.0)])
def test_closed_form_of_two_routes(method, delta, value):
    # mixing the routes, weight 2 delta on the risky one: value 3 - 4 delta (multiplier 4) until 1/2
    sol = solve_constrained(two_routes(), "e", {"P(failure)": delta}, method=method)
    assert sol.status == "optimal" and sol.value == pytest.approx(value, abs=1e-12)
    assert sol.dual_bound <= sol.value * (1 + 1e-12) and sol.constraints[0].value <= delta + 1e-12
    assert sol.outcomes["failure"] == pytest.approx(min(delta, 0.5), abs=1e-12)
    assert len(sol.stats.randomized_states) <= 1  # at most one per active constraint


@pytest.mark.parametrize("seed", range(8))
def test_random_models_agree_with_brute_force_and_the_dual_at_every_bound(seed):
    model = random_model(seed, outcome_costs=False)
    ssp = to_ssp(model)
    low = brute_force(model, 0.0)  # the least failure probability is where the hull starts
    points = np.unique(np.round(np.linspace(0.0, 1.0, 6), 12))
    for delta in points:
        ref = brute_force(model, float(delta))
        for method in ("lagrangian", "lp"):
            sol = solve_constrained(ssp, "e", {"P(failure)": float(delta)}, method=method, on_failure="return")
            if not ref.feasible:
                assert sol.status == "infeasible", (seed, delta, method, sol.message)
                continue
            assert sol.status == "optimal", (seed, delta, method, sol.message)
            assert sol.value == pytest.approx(ref.value, rel=1e-8, abs=1e-10), (seed, delta, method)
            assert sol.constraints[0].value <= delta + 1e-8
    del low


def test_the_dual_reference_and_a_second_cost_constraint():
    model = random_model(3, cost2=True)
    ssp = to_ssp(model)
    energy = np.where((model.goal | model.failure)[:, None], 0.0, model.r["cost2"])
    for d in (0.5, 1.0, 2.0):
        ref = brute_force(model, objective="cost", bounds={"cost2": d})
        sol = solve_constrained(ssp, "e", {"e[energy]": d}, costs={"energy": energy}, on_failure="return")
        if not ref.feasible:
            assert sol.status == "infeasible"
            continue
        assert sol.status == "optimal" and sol.value == pytest.approx(ref.value, rel=1e-8, abs=1e-10)
    # two constraints at once (the LP) against the reference's LP over mixing weights
    ref = brute_force(model, objective="cost", bounds={"fail": 0.6, "cost2": 2.0})
    both = solve_constrained(ssp, "e", {"P(failure)": 0.6, "e[energy]": 2.0}, costs={"energy": energy},
                             on_failure="return")  # fmt: skip
    assert both.method == "lp"
    if ref.feasible:
        assert both.status == "optimal" and both.value == pytest.approx(ref.value, rel=1e-8, abs=1e-10)


def test_frozen_lake_against_the_reference_dual_and_simulation():
    model = frozenlake_model("4x4")
    gym = pytest.importorskip("gymnasium")
    ssp = ssprisk.from_gymnasium(gym.make("FrozenLake-v1", map_name="4x4"), shift=1.0)
    for delta in (0.2, 0.5):
        ref = lagrangian_dual(model, delta)
        sol = solve_constrained(ssp, "e", {"P(failure)": delta})
        # the reference pays 1 on every step; from_gymnasium's shift 1 makes the step into G free
        # (reward 1), and an optimum with P(failure) = delta reaches G with probability 1 - delta
        assert sol.value == pytest.approx(ref.value - (1.0 - delta), rel=1e-9) and sol.status == "optimal"
        assert sol.constraints[0].active and sol.outcomes["failure"] == pytest.approx(delta, abs=1e-9)


def test_delta_one_is_the_unconstrained_solve_and_below_the_least_is_infeasible():
    ssp = two_routes()
    assert solve_constrained(ssp, "e", {"P(failure)": 1.0}).value == ssprisk.solve(ssp, "e").value
    with pytest.raises(InfeasibleError, match=r"e <= 0.5: the least any policy attains is 1 \(certified\)"):
        solve_constrained(ssp, "e", {"e": 0.5})  # the expected cost is at least 1
    out = solve_constrained(ssp, "e", {"e": 0.5}, on_failure="return")
    assert out.status == "infeasible" and out.constraints[0].least == pytest.approx(1.0)
    assert out.constraints[0].least_lower > 0.5 and out.value == np.inf


@pytest.mark.parametrize(("name", "reward", "goal", "fail", "delta"), [
    ("cliff_ledge", "steps", "goal", "crash", 0.1),
    ("gambler", "rounds", "goal", "ruin", 0.44),
    ("retry_pause", "cost", "goal", "fail", 0.09),
])  # fmt: skip
def test_prism_models_agree_with_storms_multi_objective_query(name, reward, goal, fail, delta):
    pytest.importorskip("stormpy")
    path = DATA / f"{name}.nm"
    ssp = ssprisk.from_prism(path, reward=reward, target=goal, failure=fail)
    storm = storm_multi(str(path), "", reward, goal, fail, delta)  # exact arithmetic
    sol = solve_constrained(ssp, "e", {"P(failure)": delta}, on_failure="return")
    assert sol.value == pytest.approx(storm.value, rel=1e-6), sol.message
    assert sol.constraints[0].active  # the constraint binds at these bounds


@pytest.mark.parametrize(("constraints", "match"), [
    ({"P(crash)": 0.1}, r"no outcome 'crash'.*outcomes are \['goal', 'failure'\]"),
    ({"P(failure)": 1.5}, r"probability: it must lie in \[0, 1\]"),
    ({"P(failure)": -0.1}, r"probability: it must lie in \[0, 1\]"),
    ({"e[energy]": 1.0}, r"no cost named 'energy'"),
    ({"max": 1.0}, "cannot be constrained exactly"),
    ({"bogus": 1.0}, "unknown constraint 'bogus'"),
    ({}, "at least one constraint"),
])  # fmt: skip
def test_bad_constraints_are_one_line_errors_naming_them(constraints, match):
    with pytest.raises(ValueError, match=match):
        solve_constrained(two_routes(), "e", constraints)


def test_a_probability_constraint_needs_the_outcome_declared():
    P = [[[0, 1, 0], [0, 1, 0], [0, 0, 1]], [[0, 0.5, 0.5], [0, 1, 0], [0, 0, 1]]]
    merged = SSP.from_dense(P, [[3.0, 1.0], [0, 0], [0, 0]], goal=[1, 2], start=0)  # the crash a goal
    with pytest.raises(ValueError, match=r"no outcome 'failure'.*declare failures with failure="):
        solve_constrained(merged, "e", {"P(failure)": 0.1})


def test_frozen_lake_8x8_done_when():
    """FrozenLake 8x8 slippery: the holes' probability of the least-steps policy is the one
    computed from env.unwrapped.P alone, simulate agrees, and P(hole) <= 0.05 is solved exactly."""
    gym = pytest.importorskip("gymnasium")
    env = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    ssp = ssprisk.from_gymnasium(env, failure="auto")
    policy = ssprisk.solve(ssp, "e").policy  # the least expected steps (falling in is free)
    # the hole probability by a dense solve on gymnasium's own table, no ssprisk involved
    P, desc = env.unwrapped.P, env.unwrapped.desc.ravel()
    n = len(P)
    Q, b = np.zeros((n, n)), np.zeros(n)
    for s in range(n):
        if desc[s] in (b"H", b"G"):
            continue
        for p, s2, _r, term in P[s][int(policy[s])]:
            if term:
                b[s] += p * (desc[s2] == b"H")
            else:
                Q[s, s2] += p
    open_ = np.array([c not in (b"H", b"G") for c in desc])
    x = np.zeros(n)
    x[open_] = np.linalg.solve(np.eye(open_.sum()) - Q[np.ix_(open_, open_)], b[open_])
    exact = ssprisk.outcome_probabilities(ssp, policy)
    assert exact.at_start["failure"] == pytest.approx(x[0], abs=1e-12) and exact.error_bound < 1e-9
    mc = ssprisk.simulate(ssp, policy, runs=2000, seed=7)
    lo, hi = mc.rate_ci["failure"]
    assert lo <= x[0] <= hi
    # the constrained optimum against the reference dual (which pays 1 on every step, the last one too)
    ref = lagrangian_dual(frozenlake_model("8x8"), 0.05)
    sol = solve_constrained(ssp, "e", {"P(failure)": 0.05})
    assert sol.status == "optimal" and sol.value == pytest.approx(ref.value - 0.95, rel=1e-9)
    assert sol.outcomes["failure"] == pytest.approx(0.05, abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_pareto_vertices_lie_on_the_brute_force_envelope(seed):
    model = random_model(seed, outcome_costs=False)
    ssp = to_ssp(model)
    assert brute_force(model, 1.0).feasible  # the random models have a proper policy
    front = ssprisk.pareto(ssp, "e", "P(failure)")
    assert np.all(np.diff(front.G) > 0) and np.all(np.diff(front.F) < 0)  # safer costs more
    assert np.all(np.diff(front.multipliers) <= 1e-9 * max(1.0, float(front.multipliers.max(initial=0))))  # convex
    for g, f in zip(front.G, front.F, strict=True):  # every vertex is the optimum at its own bound
        assert brute_force(model, float(g) + 1e-12).value == pytest.approx(f, rel=1e-8, abs=1e-10)
    mids = (front.G[:-1] + front.G[1:]) / 2 if front.G.size > 1 else front.G
    for d in [*mids, front.G[0] - 1e-3, 1.0]:  # between vertices the curve is linear; below the least, inf
        ref = brute_force(model, float(d))
        assert front.value_at(d) == (pytest.approx(ref.value, rel=1e-8, abs=1e-10) if ref.feasible else np.inf)
