"""Tests of the PRISM/Storm importers (io.py) against Storm's own model checker, and of
variable action sets. Storm's values are computed in exact (rational) arithmetic."""

from pathlib import Path

import numpy as np
import pytest

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, solve, status
from ssprisk.io.storm import from_prism, from_storm

stormpy = pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")

DATA = Path(__file__).parent / "data"


def storm_rmin(path, *, constants="", reward="", target="goal"):
    """Storm's exact Rmin=? [F target] at every state (inf where infinite)."""
    prog = stormpy.parse_prism_program(str(path))
    if constants:
        prog, _ = stormpy.instantiate_constants(prog, constants)
    which = f'{{"{reward}"}}' if reward else ""
    props = stormpy.parse_properties(f'R{which}min=? [F "{target}"]', prog)
    model = stormpy.build_model[stormpy.Rational](prog, props)
    values = stormpy.model_checking(model, props[0]).get_value_vector()
    return model, np.array([np.inf if str(v) == "inf" else float(v) for v in values])


MODELS = [
    ("coin2-2", files.prism_mdp_coin_2_2, "", "steps", "finished"),
    ("maze", files.prism_mdp_maze, "", "", "goal"),
    ("maze_multigoal", files.prism_mdp_maze_multigoal, "", "", "goal"),
    ("slipgrid", files.prism_mdp_slipgrid, "", "", "goal"),
    ("firewire", files.prism_mdp_firewire, "delay=3,fast=0.5", "time", "elected"),
    ("dead_end", DATA / "dead_end.nm", "", "cost", "goal"),
]


@pytest.mark.parametrize(("name", "path", "constants", "reward", "target"), MODELS, ids=[m[0] for m in MODELS])
def test_expectation_equals_storms_rmin(name, path, constants, reward, target):
    _, ref = storm_rmin(path, constants=constants, reward=reward, target=target)
    ssp = from_prism(path, constants=constants, reward=reward or None, target=target)
    assert ssp.n_states == ref.size
    for method in ("newton", "pi", "vi"):
        sol = solve(ssp, Expectation(), method=method, tol=1e-10, on_failure="return")
        assert np.array_equal(np.isinf(sol.J), np.isinf(ref)), name  # infinite exactly where Storm says so
        assert sol.status in (status.OPTIMAL, status.ILL_POSED), (method, sol.message)  # certified, zero rewards too
        fin = np.isfinite(ref)
        np.testing.assert_allclose(sol.J[fin], ref[fin], rtol=1e-9, atol=1e-12)
        assert np.all(ssp.available[np.arange(ssp.n_states), sol.policy])  # never a missing action


def test_readme_example():
    ssp = from_prism(files.prism_mdp_coin_2_2, reward="steps", target="finished")
    assert solve(ssp, "e").value_at() == pytest.approx(48.0, rel=1e-12)
    assert solve(ssp, "cvar:0.7").value_at() > 48.0
    # zero-reward choices: Storm's 138.25, certified relative to max(|J|, 1) by the free-run bound
    fw = from_prism(files.prism_mdp_firewire, constants="delay=3,fast=0.5", reward="time", target="elected")
    sol = solve(fw, "e")
    assert sol.status == ssprisk.status.OPTIMAL and "max(|J|, 1)" in sol.message
    assert sol.value_at() == pytest.approx(138.25, rel=1e-12)


def test_from_storm_takes_a_built_model():
    model, ref = storm_rmin(files.prism_mdp_coin_2_2, reward="steps", target="finished")
    ssp = from_storm(model, target="finished")
    assert solve(ssp, Expectation()).value_at() == pytest.approx(ref[ssp.start], rel=1e-12)


def test_variable_action_sets_are_respected():
    ssp = from_prism(DATA / "dead_end.nm", target="goal")
    assert ssp.available.sum() == 6 and not ssp.available[ssp.goal, 1]
    with pytest.raises(ValueError, match="not available in state"):
        ssp.check_policy(np.ones(ssp.n_states, dtype=int))
    with pytest.raises(ssprisk.IllPosedError, match="cannot reach the goal under any policy"):
        solve(ssp, CVaR(0.5))
    Q = ssprisk.operators.q_values(ssp, Expectation(), np.zeros(ssp.n_states))
    assert np.isinf(Q[~ssp.available & ~ssp.is_goal[:, None]]).all()


def test_consensus_k16_certified_or_honest(tmp_path):
    """The consensus protocol (coin2, K=16; 2,064 states): E = 3072 exactly; nested CVaR_0.7 is
    3.6140072415952812e13 (the value computed in rational arithmetic in an earlier check; a
    40-digit evaluation of the policy returned here, with the measure's eps = fl(0.7), gives
    3.61400724159530525e13 and no improving action, 6.7e-15 above it). Beyond what float64
    residuals certify: the refined certification (residuals in difference form and
    double-double) certifies Newton's answer to 1e-8; policy iteration ends within 1e-6 of the
    value too, honestly bounded. EVaR_0.7's worst-case chain is so nearly improper (about 1e17
    expected steps) that its worst-case systems are singular to working precision: no value is
    certified, and the status says so ('overflow' or 'max_iter')."""
    src = Path(files.prism_mdp_coin_2_2).read_text().replace("const int K=2;", "const int K=16;")
    path = tmp_path / "coin2-16.nm"
    path.write_text(src)
    ssp = from_prism(path, target="finished")
    assert ssp.n_states == 2064
    e = solve(ssp, Expectation())
    assert e.converged and e.value_at() == pytest.approx(3072.0, rel=1e-10)
    exact = 3.6140072415952812e13
    newton = solve(ssp, CVaR(0.7))  # certified, or this raises
    assert newton.status == status.OPTIMAL and newton.stats.error_bound <= 1e-8
    for method in ("newton", "pi"):
        c = solve(ssp, CVaR(0.7), method=method, on_failure="return")
        assert abs(c.value_at() - exact) <= 1e-6 * exact  # the target (it was 5.8e-4 off)
        # within its bound, allowing the reference's own 6.7e-15
        assert abs(c.value_at() - exact) <= (c.stats.error_bound + 1e-14) * c.value_at()
        ev = solve(ssp, EVaR(0.7), method=method, on_failure="return")
        assert ev.status in (status.OVERFLOW, status.MAX_ITER) and not ev.converged
        assert ev.value_at() >= e.value_at()
        with pytest.raises(ssprisk.ConvergenceError):
            solve(ssp, EVaR(0.7), method=method)
        assert np.count_nonzero(ev.J[~ssp.is_goal] == 0) == 0  # no state claims a zero value


def test_importer_errors_are_clear(tmp_path):
    with pytest.raises(ssprisk.InvalidSSPError, match="no label 'nowhere'"):
        from_prism(files.prism_mdp_coin_2_2, target="nowhere")
    with pytest.raises(ssprisk.InvalidSSPError, match="undefined constants"):
        from_prism(files.prism_mdp_firewire, target="elected", reward="time")
    with pytest.raises(ssprisk.InvalidSSPError, match="name the reward model"):
        from_prism(files.prism_mdp_firewire, constants="delay=3,fast=0.5", target="elected")
    with pytest.raises(ssprisk.InvalidSSPError, match="cannot set constants"):
        from_prism(files.prism_mdp_coin_2_2, constants="K=16", target="finished")  # K is defined in the file
    with pytest.raises(FileNotFoundError, match="no PRISM file"):
        from_prism(tmp_path / "missing.nm")


def test_a_target_expression_is_the_label_it_spells():
    """The benchmark suite's WLAN properties name their target by an expression, not a label."""
    path = Path(files.prism_mdp_coin_2_2).parent / "csma2_2.nm"
    by_label = from_prism(path, reward="time", target="all_delivered")
    by_expression = from_prism(path, reward="time", target="s1=4 & s2=4")  # the label's definition
    assert np.array_equal(by_label.is_goal, by_expression.is_goal) and by_label.is_goal.any()
    assert np.array_equal(by_label.prob, by_expression.prob) and np.array_equal(by_label.cost, by_expression.cost)
    with pytest.raises(ssprisk.InvalidSSPError, match="not a PRISM expression"):
        from_prism(path, reward="time", target="s1 = = 4")


@pytest.mark.parametrize("name", ["rover", "coin2-2", "maze"])
def test_drn_export_is_read_back_by_storm_with_the_same_values(name, tmp_path):
    from ssprisk.io.storm import to_drn
    from ssprisk.rover.grid import paper_grid

    paths = {m[0]: m[1] for m in MODELS}
    target = "finished" if name == "coin2-2" else "goal"
    ssp = paper_grid(10, 10).ssp if name == "rover" else from_prism(paths[name], target=target)
    model = stormpy.build_model_from_drn(str(to_drn(ssp, tmp_path / "m.drn")))
    back = from_storm(model, target="goal", reward="cost")
    assert back.n_states == ssp.n_states and back.start == ssp.start
    assert np.array_equal(back.is_goal, ssp.is_goal)
    prop = stormpy.parse_properties('R{"cost"}min=? [F "goal"]')[0]
    env = stormpy.Environment()
    env.solver().force_soundness = True
    env.solver().min_max().precision = stormpy.Rational(1e-12)
    ref = np.array(stormpy.model_checking(model, prop, environment=env).get_value_vector())
    ours = solve(ssp, Expectation(), on_failure="return").J  # maze has zero costs: certified by the free-run bound
    again = solve(back, Expectation(), on_failure="return").J
    assert np.allclose(ours, ref, rtol=1e-9, atol=0) and np.allclose(again, ours, rtol=1e-12, atol=0)


def test_consensus_coin4_policy_iteration_stops_when_improvements_gain_nothing():
    """coin4 with K=4 (43,136 states) under CVaR_0.7: values of 1.55e7. Policy improvements
    end up flipping between policies whose values agree to 4e-10 relative (the evaluations'
    accuracy) and used to run all 200 improvements into 'max_iter' (about 12 s). Now the
    iteration stops, and the refined certification (residuals in difference form) certifies
    the answer. It is checked against Newton's answer (an independent run) and the robust
    certificate's bound."""
    ssp = from_prism(Path(__file__).parent / "data" / "consensus_coin4.nm", constants="K=4", target="finished")
    assert ssp.n_states == 43136
    sols = {m: solve(ssp, CVaR(0.7), method=m, on_failure="return") for m in ("pi", "newton")}
    for sol in sols.values():
        assert sol.status == status.OPTIMAL and sol.stats.error_bound <= 1e-8
    pi, nt = sols["pi"], sols["newton"]
    assert pi.n_iter < 50 and "improvements below tol" in pi.message
    gap = np.abs(pi.J - nt.J)[~ssp.is_goal]
    assert np.all(gap <= (pi.stats.error_bound + nt.stats.error_bound) * np.maximum(pi.J, nt.J)[~ssp.is_goal])
    cert = ssprisk.robust_certificate(ssp, CVaR(0.7))
    assert cert.bound >= pi.J.max() * (1 - pi.stats.error_bound)
