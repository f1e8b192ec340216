"""Edge cases of constrained planning found in review: policies whose episodes may never end,
states without a proper policy, terminal starts, bounds written at the least value, a CVaR
objective over a long cost range. Each against a closed form or a second method."""

import numpy as np
import pytest

import ssprisk
from ssprisk import SSP, InfeasibleError, solve_constrained
from ssprisk.operators.additive import evaluate_linear

DOCK = [("home", "dash", "dock", 0.8, 1.0), ("home", "dash", "crash", 0.2, 1.0), ("home", "crawl", "dock", 1.0, 4.0)]

# from s0 half the runs reach x, where a free cycle x <-> y can hold them forever; z is the docking choice
TRAP = [("s0", "go", "x", 0.5, 0.0), ("s0", "go", "z", 0.5, 0.0),
        ("x", "toY", "y", 1.0, 0.0), ("x", "exitX", "goal", 0.8, 1.0), ("x", "exitX", "crash", 0.2, 1.0),
        ("z", "risky", "goal", 0.8, 1.0), ("z", "risky", "crash", 0.2, 1.0), ("z", "safe", "goal", 1.0, 4.0),
        ("y", "toX", "x", 1.0, 0.0), ("y", "exitY", "goal", 1.0, 4.0)]  # fmt: skip


def _one_hot(ssp: SSP, choice: dict) -> np.ndarray:
    pi = np.zeros((ssp.n_states, ssp.n_actions))
    for s in range(ssp.n_states):
        a = choice.get(ssp.state_labels[s])
        pi[s, ssp.action_index(a) if a is not None else int(np.argmax(ssp.available[s]))] = 1.0
    return pi


def test_a_chain_that_can_be_held_forever_is_not_proper():
    ssp = SSP.from_transitions(TRAP, start="s0", goal="goal", failure="crash")
    held = _one_hot(ssp, {"s0": "go", "x": "toY", "y": "toX", "z": "safe"})
    ev = evaluate_linear(ssp, held, [ssp.cost])
    assert not ev.proper[ssp.state_index("s0")] and not ev.proper[ssp.state_index("x")]
    assert ev.proper[ssp.state_index("z")] and ev.values[0, ssp.state_index("z")] == 4.0
    assert np.isnan(ev.values[0, ssp.state_index("s0")])
    assert ssprisk.outcome_probabilities(ssp, held).never_at_start == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("method", ["auto", "lagrangian", "lp"])
def test_the_constrained_optimum_never_uses_a_cycle_that_can_last_forever(method):
    # closed form: at x and at z the risky exit costs 1 and crashes w.p. 0.2, the safe one costs 4 (at x
    # through y). Taking the risky exit w.p. q_x at x and q_z at z: P(crash) = 0.1 (q_x + q_z) <= 0.05 and
    # E = 0.5 (4 - 3 q_x) + 0.5 (4 - 3 q_z) = 4 - 1.5 (q_x + q_z) = 3.25 at the bound
    ssp = SSP.from_transitions(TRAP, start="s0", goal="goal", failure="crash")
    sol = solve_constrained(ssp, "e", {"P(failure)": 0.05}, method=method)
    assert sol.status == "optimal" and sol.value == pytest.approx(3.25, rel=1e-9)
    assert sol.dual_bound <= sol.value * (1 + 1e-12)
    ends = ssprisk.outcome_probabilities(ssp, sol.policy)
    assert ends.never_at_start <= 1e-12 and ends.at_start["failure"] <= 0.05 + 1e-9
    assert ssprisk.pareto(ssp).value_at(0.05) == pytest.approx(3.25, rel=1e-9)


def test_a_cvar_bound_on_a_model_with_a_free_cycle_agrees_across_methods():
    rows = [r if r[2] != "crash" else (*r[:4], 6.0) for r in TRAP]  # a crash costs 6
    ssp = SSP.from_transitions(rows, start="s0", goal="goal", failure="crash")
    auto = solve_constrained(ssp, "e", {"cvar:0.2": 4.0})
    lp = solve_constrained(ssp, "e", {"cvar:0.2": 4.0}, method="lp")
    assert auto.status == lp.status == "optimal" and auto.value == pytest.approx(lp.value, rel=1e-9)
    assert ssprisk.evaluate_static(ssp, "cvar:0.2", auto.policy).value <= 4.0 * (1 + 1e-9)


def test_states_without_a_proper_policy_are_ignored_and_a_start_there_is_infeasible():
    rows = [*DOCK, ("home", "jump", "pit", 1.0, 0.0), ("pit", "stay", "pit", 1.0, 0.0)]
    ssp = SSP.from_transitions(rows, start="home", goal="dock", failure="crash")
    for method in ("lagrangian", "lp"):  # 1/4 * 1 + 3/4 * 4: the pit changes nothing from home
        assert solve_constrained(ssp, "e", {"P(failure)": 0.05}, method=method).value == pytest.approx(3.25)
    assert solve_constrained(ssp, "e", {"cvar:0.5": 4.0}).value == pytest.approx(1.0)
    assert ssprisk.pareto(ssp).F.tolist() == pytest.approx([4.0, 1.0])
    pit = ssp.with_start("pit")
    with pytest.raises(InfeasibleError, match="no proper policy"):
        solve_constrained(pit, "e", {"P(failure)": 0.05})
    assert solve_constrained(pit, "e", {"P(failure)": 0.05}, on_failure="return").status == "infeasible"
    with pytest.raises(InfeasibleError, match="no proper policy"):
        ssprisk.pareto(pit)
    with pytest.raises(ValueError, match="start 'dock' is terminal"):
        solve_constrained(ssp.with_start("dock"), "e", {"P(failure)": 0.05}, method="lp")


def test_a_bound_written_at_the_least_value_is_met():
    # three legs, the safest choices fail w.p. 1 - 0.9 * 0.93 * 0.97 = 0.18811: the bound as a literal
    rows = [("a", "risky", "b", 0.9, 1.0), ("a", "risky", "F", 0.1, 1.0), ("a", "slow", "b", 0.7, 3.0),
            ("a", "slow", "F", 0.3, 3.0), ("b", "risky", "c", 0.9, 1.0), ("b", "risky", "F", 0.1, 1.0),
            ("b", "slow", "c", 0.93, 5.0), ("b", "slow", "F", 0.07, 5.0), ("c", "go", "G", 0.97, 1.0),
            ("c", "go", "F", 0.03, 1.0)]  # fmt: skip
    ssp = SSP.from_transitions(rows, start="a", goal="G", failure="F")
    cost = 1 + 0.9 * (5 + 0.93 * 1)  # risky, then slow, then go
    for method in ("auto", "lagrangian", "lp"):
        sol = solve_constrained(ssp, "e", {"P(failure)": 0.18811}, method=method)
        assert sol.status == "optimal" and sol.value == pytest.approx(cost, rel=1e-12)
    with pytest.raises(InfeasibleError, match="certified"):
        solve_constrained(ssp, "e", {"P(failure)": 0.188})


def test_var_at_tail_mass_one_is_the_least_cost_not_the_mean():
    ssp = SSP.from_transitions([("s", "a", "g", 0.5, 1.0), ("s", "a", "g", 0.5, 2.0)], start="s", goal="g")
    assert ssprisk.evaluate_static(ssp, "var:1.0", [0, 0]).value == 1.0 == ssprisk.solve_static(ssp, "var:1.0").value
    assert ssprisk.evaluate_static(ssp, "cvar:1.0", [0, 0]).value == 1.5


def test_a_cvar_objective_over_a_long_cost_range_is_exact():
    # dash costs 1 and crashes w.p. 0.2; crawl costs 400. P(crash) <= 0.15 allows dashing w.p. 3/4:
    # C = 1 w.p. 3/4, 400 w.p. 1/4, so CVaR_0.3 = (0.25 * 400 + 0.05 * 1) / 0.3
    rows = [
        ("home", "dash", "dock", 0.8, 1.0),
        ("home", "dash", "crash", 0.2, 1.0),
        ("home", "crawl", "dock", 1.0, 400.0),
    ]
    ssp = SSP.from_transitions(rows, start="home", goal="dock", failure="crash")
    sol = solve_constrained(ssp, "cvar:0.3", {"P(failure)": 0.15})
    assert sol.status == "optimal" and sol.value == pytest.approx((0.25 * 400 + 0.05) / 0.3, rel=1e-9)
    with pytest.raises(ValueError, match=r"budget levels.*max_levels=100"):
        solve_constrained(ssp, "cvar:0.3", {"P(failure)": 0.15}, max_levels=100)


def test_second_costs_with_outcome_costs_are_checked():
    ssp = SSP.from_transitions(DOCK, start="home", goal="dock", failure="crash")
    energy = np.ones((ssp.n_states, ssp.n_actions))
    with pytest.raises(ValueError, match=r"outcome costs of 'e\[energy\]'.*shape \(3, 2, 2\)"):
        solve_constrained(ssp, "e", {"e[energy]": 2.0}, costs={"energy": (energy, np.ones(3))})
    with pytest.raises(ValueError, match=r"constraint 'cvar:0\.0': CVaR: the tail mass"):
        solve_constrained(ssp, "e", {"cvar:0.0": 2.0})


# from home: crash (P = 1, cost 1), get lost (P = 1, cost 1), or dock (cost 10). Each bound alone can be met
# (P(crash) <= 0.2: get lost; e <= 5: crash), but docking w.p. w gives P(crash) + P(lost) = 1 - w <= 0.4
# only for w >= 0.6, and then e = 1 + 9 w >= 6.4 > 5: infeasible jointly, which no single bound shows
JOINT = [("home", "crash", "wall", 1.0, 1.0), ("home", "wander", "lost", 1.0, 1.0), ("home", "dock", "dock", 1.0, 10.0)]


def test_joint_infeasibility_is_certified_by_farkas_weights():
    ssp = SSP.from_transitions(JOINT, start="home", goal="dock", failure="wall", outcomes={"lost": ["lost"]})
    bounds = {"P(failure)": 0.2, "P(lost)": 0.2, "e": 5.0}
    for spec, bound in bounds.items():  # each alone: optimal
        assert solve_constrained(ssp, "e", {spec: bound}, method="lp").status == "optimal"
    sol = solve_constrained(ssp, "e", bounds, on_failure="return")
    assert sol.status == "infeasible" and "jointly (with weights" in sol.message and "certified" in sol.message
    assert all(r.least <= r.bound and not r.holds for r in sol.constraints)
    with pytest.raises(InfeasibleError, match="jointly"):
        solve_constrained(ssp, "e", bounds)
    # at e <= 6.4 the bounds meet at one policy (dock w.p. 0.6): feasible, the least cost 6.4
    sol = solve_constrained(ssp, "e", {**bounds, "e": 6.4 + 1e-9}, method="lp")
    assert sol.status == "optimal" and sol.value == pytest.approx(6.4, rel=1e-8)
    assert all(r.holds for r in sol.constraints)


def test_a_row_holds_only_when_its_certified_upper_end_is_within_the_bound():
    ssp = SSP.from_transitions(DOCK, start="home", goal="dock", failure="crash")
    sol = solve_constrained(ssp, "e", {"P(failure)": 0.05})
    (row,) = sol.constraints
    assert row.holds and row.active and row.value + row.error <= 0.05 + 1e-8


@pytest.mark.parametrize(("bound", "holds"), [(0.1, False), (0.2 - 1e-6, False), (0.2, True), (0.3, True)])
def test_a_fixed_policys_row_holds_exactly_when_its_value_is_within_the_bound(bound, holds):
    from ssprisk.constrained.certify import certify_policy
    from ssprisk.constrained.functionals import expected_cost, parse_constraints

    ssp = SSP.from_transitions(DOCK, start="home", goal="dock", failure="crash")
    dash = _one_hot(ssp, {"home": "dash"})  # P(crash) = 0.2 exactly
    (con,) = parse_constraints(ssp, {"P(failure)": bound}, None)
    _, _, (row,), _ = certify_policy(ssp, dash, expected_cost(ssp), [con], 1e-8)
    assert row.value == pytest.approx(0.2, abs=1e-15) and row.holds is holds


def test_auto_falls_back_to_the_lagrangian_from_its_own_start_when_highs_fails(monkeypatch):
    import ssprisk.constrained.methods as methods
    from ssprisk.errors import SolverError

    ssp = SSP.from_transitions(DOCK, start="home", goal="dock", failure="crash")
    lagrangian = solve_constrained(ssp, "e", {"P(failure)": 0.05}, method="lagrangian")

    def broken(*args, **kwargs):
        raise SolverError("HiGHS failed (simulated)")

    monkeypatch.setattr(methods, "solve_lp", broken)
    auto = solve_constrained(ssp, "e", {"P(failure)": 0.05})
    assert auto.status == "optimal" and auto.method == "lagrangian"
    assert auto.value == pytest.approx(lagrangian.value, rel=1e-12)  # 1/4 dash, 3/4 crawl: 3.25
    assert auto.stats.solves == lagrangian.stats.solves  # the solve at multiplier 0 is done once and counted
