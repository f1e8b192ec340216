"""Ragged storage (``SSP(storage="ragged")``) against the padded layout it replaces.

Every public view of the kernel must be the same array whichever way the SSP stores it, and
every solver, certificate and graph routine must give the same answer: the ragged storage
only changes where the transitions live, never a value.
"""

import pickle

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import ssprisk
from ssprisk import SSP
from ssprisk.model.atoms import RaggedAtoms, worth_bucketing
from ssprisk.operators.bellman import block_edges, policy_rows, q_values, risk_values
from ssprisk.operators.graph import robust_attractor, shortest_path_policy, zero_cost_trap
from ssprisk.operators.linalg import edge_system, restricted_system
from ssprisk.rover.grid import RoverGrid

RISKS = [ssprisk.Expectation(), ssprisk.CVaR(0.4), ssprisk.EVaR(0.6)]


def random_model(seed: int, *, outcome=False, missing=False, free=False):
    """Padded arrays of a random SSP whose pairs have 1 to K successors (unsorted, some
    duplicated, padding anywhere), goal = the last state."""
    rng = np.random.default_rng(seed)
    S, A, K = int(rng.integers(3, 14)), int(rng.integers(1, 4)), int(rng.integers(3, 13))
    succ = rng.integers(0, S, size=(S, A, K))
    prob = rng.random((S, A, K)) * (rng.random((S, A, K)) < 0.3)
    prob[..., int(rng.integers(K))] += 0.1  # at least one outcome per pair
    prob[0, 0, :] = 1.0  # one wide pair, so the others are padded
    prob /= prob.sum(axis=-1, keepdims=True)
    cost = rng.uniform(0.5, 2.0, size=(S, A)) * (rng.random((S, A)) > (0.4 if free else 0.0))
    g = S - 1
    succ[g], prob[g], cost[g] = g, 0.0, 0.0
    prob[g, :, 0] = 1.0
    tc = np.where(rng.random((S, A, K)) < 0.3, rng.uniform(0, 3, (S, A, K)), 0.0) if outcome else None
    if tc is not None:
        tc[g] = 0.0
    available = None
    if missing:
        available = rng.random((S, A)) < 0.7
        available[:, 0] = True
    return dict(succ=succ, prob=prob, cost=cost, goal=g, start=0, available=available, outcome_cost=tc)


def pair(seed, **kw):
    model = random_model(seed, **kw)
    return SSP(**model, storage="padded"), SSP(**model, storage="ragged")


def same(a, b):
    if a is None or b is None:
        assert a is None and b is None
        return
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.booleans(), st.booleans())
def test_every_view_of_the_kernel_is_the_padded_one(seed, outcome, missing):
    P, R = pair(seed, outcome=outcome, missing=missing)
    assert (P.storage, R.storage) == ("padded", "ragged")
    S, A = P.n_states, P.n_actions
    assert (R.n_states, R.n_actions, R.n_successors) == (S, A, P.n_successors)
    for name in ("succ", "prob", "outcome_cost", "atom_widths", "cost", "available", "step_cost_min",
                 "step_cost_min_nongoal", "reverse_pairs"):  # fmt: skip
        a, b = getattr(P, name), getattr(R, name)
        for x, y in zip(a, b, strict=True) if isinstance(a, tuple) else [(a, b)]:
            same(x, y)
    assert P.max_cost == R.max_cost
    for x, y in zip(P.atoms_first, R.atoms_first, strict=True):
        same(x, y)
    same(P.outcome_cost_first, R.outcome_cost_first)
    for x, y in zip(P.positive_atoms(), R.positive_atoms(), strict=True):
        same(x, y)
    rng = np.random.default_rng(seed)
    pol = np.array([rng.choice(np.flatnonzero(P.available[s])) for s in range(S)])
    for trim in (False, True):
        for x, y in zip(P.policy_kernel(pol, trim=trim), R.policy_kernel(pol, trim=trim), strict=True):
            same(x, y)
        same(P.policy_outcome_cost(pol, trim=trim), R.policy_outcome_cost(pol, trim=trim))
    assert P.policy_width(pol) == R.policy_width(pol)
    same(P.transition_matrix(pol).toarray(), R.transition_matrix(pol).toarray())
    for x, y in zip(P.to_dense(), R.to_dense(), strict=True):
        same(x, y)
    for x, y in zip(P.to_sparse(), R.to_sparse(), strict=True):
        same(x.toarray(), y.toarray())
    pairs = rng.permutation(S * A)[: int(rng.integers(1, S * A + 1))]
    for w in (None, P.n_successors):
        for x, y in zip(
            P.pair_rows(pairs, w, outcome_costs=True), R.pair_rows(pairs, w, outcome_costs=True), strict=True
        ):
            same(x, y)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10**6), st.booleans())
def test_the_atom_blocks_hold_the_padded_atoms(seed, outcome):
    """Both storages' blocks cover each pair once, and hold the padded layout's first atoms."""
    P, R = pair(seed, outcome=outcome)
    K = P.n_successors
    flat = [a.reshape(K, -1) for a in (*P.atoms_first, *([P.outcome_cost_first] if outcome else []))]
    rng = np.random.default_rng(seed)
    for pairs in (np.arange(P.n_states * P.n_actions), rng.permutation(P.n_states * P.n_actions)[:5]):
        for ssp in (P, R):
            seen = np.zeros(pairs.size, int)
            for slots, succT, probT, tcT in ssp.pair_atoms(pairs, outcome_costs=True):
                seen[slots] += 1
                w = succT.shape[0]
                same(succT, flat[0][:w, pairs[slots]])
                same(probT, flat[1][:w, pairs[slots]])
                same(tcT, flat[2][:w, pairs[slots]] if outcome else None)
                assert np.all(flat[1][w:, pairs[slots]] == 0)  # nothing left out
            assert np.all(seen == 1)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("risk", RISKS, ids=repr)
def test_solvers_answer_the_same_on_both_storages(seed, risk):
    P, R = pair(seed, outcome=seed % 2 == 1, missing=seed % 3 == 2)
    for method in ("newton", "pi", "vi"):
        a, b = (ssprisk.solve(m, risk, method=method, on_failure="return") for m in (P, R))
        assert a.status == b.status
        finite = np.isfinite(a.J)
        same(finite, np.isfinite(b.J))
        np.testing.assert_allclose(b.J[finite], a.J[finite], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_graph_routines_and_operators_agree_on_both_storages(seed):
    P, R = pair(seed, outcome=seed % 2 == 0, missing=seed % 4 == 1, free=True)
    J = np.random.default_rng(seed).uniform(0, 5, P.n_states)
    J[P.is_goal] = 0.0
    same(zero_cost_trap(P), zero_cost_trap(R))
    same(shortest_path_policy(P), shortest_path_policy(R))
    for risk in RISKS:
        a, b = robust_attractor(P, risk, mode="some"), robust_attractor(R, risk, mode="some")
        same(a.layer_of, b.layer_of)
        np.testing.assert_allclose(risk_values(R, risk, J), risk_values(P, risk, J), rtol=1e-12, atol=1e-12)
        states = np.array([0, P.n_states - 1])
        np.testing.assert_allclose(risk_values(R, risk, J, states=states), risk_values(P, risk, J, states=states),
                                   rtol=1e-12, atol=1e-12)  # fmt: skip
        # the states' rows (their own path) against the same rows of every pair's values
        np.testing.assert_allclose(risk_values(P, risk, J, states=states), risk_values(P, risk, J)[states],
                                   rtol=1e-12, atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(q_values(R, risk, J), q_values(P, risk, J), rtol=1e-12, atol=1e-12)
        ca, cb = (ssprisk.robust_certificate(m, risk, all_policies=True) for m in (P, R))
        da, db = ssprisk.robust_certificate(P, risk), ssprisk.robust_certificate(R, risk)
        assert da.bound_method == db.bound_method and da.bound == pytest.approx(db.bound, rel=1e-12)
        assert (ca.finite, ca.all_policies_finite, ca.tau) == (cb.finite, cb.all_policies_finite, cb.tau)
        same(ca.finite_states, cb.finite_states)
        same(ca.traps, cb.traps)
        assert ca.bound == pytest.approx(cb.bound, rel=1e-12)


def test_auto_storage_is_ragged_exactly_where_padding_wastes_half_the_slots():
    grid = RoverGrid(6, 6, seed=0).ssp
    assert grid.storage == "padded"  # five successors nearly everywhere: the padded fast path
    P, R = pair(3)
    assert SSP(**random_model(3)).storage == "ragged"
    assert R.nbytes < P.nbytes
    with pytest.raises(ValueError, match="storage must be one of"):
        SSP(**random_model(3), storage="csr")


def csma_like(S=20_000, storage="auto"):
    """One pair of 64 successors, every other pair two: a csma-like kernel."""
    rng = np.random.default_rng(0)
    A, K = 2, 64
    succ, prob = np.zeros((S, A, K), int), np.zeros((S, A, K))
    succ[:, :, 0] = np.where(np.arange(S) % 2 == 0, S - 1, np.minimum(np.arange(S) + 1, S - 1))[:, None]
    succ[:, :, 1] = rng.integers(0, S, (S, A))
    prob[:, :, 0] = 0.7
    prob[:, :, 1] = 0.3
    succ[0, 0], prob[0, 0] = np.arange(1, K + 1), 1 / K
    succ[-1], prob[-1] = S - 1, 0.0
    prob[-1, :, 0] = 1.0
    cost = np.ones((S, A))
    cost[-1], cost[0, 1] = 0, 100  # the solvers' policies use the wide pair
    return SSP(succ, prob, cost, goal=S - 1, start=0, storage=storage)


def test_ragged_memory_is_proportional_to_the_transitions():
    """Ragged storage holds at most three times the CSR size of the kernel; padded about 40 times."""
    ssp = csma_like()
    assert ssp.storage == "ragged"
    csr = sp.csr_array(ssp.to_sparse()[0])  # one action's matrix: half of the kernel
    csr_bytes = 2 * (csr.data.nbytes + csr.indices.nbytes + csr.indptr.nbytes)
    assert ssp.nbytes <= 3 * csr_bytes
    assert csma_like(storage="padded").nbytes > 10 * csr_bytes


@pytest.mark.parametrize("outcome", [False, True])
def test_ragged_padded_views_build_only_the_parts_asked_for(outcome):
    """``RaggedAtoms.padded(parts)`` gives the full view's arrays for the parts asked for and
    None for the others, so ``SSP.succ`` does not also build ``prob`` and ``outcome_cost``."""
    padded, ragged = pair(11, outcome=outcome)
    widths = (padded.prob > 0).sum(axis=-1)  # canonical rows: the positive slots come first
    atoms = RaggedAtoms.from_padded(padded.succ, padded.prob, padded.outcome_cost, widths)
    full = atoms.padded()
    same(full[0], padded.succ)
    for i in range(3):
        part = atoms.padded(parts=(i,))
        same(part[i], full[i])
        assert all(part[j] is None for j in range(3) if j != i)
    same(ragged.succ, padded.succ)
    same(ragged.prob, padded.prob)
    same(ragged.outcome_cost, padded.outcome_cost)


def test_ragged_ssp_pickles_and_simulates():
    P, R = pair(5)
    R2 = pickle.loads(pickle.dumps(R))
    assert R2.storage == "ragged"
    same(R2.succ, P.succ)
    sol = ssprisk.solve(R2, "cvar:0.5")
    np.testing.assert_allclose(sol.J, ssprisk.solve(P, "cvar:0.5").J, rtol=1e-9)


@pytest.mark.parametrize("seed", [*range(10), "csma"])
def test_policy_rows_cover_each_state_once_with_its_trimmed_row(seed):
    if seed == "csma":
        P, R = csma_like(300, "padded"), csma_like(300, "ragged")
    else:
        P, R = pair(seed, outcome=seed % 2 == 0)
    rng = np.random.default_rng(0 if seed == "csma" else seed)
    pol = rng.integers(P.n_actions, size=P.n_states)
    pol[0] = 0  # the wide pair: a ragged SSP groups the policy's rows by width if that saves half
    succ, prob = P.policy_kernel(pol, trim=True)
    tc = P.policy_outcome_cost(pol, trim=True)
    assert len(policy_rows(P, pol)) == 1  # padded: one block, the trimmed policy kernel
    blocks = policy_rows(R, pol)
    assert (len(blocks) > 1) == worth_bucketing(R.atom_widths[np.arange(R.n_states), pol], R.n_successors)
    assert seed != "csma" or len(blocks) > 1
    seen = np.zeros(P.n_states, int)
    for slots, s_b, p_b, tc_b in blocks:
        seen[slots] += 1
        w = s_b.shape[1]
        same(s_b, succ[slots, :w])
        same(p_b, prob[slots, :w])
        same(tc_b, None if tc is None else tc[slots, :w])
        assert np.all(prob[slots, w:] == 0)
    assert np.all(seen == 1)
    # the blocks' edges give the padded rows' linear system, entry for entry
    unknown = ~P.is_goal & (rng.random(P.n_states) < 0.8)
    idx, A = restricted_system(succ, prob, unknown)
    idx2, A2 = edge_system(*block_edges(blocks, R.n_states), unknown)
    same(idx, idx2)
    np.testing.assert_allclose(A2.toarray(), A.toarray(), rtol=0, atol=1e-15)


@pytest.mark.parametrize("risk", RISKS, ids=repr)
def test_the_policy_blocks_give_the_padded_solve_on_a_csma_like_kernel(risk):
    """The optimal policy uses the 64-successor pair, so a ragged solve's worst-case kernels and
    linear systems are built block by block (``edge_system``), the padded one's from full rows."""
    P, R = csma_like(300, "padded"), csma_like(300, "ragged")
    for method in ("newton", "pi"):
        a, b = ssprisk.solve(P, risk, method=method), ssprisk.solve(R, risk, method=method)
        assert a.status == b.status == "optimal"
        assert a.policy[0] == b.policy[0] == 0
        np.testing.assert_allclose(b.J, a.J, rtol=1e-10)
        same(a.policy, b.policy)


def as_csr_rows(model: dict, rng, shuffle=True):
    """The padded arrays of ``random_model`` as CSR rows of choices (the available actions of
    each state in order), with the entries of each row shuffled and some duplicated or zero."""
    S, A, _ = model["succ"].shape
    av = np.ones((S, A), bool) if model["available"] is None else model["available"]
    tc = model["outcome_cost"]
    indptr, indices, data, cost, out, groups = [0], [], [], [], [], [0]
    for s in range(S):
        for a in np.flatnonzero(av[s]):
            k = np.flatnonzero(model["prob"][s, a] > 0)
            k = np.concatenate([k, k[:1]]) if len(k) and rng.random() < 0.3 else k  # a duplicate entry...
            p = model["prob"][s, a, k].copy()
            if len(k) > 1 and k[-1] == k[0]:
                p[0] /= 2  # ...that splits its probability
                p[-1] = p[0]
            order = rng.permutation(len(k)) if shuffle else np.arange(len(k))
            indices += model["succ"][s, a, k][order].tolist()
            data += p[order].tolist()
            out += ([0.0] * len(k)) if tc is None else tc[s, a, k][order].tolist()
            indptr.append(len(indices))
            cost.append(model["cost"][s, a])
        groups.append(len(cost))
    return dict(indptr=indptr, indices=indices, data=data, cost=cost, groups=groups,
                outcome_cost=None if tc is None else out)  # fmt: skip


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.booleans(), st.sampled_from(["padded", "ragged"]))
def test_from_csr_builds_the_ssp_of_the_padded_constructor(seed, outcome, storage):
    """The CSR constructor validates and canonicalizes on its own (sorting, merging duplicates,
    placeholders for missing actions); its SSP is the padded constructor's, view for view.
    Missing actions come from states with fewer rows, so the model's mask keeps action 0
    and drops others only at the end (actions are numbered by row within a state)."""
    rng = np.random.default_rng(seed)
    model = random_model(seed, outcome=outcome)
    S, A, _ = model["succ"].shape
    few = rng.integers(1, A + 1, size=S)  # state s keeps its first few[s] actions
    few[model["goal"]] = A
    model["available"] = np.arange(A)[None, :] < few[:, None]
    ref = SSP(**model, storage="padded")
    csr = SSP.from_csr(**as_csr_rows(model, rng), goal=model["goal"], start=0, storage=storage)
    assert csr.storage == storage
    for name in ("succ", "outcome_cost", "atom_widths", "cost", "available", "goals", "max_cost"):
        same(getattr(ref, name), getattr(csr, name))
    # merged duplicates are summed in the order of their entries, which the shuffle changed
    np.testing.assert_allclose(csr.prob, ref.prob, rtol=1e-15, atol=0)
    np.testing.assert_allclose(ssprisk.solve(csr, "cvar:0.5", on_failure="return").J,
                               ssprisk.solve(ref, "cvar:0.5", on_failure="return").J, rtol=1e-12)  # fmt: skip


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(indices=[1, 5, 1, 1]), r"successor index 5 of state 0, action 0 is out of range \[0, 2\)"),
        (dict(data=[0.5, np.nan, 1.0, 1.0]), "transition probabilities of state 0, action 0 contain NaN"),
        (dict(data=[1.5, -0.5, 1.0, 1.0]), r"T\(1 \| state 0, action 0\) = -0.5 is negative"),
        (dict(data=[0.5, 0.4, 1.0, 1.0]), "transition row of state 0, action 0 sums to 0.9"),
        (dict(cost=[1.0, -2.0, 0.0]), r"cost c\(0, 1\) is -2; it must be finite"),
        (dict(groups=[0, 3, 3]), "state 1 has no choice"),
        (dict(indptr=[0, 2, 1, 4]), "indptr must rise from 0 to 4"),
        (dict(outcome_cost=[0, 0, 0, np.inf]), "outcome cost of state 1, action 0 is inf"),
        (dict(indices=[0, 1, 1, 0]), "goal state 1 is not absorbing: under action 0"),
        (dict(cost=[1.0, 1.0, 2.0]), r"goal state 1 is not cost-free: c\(1, 0\) = 2"),
    ],
)
def test_from_csr_names_the_state_and_action_of_bad_input(change, message):
    good = dict(indptr=[0, 2, 3, 4], indices=[0, 1, 1, 1], data=[0.5, 0.5, 1.0, 1.0], cost=[1.0, 2.0, 0.0],
                groups=[0, 2, 3], goal=1, start=0)  # fmt: skip
    SSP.from_csr(**good)
    with pytest.raises(ssprisk.InvalidSSPError, match=message):
        SSP.from_csr(**{**good, **change})
