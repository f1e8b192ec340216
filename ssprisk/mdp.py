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
The kernel is kept as *padded successor lists*: two arrays ``succ`` (int) and ``prob``
(float) of shape ``(S, A, K)``, where ``K`` is the largest number of successors of any
state-action pair. Row ``(s, a)`` lists the successors of ``s`` under ``a`` with their
probabilities; unused slots have probability 0 and point at ``s`` itself. A
:math:`10^6`-state grid with four actions and five successors takes about 240 MB. All
Bellman operators then work on ``J[succ]``, an array of shape ``(S, A, K)``, with no Python
loop over states.

Duplicate successors in a row are merged, and the rows are sorted by successor index, so
two SSPs built from the same kernel through different constructors are identical.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from .atoms import BUCKET_MIN_PADDING, AtomBucket, width_buckets, worth_bucketing
from .errors import InvalidSSPError
from .records import transition_arrays
from .validation import (
    as_goal_array,
    as_real_array,
    as_state,
    canonicalize,
    check_costs,
    check_goals,
    check_kernel,
    check_outcome_costs,
    first_bad,
    mask_unavailable,
    renormalized,
)

__all__ = ["SSP", "AtomBucket", "BUCKET_MIN_PADDING", "check_ssp", "width_buckets", "worth_bucketing"]


class SSP:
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
    goal : int or sequence of int
        The goal state, or a goal set. Each goal must be absorbing and cost-free.
    start : int
        The initial state :math:`s_0`.
    available : array_like of bool, shape (n_states, n_actions), optional
        Which actions each state has (variable action sets, as in PRISM models); the rows of
        unavailable actions are ignored. Default: every action everywhere.
    outcome_cost : array_like of float, shape (n_states, n_actions, K), optional
        Costs that depend on the successor: moving to ``succ[s, a, k]`` costs ``cost[s, a] +
        outcome_cost[s, a, k]`` (per-transition costs :math:`c(s, a, s')`, e.g. a crash that
        ends the run with a penalty). Default: none.

    Attributes
    ----------
    succ, prob : ndarray of shape (n_states, n_actions, K)
        The canonical padded kernel (read-only).
    cost : ndarray of shape (n_states, n_actions)
        Immediate costs (read-only).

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
        self, succ, prob, cost, goal, start, *, available=None, outcome_cost=None, state_labels=None, action_labels=None
    ):
        succ, prob, cost, available = mask_unavailable(succ, prob, cost, available)
        succ, prob = check_kernel(succ, prob)
        S, A, _ = succ.shape
        cost = check_costs(cost, S, A)
        tcost = check_outcome_costs(outcome_cost, succ.shape, available)
        if available is not None:
            cost = np.where(available, cost, 0.0)
        goals = as_goal_array(goal, S)
        start = as_state(start, S, "start state")
        succ, prob, tcost = canonicalize(succ.astype(np.int64), prob, S, tcost)
        is_goal = np.zeros(S, dtype=bool)
        is_goal[goals] = True
        check_goals(succ, prob, cost if tcost is None else cost + tcost.max(axis=-1), goals, is_goal)
        cost = np.ascontiguousarray(cost)
        avail = np.ones((S, A), dtype=bool) if available is None else np.ascontiguousarray(available)
        for arr in (succ, prob, cost, goals, is_goal, avail, *(() if tcost is None else (tcost,))):
            arr.flags.writeable = False
        self._succ, self._prob, self._cost, self._tcost = succ, prob, cost, tcost
        self._goals, self._is_goal, self._start = goals, is_goal, start
        self._available = avail
        self.state_labels = _labels(state_labels, S, "state_labels")
        self.action_labels = _labels(action_labels, A, "action_labels")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_successors(cls, succ, prob, cost, goal, start, *, available=None, outcome_cost=None) -> SSP:
        """Build from padded successor lists ``succ``, ``prob`` of shape (S, A, K).

        The same as the plain constructor; duplicate outcomes in a row are merged.
        """
        return cls(succ, prob, cost, goal, start, available=available, outcome_cost=outcome_cost)

    @classmethod
    def from_transitions(cls, records, *, start, goal=None) -> SSP:
        """Build from transition records ``(s, a, s', p, cost[, terminal])``.

        Parameters
        ----------
        records : sequence of tuples, numpy structured array or pandas DataFrame
            One outcome per record; arrays and DataFrames need the fields ``state, action,
            next_state, prob, cost`` (and optionally ``terminal``). States and actions may be
            any hashable labels (kept in :attr:`state_labels`, :attr:`action_labels`).
            Records of the same ``(s, a, s', cost)`` are summed; costs that differ between the
            outcomes of ``(s, a)`` become outcome costs (:attr:`outcome_cost`), exactly; a
            ``terminal`` record ends the episode with its cost (its successor is replaced by
            the goal state :data:`ssprisk.records.TERMINAL`). States without records for some
            action do not have that action (:attr:`available`).
        start : hashable
            The initial state's label.
        goal : hashable or sequence, optional
            Goal states (absorbing, cost-free: their own records are ignored).

        Raises
        ------
        InvalidSSPError
            Naming the record, or the state and action whose probabilities do not sum to 1.

        Examples
        --------
        >>> import ssprisk
        >>> ssp = ssprisk.SSP.from_transitions(
        ...     [("home", "go", "home", 0.5, 1.0), ("home", "go", "crash", 0.5, 10.0, True)], start="home")
        >>> round(ssprisk.solve(ssp, "e").value_at(), 12), round(ssprisk.solve(ssp, "cvar:0.7").value_at(), 12)
        (11.0, 12.5)
        """
        t = transition_arrays(records, start=start, goal=goal)
        return cls(t.succ, t.prob, t.cost, t.goal, t.start, available=t.available, outcome_cost=t.outcome_cost,
                   state_labels=t.state_labels, action_labels=t.action_labels)  # fmt: skip

    @classmethod
    def from_dense(cls, P, cost, goal, start) -> SSP:
        """Build from a dense kernel in pymdptoolbox's layout.

        Parameters
        ----------
        P : array_like of shape (n_actions, n_states, n_states)
            ``P[a, s, s']`` is :math:`T(s' \\mid s, a)`.
        cost : array_like of shape (n_states, n_actions) or (n_states,)
        goal : int or sequence of int
        start : int
        """
        P = as_real_array(P, "P")
        if P.ndim != 3 or P.shape[1] != P.shape[2]:
            raise InvalidSSPError(f"P must have shape (n_actions, n_states, n_states), got {P.shape}")
        if 0 in P.shape:
            raise InvalidSSPError(f"an SSP needs at least one state and one action, got P of shape {P.shape}")
        P = renormalized(P.astype(np.float64), P.dtype)
        _A, S, _ = P.shape
        Pt = np.transpose(P, (1, 0, 2))  # (S, A, S)
        bad = ~np.isfinite(Pt)
        if bad.any():
            s, a, _ = first_bad(bad)
            raise InvalidSSPError(f"transition probabilities of state {s}, action {a} contain NaN or inf")
        nz = Pt != 0
        K = max(1, int(nz.sum(axis=-1).max()))
        # Stable argsort of "is zero" puts the non-zeros first, in successor order.
        order = np.argsort(~nz, axis=-1, kind="stable")[..., :K]
        prob = np.take_along_axis(Pt, order, axis=-1)
        succ = np.where(prob != 0, order, np.arange(S)[:, None, None])
        return cls(succ, prob, cost, goal, start)

    @classmethod
    def from_sparse(cls, P: Sequence, cost, goal, start, *, available=None) -> SSP:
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
        """
        if sp.issparse(P):
            P = [P]
        try:
            mats = [sp.csr_array(M) for M in P]
        except (TypeError, ValueError) as exc:
            raise InvalidSSPError(f"P must be a sequence of (n_states, n_states) sparse matrices ({exc})") from None
        if not mats:
            raise InvalidSSPError("P must contain one matrix per action; got none")
        S = mats[0].shape[0]
        if S == 0:
            raise InvalidSSPError("an SSP needs at least one state, got matrices of shape (0, 0)")
        for a, M in enumerate(mats):
            if np.iscomplexobj(M.data):
                raise InvalidSSPError(f"P[{a}] must be real; got a complex matrix")
        for a, M in enumerate(mats):
            if M.shape != (S, S):
                raise InvalidSSPError(f"P[{a}] has shape {M.shape}, expected ({S}, {S})")
            M.sum_duplicates()
            M.sort_indices()
        K = max(1, max(int(np.diff(M.indptr).max()) if M.nnz else 1 for M in mats))
        A = len(mats)
        succ = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K)).copy()
        prob = np.zeros((S, A, K))
        for a, M in enumerate(mats):
            counts = np.diff(M.indptr)
            rows = np.repeat(np.arange(S), counts)
            slot = np.arange(M.nnz) - np.repeat(M.indptr[:-1], counts)
            succ[rows, a, slot] = M.indices
            prob[rows, a, slot] = M.data
        if available is None:
            has = np.stack([np.diff(M.indptr) > 0 for M in mats], axis=1)
            available = None if has.all() else has
        prob = renormalized(prob, np.result_type(*(M.dtype for M in mats)))
        return cls(succ, prob, cost, goal, start, available=available)

    # ------------------------------------------------------------------ properties
    @property
    def n_states(self) -> int:
        """Number of states ``S``."""
        return self._succ.shape[0]

    @property
    def n_actions(self) -> int:
        """Number of actions ``A``."""
        return self._succ.shape[1]

    @property
    def n_successors(self) -> int:
        """Width ``K`` of the padded successor lists."""
        return self._succ.shape[2]

    @property
    def succ(self) -> np.ndarray:
        """Successor indices, ndarray of shape (S, A, K)."""
        return self._succ

    @property
    def prob(self) -> np.ndarray:
        """Successor probabilities, ndarray of shape (S, A, K)."""
        return self._prob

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
    def outcome_cost(self) -> np.ndarray | None:
        r"""Outcome costs, shape (S, A, K), or None: the cost of moving from ``s`` to
        ``succ[s, a, k]`` under ``a`` is ``cost[s, a] + outcome_cost[s, a, k]`` (:math:`c(s, a, s')`).

        The Bellman equation is then :math:`J(s) = \min_a \rho_{s,a}(c(s, a, \cdot) +
        J(\cdot))`; with costs per (s, a) only, translation invariance gives back the paper's
        :math:`c(s, a) + \rho_{s,a}(J)`.
        """
        return self._tcost

    @cached_property
    def outcome_cost_first(self) -> np.ndarray | None:
        """:attr:`outcome_cost` atoms first, shape (K, S, A) (None without outcome costs)."""
        if self._tcost is None:
            return None
        tc = np.ascontiguousarray(np.moveaxis(self._tcost, -1, 0))
        tc.flags.writeable = False
        return tc

    @cached_property
    def step_cost_min(self) -> np.ndarray:
        """The smallest cost of a step of each pair, shape (S, A): ``cost`` plus the smallest
        outcome cost among the pair's possible successors."""
        if self._tcost is None:
            return self._cost
        return self._cost + np.where(self._prob > 0, self._tcost, np.inf).min(axis=-1)

    @cached_property
    def step_cost_min_nongoal(self) -> np.ndarray:
        """Like :attr:`step_cost_min`, over the outcomes that do not enter the goal, shape (S, A)
        (``inf`` where every outcome enters it): a step that ends the run may be free."""
        tc = 0.0 if self._tcost is None else self._tcost
        step = np.where((self._prob > 0) & ~self._is_goal[self._succ], self._cost[..., None] + tc, np.inf)
        return step.min(axis=-1)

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
        step = self._cost if self._tcost is None else self._cost + np.where(self._prob > 0, self._tcost, 0).max(-1)
        return float(step[self._available].max())

    # ------------------------------------------------------------------ derived data
    @cached_property
    def atoms_first(self) -> tuple[np.ndarray, np.ndarray]:
        """``(succ, prob)`` as contiguous, read-only arrays of shape (K, S, A).

        The layout of the Bellman operator's gather ``J[succ]`` over all pairs: each atom's
        values are one contiguous row for the batched risk kernels. Computed once per SSP.
        """
        succT = np.ascontiguousarray(np.moveaxis(self._succ, -1, 0))
        probT = np.ascontiguousarray(np.moveaxis(self._prob, -1, 0))
        succT.flags.writeable = probT.flags.writeable = False
        return succT, probT

    @cached_property
    def atom_widths(self) -> np.ndarray:
        """Read-only int32 array of shape (S, A): one past each pair's last positive-probability atom.

        Atoms beyond it have probability 0 and never change a risk value, so the batched
        kernels evaluate pairs of similar width together on trimmed arrays
        (:func:`ssprisk.operators.kernel_values`). Computed once per SSP.
        """
        K = self.n_successors
        pos = self._prob > 0
        # int32, in place: 16 MB on a 10^6-cell grid, next to its 240 MB of successors and probabilities
        widths = np.argmax(pos[..., ::-1], axis=-1).astype(np.int32)
        np.subtract(K, widths, out=widths)
        widths[~pos.any(axis=-1)] = 1
        widths.flags.writeable = False
        return widths

    @cached_property
    def atom_buckets(self) -> tuple[AtomBucket, ...] | None:
        r"""The pairs grouped by atom width, trimmed, for models with a variable number of successors.

        Pairs whose :attr:`atom_widths` lie in :math:`(2^{j-1}, 2^j]` form one
        :class:`AtomBucket` with their first :math:`\min(2^j, K)` atoms, so a batched operator
        over all pairs gathers at most twice the real transitions instead of ``K * S * A``
        slots (92x the transitions on the csma2_6 benchmark). None when the padded layout holds
        less than :data:`BUCKET_MIN_PADDING` times the slots the widths need (rover grids): the
        padded (K, S, A) arrays are then the fast path. Computed once per SSP.
        """
        widths = self.atom_widths.ravel()
        K = self.n_successors
        if not worth_bucketing(widths, K):
            return None
        succT, probT, tcT = self._flat_atoms()
        buckets = []
        for w, idx in width_buckets(widths, K):
            tc = None if tcT is None else np.ascontiguousarray(tcT[:w, idx])
            trimmed = (np.ascontiguousarray(a[:w, idx]) for a in (succT, probT))
            buckets.append(AtomBucket(idx, *trimmed, tc))
        return tuple(buckets)

    def pair_blocks(self):
        """Yield :class:`AtomBucket` blocks that cover every pair once, atoms first: the
        :attr:`atom_buckets`, or one block of the whole padded layout when there are none.

        The one loop for graph computations over all pairs (usable actions, the starting
        policy): their work is then proportional to the transitions on PRISM-like models.
        """
        if self.atom_buckets is not None:
            yield from self.atom_buckets
            return
        yield AtomBucket(np.arange(self.n_states * self.n_actions), *self._flat_atoms())

    def _flat_atoms(self) -> list:
        """``[succT, probT, tcT]``: :attr:`atoms_first` (and the outcome costs, or None) as views
        of shape (K, S * A), flat pair index ``s * A + a``."""
        K = self.n_successors
        tc = self.outcome_cost_first
        return [*(a.reshape(K, -1) for a in self.atoms_first), None if tc is None else tc.reshape(K, -1)]

    def pair_atoms(self, pairs: np.ndarray, *, outcome_costs: bool = False) -> list:
        """The atoms of some pairs, trimmed and grouped by width as :attr:`atom_buckets` groups them.

        Parameters
        ----------
        pairs : ndarray of int, shape (n,)
            Flat pair indices ``s * A + a`` (e.g. a policy's, or the available ones).
        outcome_costs : bool, optional
            Also return the outcome costs (None without them).

        Returns
        -------
        list of ``(slots, succT, probT, tcT)``
            ``slots`` (an index array or a slice) selects entries of ``pairs``; ``succT``,
            ``probT`` (and ``tcT``) have shape (w, len(slots)), atoms first. For every pair in
            order these are the cached :attr:`atom_buckets`, or views of the padded layout (no
            copy: 10^6-cell grids). Trailing atoms of probability 0 add exactly 0 to every risk
            value, so the blocks give the padded layout's values.
        """
        K = self.n_successors
        flat = self._flat_atoms()
        if not outcome_costs:
            flat[2] = None
        if np.array_equal(pairs, np.arange(flat[0].shape[1])):  # every pair, in order
            if self.atom_buckets is None:
                return [(slice(None), *flat)]
            return [(b.pairs, b.succT, b.probT, b.tcostT if outcome_costs else None) for b in self.atom_buckets]
        widths = self.atom_widths.ravel()[pairs]
        if not worth_bucketing(widths, K):
            return [(slice(None), *(None if a is None else a[:, pairs] for a in flat))]
        return [(idx, *(None if a is None else a[:w, pairs[idx]] for a in flat)) for w, idx in width_buckets(widths, K)]

    @cached_property
    def reverse_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR-style map from a successor state to the pairs ``(s, a)`` that reach it.

        Returns ``(indptr, pairs)``: the flat pair indices ``s * A + a`` with a positive
        probability of moving to state ``t`` are ``pairs[indptr[t]:indptr[t + 1]]``. Every
        attractor computation needs it; computed once per SSP.
        """
        S, A, K = self._succ.shape
        pos = self._prob > 0
        rows = self._succ[pos].astype(np.int64)
        cols = np.broadcast_to((np.arange(S)[:, None] * A + np.arange(A)[None, :])[:, :, None], (S, A, K))[pos]
        M = sp.csr_array((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(S, S * A))
        M.sum_duplicates()
        indptr, pairs = M.indptr.astype(np.int64), M.indices.astype(np.int64)
        indptr.flags.writeable = pairs.flags.writeable = False
        return indptr, pairs

    # ------------------------------------------------------------------ conversions
    def to_dense(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(P, cost)`` with ``P`` of shape (A, S, S) and ``cost`` of shape (S, A)."""
        S, A, K = self._succ.shape
        P = np.zeros((A, S, S))
        s_idx = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K))
        a_idx = np.broadcast_to(np.arange(A)[None, :, None], (S, A, K))
        np.add.at(P, (a_idx, s_idx, self._succ), self._prob)
        return P, self._cost.copy()

    def to_sparse(self) -> list[sp.csr_array]:
        """Return the kernel as a list of one CSR array (S, S) per action."""
        return [self.transition_matrix(np.full(self.n_states, a)) for a in range(self.n_actions)]

    def policy_kernel(self, policy, *, trim: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Successors and probabilities under a stationary policy.

        Parameters
        ----------
        policy : array_like of int, shape (S,)
        trim : bool, optional
            Keep only the first :meth:`policy_width` slots, beyond which every chosen pair has
            probability 0 (on PRISM models a policy's rows need a fraction of the padded
            ``K``). Default: all ``K`` slots.

        Returns
        -------
        succ, prob : ndarray of shape (S, K), or (S, policy_width(policy)) with ``trim``
        """
        policy = self.check_policy(policy)
        rows = np.arange(self.n_states)
        if trim:
            w = self.policy_width(policy)
            return self._succ[rows, policy, :w], self._prob[rows, policy, :w]
        return self._succ[rows, policy], self._prob[rows, policy]

    def policy_width(self, policy) -> int:
        """The number of successor slots a policy's rows need: its largest :attr:`atom_widths`."""
        policy = self.check_policy(policy)
        return int(self.atom_widths[np.arange(self.n_states), policy].max())

    def policy_outcome_cost(self, policy, *, trim: bool = False) -> np.ndarray | None:
        """The outcome costs of a policy's successor slots, shape (S, K) or, with ``trim``, as
        :meth:`policy_kernel` (None without outcome costs)."""
        if self._tcost is None:
            return None
        policy = self.check_policy(policy)
        rows = np.arange(self.n_states)
        return self._tcost[rows, policy, : self.policy_width(policy)] if trim else self._tcost[rows, policy]

    def transition_matrix(self, policy, q=None) -> sp.csr_array:
        """The (S, S) transition matrix of a policy, optionally with distorted probabilities.

        Parameters
        ----------
        policy : array_like of int, shape (S,)
        q : array_like of shape (S, K), optional
            Probabilities to put on the policy's successor slots instead of the nominal
            ones (e.g. the worst-case distributions of a risk measure).
        """
        succ, prob = self.policy_kernel(policy)
        if q is not None:
            prob = np.asarray(q, dtype=np.float64)
        S, K = succ.shape
        indptr = np.arange(0, S * K + 1, K)
        M = sp.csr_array((prob.ravel(), succ.ravel(), indptr), shape=(S, S))
        M.sum_duplicates()
        return M

    def check_policy(self, policy) -> np.ndarray:
        """Validate a stationary policy and return it as an int ndarray of shape (S,)."""
        pol = np.asarray(policy)
        if pol.shape != (self.n_states,):
            raise ValueError(f"policy must have shape ({self.n_states},), got {pol.shape}")
        if not np.issubdtype(pol.dtype, np.integer):
            raise ValueError(f"policy must contain integer actions, got dtype {pol.dtype}")
        bad = np.flatnonzero((pol < 0) | (pol >= self.n_actions))
        if bad.size:
            s = int(bad[0])
            raise ValueError(f"policy[{s}] = {int(pol[s])} is not an action in [0, {self.n_actions})")
        bad = np.flatnonzero(~self._available[np.arange(self.n_states), pol])
        if bad.size:
            s = int(bad[0])
            raise ValueError(f"policy[{s}] = {int(pol[s])} is not available in state {s}")
        return pol.astype(np.intp, copy=False)

    def __repr__(self) -> str:
        g = self.goal if np.ndim(self.goal) == 0 else self._goals.tolist()
        return (
            f"SSP(n_states={self.n_states}, n_actions={self.n_actions}, K={self.n_successors}, "
            f"goal={g}, start={self.start}, max_cost={self.max_cost:g})"
        )


def check_ssp(ssp, name: str = "ssp") -> SSP:
    """``ssp`` if it is an :class:`SSP`, else a TypeError naming the argument."""
    if not isinstance(ssp, SSP):
        raise TypeError(
            f"{name} must be an ssprisk.SSP (build one with SSP.from_dense, from_sparse or from_successors), "
            f"got {type(ssp).__name__}"
        )
    return ssp


def _labels(labels, n: int, name: str) -> tuple | None:
    if labels is None:
        return None
    labels = tuple(labels)
    if len(labels) != n:
        raise InvalidSSPError(f"{name} has {len(labels)} entries, expected {n}")
    return labels
