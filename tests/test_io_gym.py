"""Tests of ssprisk.io.from_gymnasium on the toy-text environments, against an independent
value iteration on gymnasium's own transition table."""

import numpy as np
import pytest

import ssprisk
from ssprisk import CVaR, Expectation, solve
from ssprisk.io import from_gymnasium

gym = pytest.importorskip("gymnasium")

ENVS = [
    ("FrozenLake-v1", {"map_name": "4x4", "is_slippery": True}),
    ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": True}),
    ("CliffWalking-v1", {"is_slippery": True}),
    ("CliffWalking-v1", {}),
    ("Taxi-v4", {}),
]


def gym_value_iteration(env, shift, sweeps=200_000, tol=1e-12):
    """min over policies of E[sum of (shift - r)] until termination, by plain value iteration on P."""
    P = env.unwrapped.P
    S = len(P)
    J = np.zeros(S)
    for _ in range(sweeps):
        new = np.array([
            min(sum(p * (shift - r + (0.0 if term else J[s2])) for p, s2, r, term in P[s][a]) for a in P[s])
            for s in range(S)
        ])  # fmt: skip
        if np.abs(new - J).max() <= tol * max(1.0, np.abs(new).max()):
            return new
        J = new
    raise AssertionError("reference value iteration did not converge")


@pytest.mark.parametrize(("name", "kwargs"), ENVS, ids=[f"{n}{k}" for n, k in ENVS])
def test_expectation_equals_value_iteration_on_gymnasiums_rewards(name, kwargs):
    env = gym.make(name, **kwargs)
    ssp = from_gymnasium(env)
    rewards = [r for outs in env.unwrapped.P.values() for t in outs.values() for (_, _, r, _) in t]
    shift = max(0.0, max(rewards))
    ref = gym_value_iteration(env, shift)
    sol = solve(ssp, Expectation())  # the free steps into the goal get the horizon form of the bound
    assert sol.status == ssprisk.status.OPTIMAL and sol.stats.error_bound <= 1e-8
    n = len(env.unwrapped.P)
    assert ssp.state_labels[:n] == tuple(range(n))
    np.testing.assert_allclose(sol.J[:n], ref, rtol=1e-8, atol=1e-8)


def test_cliff_cost_stays_on_the_step_that_falls():
    """Deterministic CliffWalking: the shortest safe path is 13 steps (cost 13) for every measure;
    the cliff's -100 is an outcome cost, not folded into an expected cost per (state, action)."""
    ssp = from_gymnasium(gym.make("CliffWalking-v1"))
    assert ssp.max_cost == 100.0  # the deterministic fall costs 100 on its (state, action)
    slippery = from_gymnasium(gym.make("CliffWalking-v1", is_slippery=True))
    assert slippery.outcome_cost.max() == 99.0  # a slip into the cliff costs 99 more than a step
    for risk in (Expectation(), CVaR(0.3), ssprisk.EVaR(0.3)):
        assert solve(ssp, risk).value_at() == pytest.approx(13.0)


def test_bad_environment_and_shift():
    with pytest.raises(TypeError, match=r"unwrapped\.P"):
        from_gymnasium(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="negative costs"):
        from_gymnasium(gym.make("FrozenLake-v1"), shift=0.0)
