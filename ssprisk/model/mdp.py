r"""The transient MDP of the paper's Definition 1.

An SSP is a tuple :math:`\mathcal M = (\mathcal S, Act, T, s_0, c, s^g)`:

* states :math:`\mathcal S = \{0, \dots, S-1\}` and actions :math:`Act = \{0, \dots, A-1\}`;
* a transition kernel :math:`T(s' \mid s, a)` with :math:`\sum_{s'} T(s' \mid s, a) = 1`;
* an initial state :math:`s_0`;
* bounded costs :math:`0 \le c(s, a) \le \bar c`;
* a goal :math:`s^g` (or, as in the paper's footnote, a goal *set* :math:`\mathcal G`) that is
  absorbing, :math:`T(\mathcal G \mid g, a) = 1`, and cost-free, :math:`c(g, a) = 0`.

Storage
-------
The kernel's canonical form is *padded successor lists*, ``succ`` (int) and ``prob``
(float) of shape ``(S, A, K)`` with ``K`` the largest number of successors of a pair; unused
slots have probability 0 and point at ``s`` itself. Grid worlds keep it so (a 10^6-state
grid with four actions and five successors takes 240 MB; the operators gather ``J[succ]``
with no loop over states). Where it would waste half its slots (PRISM models: one csma
choice has 64 successors, most have one or two) the SSP stores the transitions ragged
instead (:class:`RaggedAtoms`) and works on width buckets (:attr:`SSP.atom_buckets`).
Duplicate successors in a row are merged, and the rows are sorted by successor index, so
two SSPs built from the same kernel through different constructors are identical.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ssprisk.errors import InvalidSSPError
from ssprisk.model.atoms import (
    BUCKET_MIN_PADDING,
    AtomBucket,
    AtomViews,
    PaddedAtoms,
    RaggedAtoms,
    RowArrays,
    atom_widths_of,
    padded_from_dense,
    padded_from_sparse,
    row_arrays,
    width_buckets,
    worth_bucketing,
)
from ssprisk.model.labels import Labels
from ssprisk.model.outcomes import GOAL, LabelledOutcomes, outcome_sets
from ssprisk.model.policies import PolicyViews
from ssprisk.model.records import transition_arrays
from ssprisk.model.validation import (
    as_state,
    canonical_csr,
    canonicalize,
    check_costs,
    check_goals,
    check_goals_csr,
    check_kernel,
    check_outcome_costs,
    dense_kernel,
    mask_unavailable,
    renormalized,
    sparse_matrices,
)

__all__ = ["SSP", "AtomBucket", "BUCKET_MIN_PADDING", "RaggedAtoms", "check_ssp", "width_buckets", "worth_bucketing"]

#: The storage layouts of :class:`SSP` (its ``storage`` argument).
STORAGES = ("auto", "padded", "ragged")


class SSP(AtomViews, LabelledOutcomes, PolicyViews):
    r"""A transient (stochastic-shortest-path) MDP, the paper's Definition 1.

    Build it with one of the constructors :meth:`from_dense`, :meth:`from_sparse` or
    :meth:`from_successors`; the plain constructor takes the padded successor layout.
    Every constructor validates its input and raises :class:`~ssprisk.InvalidSSPError`
    naming the offending state and action.

    Parameters
    ----------
    succ : array_like of int, shape (n_states, n_actions, K)
        Successor states of each state-action pair (padded).
    prob : array_like of float, shape (n_states, n_actions, K)
        Their probabilities :math:`T(s' \mid s, a)`; padding slots have probability 0.
    cost : array_like of float, shape (n_states, n_actions) or (n_states,)
        Immediate costs :math:`c(s, a) \ge 0`; a 1-D array gives state costs, the same for
        every action.
    goal : int, label or sequence of them
        The goal state, or a goal set (the outcome ``"goal"``). Each must be absorbing and
        cost-free.
    start : int or label
        The initial state :math:`s_0`.
    failure : int, label or sequence of them, optional
        Failure states (the outcome ``"failure"``): absorbing and cost-free like the goal, the
        episode ends there too (:mod:`ssprisk.model.outcomes`). Declaring them changes no value;
        it lets results tell success from failure, and constraints bound its probability.
    outcomes : mapping of str to states, optional
        More named terminal outcomes (``{"crash": [...], "lost": [...]}``; ``"timeout"`` is reserved).
    available : array_like of bool, shape (n_states, n_actions), optional
        Which actions each state has (variable action sets, as in PRISM models); the rows of
        unavailable actions are ignored. Default: every action everywhere.
    outcome_cost : array_like of float, shape (n_states, n_actions, K), optional
        Costs that depend on the successor: moving to ``succ[s, a, k]`` costs ``cost[s, a] +
        outcome_cost[s, a, k]`` (per-transition costs :math:`c(s, a, s')`, e.g. a crash that
        ends the run with a penalty). Default: none.
    storage : {"auto", "padded", "ragged"}, optional
        How the canonical kernel is kept (:attr:`storage`). ``"auto"`` (default) stores it
        ragged, in memory proportional to the transitions, when the padded layout would hold
        at least :data:`BUCKET_MIN_PADDING` times as many slots (PRISM models), else padded.
    state_labels, action_labels : sequence, optional
        Names of the states and actions (one per index); wherever a state or an action is
        accepted, its label is accepted too (:mod:`ssprisk.model.labels`).

    Attributes
    ----------
    succ, prob : ndarray of shape (n_states, n_actions, K)
        The canonical padded kernel (read-only; built on each access when stored ragged, where
        :meth:`pair_rows`, :meth:`pair_atoms` and :meth:`positive_atoms` read it unpadded).
    cost : ndarray of shape (n_states, n_actions)
        Immediate costs (read-only).
    goals, is_goal : ndarray
        The *terminal set*: every absorbing state where an episode ends, whatever its outcome
        (the set the solvers reach with probability 1).
    outcomes : dict of str to ndarray of int
        The terminal states of each outcome, ``"goal"`` first.

    Examples
    --------
    The one-state example of the well-posedness discussion: cost 1, a self-loop of
    probability 0.5 and the goal with probability 0.5.

    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])       # (A, S, S)
    >>> ssp = ssprisk.SSP.from_dense(P, cost=[[1.0], [0.0]], goal=1, start=0)
    >>> ssp.n_states, ssp.n_actions, ssp.goal, ssp.start
    (2, 1, 1, 0)
    """

    def __init__(
        self, succ, prob, cost, goal, start, *, failure=None, outcomes=None, available=None, outcome_cost=None,
        state_labels=None, action_labels=None, storage="auto",
    ):  # fmt: skip
        _check_storage(storage)
        succ, prob, cost, available = mask_unavailable(succ, prob, cost, available)
        succ, prob = check_kernel(succ, prob)
        S, A, _ = succ.shape
        cost = check_costs(cost, S, A)
        tcost = check_outcome_costs(outcome_cost, succ.shape, available)
        if available is not None:
            cost = np.where(available, cost, 0.0)
        labels = _labels(state_labels, S, "state"), _labels(action_labels, A, "action")
        ends = outcome_sets(goal, failure, outcomes, labels[0])
        goals, is_goal = _goal_mask(ends, S)
        start = _start(start, labels[0])
        succ, prob, tcost = canonicalize(succ.astype(np.int64), prob, S, tcost)
        check_goals(succ, prob, cost if tcost is None else cost + tcost.max(axis=-1), goals, is_goal)
        cost = np.ascontiguousarray(cost)
        avail = np.ones((S, A), dtype=bool) if available is None else np.ascontiguousarray(available)
        widths = atom_widths_of(prob)
        for arr in (succ, prob, *(() if tcost is None else (tcost,))):
            arr.flags.writeable = False
        if _is_ragged(storage, widths, succ.shape[-1]):
            atoms = RaggedAtoms.from_padded(succ, prob, tcost, widths)  # memory ∝ the transitions
        else:
            atoms = PaddedAtoms(succ, prob, tcost)
        self._store(atoms, succ.shape, widths, cost, goals, is_goal, start, avail, tcost is not None)
        self._labels, self._outcomes = labels, ends

    def _store(self, atoms, shape, widths, cost, goals, is_goal, start, available, has_tcost: bool) -> None:
        for arr in (cost, goals, is_goal, available, widths):
            arr.flags.writeable = False
        self._atoms, self._shape, self._widths, self._cost, self._has_tcost = atoms, shape, widths, cost, has_tcost
        self._goals, self._is_goal, self._start, self._available = goals, is_goal, start, available

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_csr(
        cls, indptr, indices, data, cost, goal, start, *, groups, failure=None, outcomes=None, outcome_cost=None,
        storage="auto",
    ) -> SSP:  # fmt: skip
        """Build from CSR rows of choices, Storm's and PRISM's explicit layout, without padding.

        Parameters
        ----------
        indptr, indices, data : array_like
            A CSR matrix with one row per choice: row ``r`` puts probability ``data[i]`` on
            state ``indices[i]`` for ``i`` in ``indptr[r]:indptr[r + 1]``.
        cost : array_like of shape (n_rows,)
            The cost of each choice.
        goal, start, failure, outcomes
            As in the plain constructor (indices: this layout has no labels).
        groups : array_like of int, shape (n_states + 1,)
            State ``s`` has the rows ``groups[s]:groups[s + 1]`` as its actions 0, 1, ...;
            states with fewer rows than the most lack the other actions (:attr:`available`).
        outcome_cost : array_like of shape (len(indices),), optional
            Per-transition costs on top of the choice's cost.
        storage : {"auto", "padded", "ragged"}, optional
            As in the plain constructor; a ragged model never exists padded.

        Examples
        --------
        State 0 has two choices (rows 0 and 1), the goal 1 one (row 2):

        >>> import ssprisk
        >>> ssp = ssprisk.SSP.from_csr([0, 2, 3, 4], [0, 1, 1, 1], [0.5, 0.5, 1.0, 1.0], [1.0, 3.0, 0.0],
        ...                            goal=1, start=0, groups=[0, 2, 3])
        >>> ssp.available.tolist(), ssprisk.solve(ssp, "e").value_at()
        ([[True, True], [True, False]], 2.0)
        """
        _check_storage(storage)
        k = canonical_csr(indptr, indices, data, cost, groups, outcome_cost)
        S, A, K = k["shape"]
        labels = _labels(None, S, "state"), _labels(None, A, "action")
        ends = outcome_sets(goal, failure, outcomes, labels[0])
        goals, is_goal = _goal_mask(ends, S)
        check_goals_csr(k, goals, is_goal)
        widths = np.diff(k["indptr"]).astype(np.int32).reshape(S, A)
        atoms = RaggedAtoms.of(k["indptr"], k["succ"], k["prob"], k["tcost"], A, K)
        if not _is_ragged(storage, widths, K):
            atoms = PaddedAtoms(*atoms.padded())
        ssp = cls.__new__(cls)
        start = as_state(start, S, "start state")
        ssp._store(atoms, k["shape"], widths, k["cost"], goals, is_goal, start, k["available"], k["tcost"] is not None)
        ssp._labels, ssp._outcomes = labels, ends
        return ssp

    @classmethod
    def from_successors(cls, succ, prob, cost, goal, start, **options) -> SSP:
        """Build from padded successor lists of shape (S, A, K): the plain constructor (``options``:
        its keyword arguments)."""
        return cls(succ, prob, cost, goal, start, **options)

    @classmethod
    def from_transitions(cls, records, *, start, goal=None, failure=None, outcomes=None) -> SSP:
        """Build from transition records ``(s, a, s', p, cost[, terminal[, outcome]])``.

        Parameters
        ----------
        records : sequence of tuples, numpy structured array or pandas DataFrame
            One outcome per record; arrays and DataFrames need the fields ``state, action,
            next_state, prob, cost`` (and optionally ``terminal`` and ``outcome``). States and
            actions may be any hashable labels (kept in :attr:`state_labels`,
            :attr:`action_labels`). Records of the same ``(s, a, s', cost)`` are summed; costs
            that differ between the outcomes of ``(s, a)`` become outcome costs
            (:attr:`outcome_cost`), exactly. A ``terminal`` record ends the episode with its
            cost, in the outcome its ``outcome`` field names (default ``"goal"``; a named
            outcome implies terminal): its successor is replaced by that outcome's terminal
            state (:data:`ssprisk.model.records.TERMINAL` for the goal, ``"⊤name"`` for another).
            ``terminal`` is read strictly (:func:`ssprisk.model.validation.parse_bool`): True/False,
            1/0, "true"/"false", "yes"/"no", "1"/"0" in any case; NaN or a blank is an error.
            States without records for some action do not have that action (:attr:`available`).
        start : hashable
            The initial state's label.
        goal : hashable or sequence, optional
            Goal states (absorbing, cost-free: their own records are ignored); each must be a
            state of the records.
        failure : hashable or sequence, optional
            Failure states (the outcome ``"failure"``; absorbing and free like the goal, their
            own records ignored); each a state of the records.
        outcomes : mapping of str to labels, optional
            More named terminal outcomes (``{"crash": ["wall"]}``).

        Raises
        ------
        InvalidSSPError
            Naming the record, the unknown label (with the closest ones), or the state and
            action whose probabilities do not sum to 1.

        Examples
        --------
        >>> import ssprisk
        >>> ssp = ssprisk.SSP.from_transitions(
        ...     [("home", "go", "home", 0.5, 1.0), ("home", "go", "crash", 0.5, 10.0, True)], start="home")
        >>> round(ssprisk.solve(ssp, "e").value_at(), 12), round(ssprisk.solve(ssp, "cvar:0.7").value_at(), 12)
        (11.0, 12.5)

        The same, with the crash a named failure state beside a goal:

        >>> rows = [("home", "go", "home", 0.4, 1.0), ("home", "go", "crash", 0.5, 10.0),
        ...         ("home", "go", "dock", 0.1, 1.0)]
        >>> crash = ssprisk.SSP.from_transitions(rows, start="home", goal="dock", failure="crash")
        >>> crash.outcomes
        {'goal': array([2]), 'failure': array([1])}
        """
        t = transition_arrays(records, start=start, goal=goal, failure=failure, outcomes=outcomes)
        ends = dict(t.outcomes)
        return cls(t.succ, t.prob, t.cost, ends.pop(GOAL), t.start, outcomes=ends, available=t.available,
                   outcome_cost=t.outcome_cost, state_labels=t.state_labels, action_labels=t.action_labels)  # fmt: skip

    @classmethod
    def from_dense(cls, P, cost, goal, start, **options) -> SSP:
        """Build from a dense kernel in pymdptoolbox's layout.

        Parameters
        ----------
        P : array_like of shape (n_actions, n_states, n_states)
            ``P[a, s, s']`` is :math:`T(s' \\mid s, a)`.
        cost : array_like of shape (n_states, n_actions) or (n_states,)
        goal : int, label or sequence of them
        start : int or label
        **options
            The plain constructor's keyword arguments: ``failure``, ``outcomes``,
            ``available``, ``outcome_cost``, ``state_labels``, ``action_labels``, ``storage``.

        Examples
        --------
        A step costs 1 and reaches the goal or a crash with probability 1/2 each:

        >>> import numpy as np, ssprisk
        >>> P = np.array([[[0, 0.5, 0.5], [0, 1, 0], [0, 0, 1]]])
        >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0], [0]], goal=1, start=0, failure=2)
        >>> ssp.outcomes
        {'goal': array([1]), 'failure': array([2])}
        """
        return cls(*padded_from_dense(dense_kernel(P)), cost, goal, start, **options)

    @classmethod
    def from_sparse(cls, P: Sequence, cost, goal, start, *, available=None, **options) -> SSP:
        """Build from one sparse matrix per action.

        Parameters
        ----------
        P : sequence of n_actions scipy.sparse matrices or arrays, each (n_states, n_states)
            ``P[a][s, s']`` is :math:`T(s' \\mid s, a)`.
        cost, goal, start
            As in :meth:`from_dense`.
        available : array_like of bool, shape (n_states, n_actions), optional
            Which actions each state has. Default: the pairs whose row has an entry (an
            empty row of ``P[a]`` means that state has no action ``a``).
        **options
            The plain constructor's other keyword arguments (``failure``, ``outcomes``, labels, ...).
        """
        mats = sparse_matrices(P)
        succ, prob = padded_from_sparse(mats)
        if available is None:
            has = np.stack([np.diff(M.indptr) > 0 for M in mats], axis=1)
            available = None if has.all() else has
        prob = renormalized(prob, np.result_type(*(M.dtype for M in mats)))
        return cls(succ, prob, cost, goal, start, available=available, **options)

    # ------------------------------------------------------------------ properties
    @property
    def n_states(self) -> int:
        """Number of states ``S``."""
        return self._shape[0]

    @property
    def n_actions(self) -> int:
        """Number of actions ``A``."""
        return self._shape[1]

    @property
    def n_successors(self) -> int:
        """Width ``K`` of the padded successor lists."""
        return self._shape[2]

    @property
    def storage(self) -> str:
        """``"padded"`` (:class:`PaddedAtoms`) or ``"ragged"`` (:class:`RaggedAtoms`)."""
        return "ragged" if isinstance(self._atoms, RaggedAtoms) else "padded"

    @property
    def nbytes(self) -> int:
        """Bytes held by the stored kernel, its atom widths and the costs."""
        return self._atoms.nbytes + self._widths.nbytes + self._cost.nbytes

    @property
    def succ(self) -> np.ndarray:
        """Successor indices, ndarray of shape (S, A, K) (built on each access when ragged)."""
        return self._atoms.padded(parts=(0,))[0]

    @property
    def prob(self) -> np.ndarray:
        """Successor probabilities, ndarray of shape (S, A, K) (built on each access when ragged)."""
        return self._atoms.padded(parts=(1,))[1]

    @property
    def cost(self) -> np.ndarray:
        """Immediate costs, ndarray of shape (S, A)."""
        return self._cost

    @property
    def goal(self) -> int | np.ndarray:
        """The goal state (an int), or the sorted goal set (an ndarray) if there are several."""
        return int(self._goals[0]) if self._goals.size == 1 else self._goals

    @property
    def goals(self) -> np.ndarray:
        """The goal set as a sorted ndarray of int, always."""
        return self._goals

    @property
    def is_goal(self) -> np.ndarray:
        """Boolean mask of the goal set, shape (S,)."""
        return self._is_goal

    @property
    def start(self) -> int:
        """The initial state :math:`s_0`."""
        return self._start

    @property
    def has_outcome_costs(self) -> bool:
        """Whether some transition has an outcome cost (:attr:`outcome_cost` is not None)."""
        return self._has_tcost

    @property
    def outcome_cost(self) -> np.ndarray | None:
        r"""Outcome costs, shape (S, A, K), or None: the cost of moving from ``s`` to
        ``succ[s, a, k]`` under ``a`` is ``cost[s, a] + outcome_cost[s, a, k]`` (:math:`c(s, a, s')`).

        The Bellman equation is then :math:`J(s) = \min_a \rho_{s,a}(c(s, a, \cdot) +
        J(\cdot))`; with costs per (s, a) only, translation invariance gives back the paper's
        :math:`c(s, a) + \rho_{s,a}(J)`.
        """
        return self._atoms.padded(parts=(2,))[2] if self._has_tcost else None

    @property
    def outcome_cost_first(self) -> np.ndarray | None:
        """:attr:`outcome_cost` atoms first, shape (K, S, A) (None without outcome costs)."""
        return self._atoms.first()[2]

    def _step_cost(self, reduce, nongoal: bool = False) -> np.ndarray:
        """``reduce`` (``np.min`` or ``np.max``) of the step costs over each pair's possible
        outcomes (those outside the goal with ``nongoal``; ``inf`` where there is none), (S, A)."""
        out = np.empty(self.n_states * self.n_actions)
        cost = self._cost.ravel()
        for slots, succT, probT, tcT in self.pair_atoms(np.arange(out.size), outcome_costs=True):
            live = probT > 0
            if nongoal:
                live &= ~self._is_goal[succT]
            step = cost[slots] + (0.0 if tcT is None else tcT)
            out[slots] = reduce(np.where(live, step, np.inf if reduce is np.min else -np.inf), axis=0)
        return out.reshape(self._cost.shape)

    @cached_property
    def step_cost_min(self) -> np.ndarray:
        """The smallest cost of a step of each pair, shape (S, A): ``cost`` plus the smallest
        outcome cost among the pair's possible successors."""
        return self._step_cost(np.min) if self._has_tcost else self._cost

    @cached_property
    def step_cost_max(self) -> np.ndarray:
        """The largest cost of a step of each pair, shape (S, A): ``cost`` plus the largest
        outcome cost among the pair's possible successors."""
        return self._step_cost(np.max) if self._has_tcost else self._cost

    @cached_property
    def step_cost_min_nongoal(self) -> np.ndarray:
        """Like :attr:`step_cost_min`, over the outcomes that do not enter the goal, shape (S, A)
        (``inf`` where every outcome enters it): a step that ends the run may be free."""
        return self._step_cost(np.min, nongoal=True)

    @cached_property
    def row_arrays(self) -> RowArrays:
        """The available pairs as flat rows of their positive atoms (:class:`~ssprisk.model.atoms.RowArrays`),
        for compiled passes over the whole model; computed once per SSP."""
        cost = self._cost if not self._has_tcost else self._cost + (self.prob * self.outcome_cost).sum(axis=2)
        return row_arrays(*self.positive_atoms(), self._available, cost)

    @property
    def available(self) -> np.ndarray:
        """Boolean mask of the actions available in each state, shape (S, A) (all True by default).

        An unavailable pair holds a placeholder (a self-loop of cost 0); no solver, certificate
        or policy uses it.
        """
        return self._available

    @property
    def max_cost(self) -> float:
        r"""The cost bound :math:`\bar c = \max_{s,a,s'} c(s, a, s')` over the available actions."""
        step = self._step_cost(np.max) if self._has_tcost else self._cost
        return float(step[self._available].max())

    # ------------------------------------------------------------------ conversions
    def to_dense(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(P, cost)`` with ``P`` of shape (A, S, S) and ``cost`` of shape (S, A)."""
        S, A = self.n_states, self.n_actions
        pairs, succ, prob = self.positive_atoms()
        P = np.zeros((A, S, S))
        np.add.at(P, (pairs % A, pairs // A, succ), prob)
        return P, self._cost.copy()

    def to_sparse(self) -> list[sp.csr_array]:
        """The kernel as one CSR array (S, S) per action; rows of missing actions are empty."""
        S, A = self.n_states, self.n_actions
        pairs, succ, prob = self.positive_atoms()
        keep = [self._available.ravel()[pairs] & (pairs % A == a) for a in range(A)]
        return [sp.csr_array((prob[k], (pairs[k] // A, succ[k])), shape=(S, S)) for k in keep]

    def with_start(self, start) -> SSP:
        """This SSP started at ``start`` (an index or a label): everything else shared, not copied
        (its cached views too: none depends on the start)."""
        new = SSP.__new__(SSP)
        new.__dict__.update(self.__dict__)
        new._start = _start(start, self._labels[0])
        return new

    def with_costs(self, cost) -> SSP:
        """This SSP with its costs replaced by ``cost`` of shape (S, A) and no outcome costs: the same
        kernel (shared, not copied), terminal set, outcomes, start and labels.

        What a Lagrangian or a weighted sum of costs solves (:mod:`ssprisk.constrained`); the
        expected step costs of the model itself are
        :func:`ssprisk.operators.additive.expected_step_costs`.

        Raises
        ------
        InvalidSSPError
            For a negative or non-finite cost of an available action, or a cost at a terminal state.
        """
        S, A = self.n_states, self.n_actions
        cost = np.where(self._available, check_costs(np.where(self._available, cost, 0.0), S, A), 0.0)
        bad = np.flatnonzero(cost[self._goals].any(axis=1))
        if bad.size:
            raise InvalidSSPError(f"terminal state {int(self._goals[bad[0]])} must be cost-free, got costs "
                                  f"{cost[self._goals[bad[0]]].tolist()}")  # fmt: skip
        atoms = self._atoms
        atoms = RaggedAtoms.of(atoms.indptr, atoms.succ, atoms.prob, None, atoms.n_actions, atoms.K) \
            if isinstance(atoms, RaggedAtoms) else PaddedAtoms(atoms.succ, atoms.prob, None)  # fmt: skip
        new = SSP.__new__(SSP)
        new._store(atoms, self._shape, self._widths, np.ascontiguousarray(cost), self._goals, self._is_goal,
                   self._start, self._available, False)  # fmt: skip
        new._labels, new._outcomes = self._labels, self._outcomes
        return new

    def __repr__(self) -> str:
        g = self.goal if np.ndim(self.goal) == 0 else self._goals.tolist()
        return (
            f"SSP(n_states={self.n_states}, n_actions={self.n_actions}, K={self.n_successors}, "
            f"goal={g}, start={self.start}, max_cost={self.max_cost:g})"
        )


def _check_storage(storage) -> None:
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")


def _goal_mask(ends: dict, S: int) -> tuple[np.ndarray, np.ndarray]:
    """The terminal set (every outcome's states, sorted) and its mask of shape (S,)."""
    goals = np.sort(np.concatenate(list(ends.values())))
    is_goal = np.zeros(S, dtype=bool)
    is_goal[goals] = True
    return goals, is_goal


def _start(start, labels: Labels) -> int:
    """The start state's index (a label, or an index when the labels allow it)."""
    if labels.names is None:
        return as_state(start, labels.n, "start state")
    try:
        return labels.index(start, "start state")
    except ValueError as exc:
        raise InvalidSSPError(str(exc)) from None


def _is_ragged(storage: str, widths: np.ndarray, K: int) -> bool:
    return storage == "ragged" or (storage == "auto" and worth_bucketing(widths.ravel(), K))


def check_ssp(ssp, name: str = "ssp") -> SSP:
    """``ssp`` if it is an :class:`SSP`, else a TypeError naming the argument."""
    if not isinstance(ssp, SSP):
        raise TypeError(
            f"{name} must be an ssprisk.SSP (build one with SSP.from_dense, from_sparse or from_successors), "
            f"got {type(ssp).__name__}"
        )
    return ssp


def _labels(labels, n: int, kind: str) -> Labels:
    if labels is None:
        return Labels(None, n, kind)
    labels = tuple(labels)
    if len(labels) != n:
        raise InvalidSSPError(f"{kind}_labels has {len(labels)} entries, expected {n}")
    return Labels(labels, n, kind)
