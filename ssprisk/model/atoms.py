"""The kernel's storage, and the atom layout: pairs grouped by how many successor slots they use.

Two storages with the same methods: :class:`PaddedAtoms`, arrays of shape (S, A, K) padded
to the largest number of successors ``K`` (the fast path for grid worlds, where nearly every
pair has about ``K``), and :class:`RaggedAtoms`, CSR-style rows per pair (PRISM models: one
csma choice has 64 successors, most have one or two; memory proportional to the
transitions). Trailing slots of probability 0 never change a risk value, so pairs of similar
*atom width* are evaluated together on trimmed arrays (:attr:`ssprisk.SSP.atom_buckets`,
:meth:`ssprisk.SSP.pair_atoms`, :class:`AtomViews`): the work is then proportional to the
transitions too.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

__all__ = [
    "AtomBucket",
    "AtomViews",
    "BUCKET_MIN_PADDING",
    "PaddedAtoms",
    "RaggedAtoms",
    "RowArrays",
    "row_arrays",
    "atom_widths_of",
    "padded_from_dense",
    "padded_from_sparse",
    "segment_positions",
    "width_buckets",
    "worth_bucketing",
]


#: :attr:`SSP.atom_buckets` are used when the padded (K, S, A) layout holds at least this many
#: times the slots that the pairs' atom widths need.
BUCKET_MIN_PADDING = 2.0


def worth_bucketing(widths: np.ndarray, K: int) -> bool:
    """Whether ``K`` padded atoms hold at least :data:`BUCKET_MIN_PADDING` times the slots that
    pairs of these atom widths need (then :func:`width_buckets` pays off)."""
    return K > 2 and widths.size > 0 and K * widths.size >= BUCKET_MIN_PADDING * float(widths.sum())


def width_buckets(widths: np.ndarray, K: int):
    r"""Yield ``(w, idx)``: the flat indices ``idx`` of the widths in :math:`(w/2, w]`, for
    :math:`w = 1, 2, 4, \ldots` (the last one capped at ``K``); empty buckets are skipped."""
    lo, width = 0, 1
    while lo < K:
        hi = min(width, K)
        idx = np.flatnonzero((widths > lo) & (widths <= hi))
        if idx.size:
            yield hi, idx
        lo, width = hi, 2 * width


@dataclass(frozen=True)
class AtomBucket:
    """Pairs of similar atom width, trimmed to ``w`` atoms (see :attr:`SSP.atom_buckets`).

    Attributes
    ----------
    pairs : ndarray of int, shape (n,)
        Flat pair indices ``s * A + a``.
    succT, probT : ndarray of shape (w, n)
        Their first ``w`` successors and probabilities, atoms first.
    tcostT : ndarray of shape (w, n) or None
        Their outcome costs.
    """

    pairs: np.ndarray
    succT: np.ndarray
    probT: np.ndarray
    tcostT: np.ndarray | None = None


def padded_from_dense(Pt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Padded ``(succ, prob)`` of a dense kernel ``Pt[s, a, s']`` of shape (S, A, S)."""
    nz = Pt != 0
    K = max(1, int(nz.sum(axis=-1).max()))
    # Stable argsort of "is zero" puts the non-zeros first, in successor order.
    order = np.argsort(~nz, axis=-1, kind="stable")[..., :K]
    prob = np.take_along_axis(Pt, order, axis=-1)
    return np.where(prob != 0, order, np.arange(Pt.shape[0])[:, None, None]), prob


def padded_from_sparse(mats: list) -> tuple[np.ndarray, np.ndarray]:
    """Padded ``(succ, prob)`` of one canonical CSR matrix (S, S) per action."""
    S, A = mats[0].shape[0], len(mats)
    K = max(1, max(int(np.diff(M.indptr).max()) if M.nnz else 1 for M in mats))
    succ = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K)).copy()
    prob = np.zeros((S, A, K))
    for a, M in enumerate(mats):
        counts = np.diff(M.indptr)
        rows = np.repeat(np.arange(S), counts)
        slot = np.arange(M.nnz) - np.repeat(M.indptr[:-1], counts)
        succ[rows, a, slot] = M.indices
        prob[rows, a, slot] = M.data
    return succ, prob


def segment_positions(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``concatenate([arange(b, b + n) for b, n in zip(starts, lengths)])``, vectorized: the
    flat positions of some CSR rows' entries (int64)."""
    return np.repeat(starts - np.cumsum(lengths) + lengths, lengths) + np.arange(int(lengths.sum()))


def atom_widths_of(prob: np.ndarray) -> np.ndarray:
    """One past each row's last positive atom, int32 of the shape of ``prob`` without its last axis
    (1 for a row without one); computed in place, 16 MB on a 10^6-cell grid."""
    K = prob.shape[-1]
    pos = prob > 0
    widths = np.argmax(pos[..., ::-1], axis=-1).astype(np.int32)
    np.subtract(K, widths, out=widths)
    widths[~pos.any(axis=-1)] = 1
    return widths


class PaddedAtoms:
    """The kernel stored padded: arrays ``succ``, ``prob`` (and ``tcost``) of shape (S, A, K).

    The fast path for models whose pairs all have about ``K`` successors (rover grids): the
    Bellman operator gathers ``J[succ]`` over the whole (K, S, A) layout (:meth:`first`).
    :class:`RaggedAtoms` has the same methods.
    """

    def __init__(self, succ: np.ndarray, prob: np.ndarray, tcost: np.ndarray | None):
        self.succ, self.prob, self.tcost = succ, prob, tcost
        self._first = None

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays (and the atoms-first copy, once built)."""
        held = [self.succ, self.prob, self.tcost, *(self._first or ())]
        return sum(a.nbytes for a in held if a is not None)

    def padded(self, parts: tuple = (0, 1, 2)) -> list:
        """``[succ, prob, tcost]`` of shape (S, A, K) (``tcost`` None without outcome costs).

        All three are stored, so ``parts`` (which :class:`RaggedAtoms` builds) is ignored.
        """
        return [self.succ, self.prob, self.tcost]

    def first(self) -> list:
        """:meth:`padded` atoms first, contiguous (K, S, A); computed once."""
        if self._first is None:
            first = [None if a is None else np.ascontiguousarray(np.moveaxis(a, -1, 0)) for a in self.padded()]
            for a in first:
                if a is not None:
                    a.flags.writeable = False
            self._first = first
        return self._first

    def gather(self, pairs: np.ndarray, w: int) -> list:
        """``[succT, probT, tcT]`` of shape (w, len(pairs)): the first ``w`` slots of some pairs."""
        K = self.succ.shape[-1]
        return [None if a is None else np.ascontiguousarray(a.reshape(K, -1)[:w, pairs]) for a in self.first()]

    def rows(self, pairs: np.ndarray, w: int) -> list:
        """``[succ, prob, tcost]`` of shape (len(pairs), w): some pairs' rows, first ``w`` slots."""
        K = self.succ.shape[-1]
        return [None if a is None else a.reshape(-1, K)[pairs, :w] for a in self.padded()]

    def positive(self, probabilities: bool = True) -> tuple:
        """``(pairs, succ, prob)`` of every slot of positive probability, in pair order (``prob``
        None without ``probabilities``)."""
        flat = np.flatnonzero(self.prob > 0)  # one index array (np.nonzero would make two)
        succ, prob = self.succ.ravel()[flat], self.prob.ravel()[flat] if probabilities else None
        return np.floor_divide(flat, self.succ.shape[-1], out=flat), succ, prob


@dataclass(frozen=True)
class RaggedAtoms:
    r"""The kernel stored ragged (CSR-style): memory proportional to the transitions.

    Pair ``p = s * A + a`` owns the slots ``indptr[p]:indptr[p + 1]`` of the flat arrays: its
    atoms, in the canonical order of the padded layout (successors increasing, every slot of
    positive probability). Gathering ``w`` slots of some pairs gives exactly the padded
    layout's first ``w`` slots (:meth:`gather`): slots past a pair's width are padding that
    points at the pair's own state with probability and outcome cost 0.

    Attributes
    ----------
    indptr : ndarray of int64, shape (S * A + 1,)
    succ, prob : ndarray of shape (n_atoms,)
    tcost : ndarray of shape (n_atoms,) or None
        Outcome costs.
    n_actions, K : int
        The number of actions, and the width of the padded layout (:meth:`padded`).
    """

    indptr: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    tcost: np.ndarray | None
    n_actions: int
    K: int

    @classmethod
    def from_padded(cls, succ: np.ndarray, prob: np.ndarray, tcost: np.ndarray | None, widths: np.ndarray):
        """The ragged copy of a canonical padded kernel ``(S, A, K)`` with its atom widths ``(S, A)``."""
        keep = np.arange(succ.shape[-1]) < widths[..., None]
        indptr = np.zeros(widths.size + 1, dtype=np.int64)
        np.cumsum(widths.ravel(), out=indptr[1:])
        return cls.of(indptr, succ[keep], prob[keep], None if tcost is None else tcost[keep], *succ.shape[1:])

    @classmethod
    def of(cls, indptr, succ, prob, tcost, n_actions: int, K: int):
        """The storage of canonical flat arrays (made read-only)."""
        for a in (indptr, succ, prob, tcost):
            if a is not None:
                a.flags.writeable = False
        return cls(indptr, succ, prob, tcost, n_actions, K)

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        return sum(a.nbytes for a in (self.indptr, self.succ, self.prob, self.tcost) if a is not None)

    def gather(self, pairs: np.ndarray, w: int) -> list:
        """``[succT, probT, tcT]`` of shape (w, len(pairs)), atoms first (``tcT`` None without
        outcome costs): the first ``w`` slots of each pair as the padded layout holds them."""
        return self._scatter(pairs, w, rows_first=False)

    def _scatter(self, pairs, w: int, rows_first: bool, parts: tuple = (0, 1, 2)) -> list:
        """The padding first (own state, probability 0), then each pair's real slots written in:
        a fill of the output plus work in proportion to the transitions. Only the arrays
        listed in ``parts`` (0 succ, 1 prob, 2 tcost) are built; the others are None."""
        pairs = np.asarray(pairs, dtype=np.int64)
        n = pairs.size
        start = self.indptr[pairs]
        length = np.minimum(self.indptr[pairs + 1] - start, w)
        src = segment_positions(start, length)  # each real slot, its pair and its slot k
        col = np.repeat(np.arange(n), length)
        k = src - np.repeat(start, length)
        at = (col, k) if rows_first else (k, col)
        own = (pairs // self.n_actions).astype(self.succ.dtype)
        shape = (n, w) if rows_first else (w, n)
        out = [np.array(np.broadcast_to(own[:, None] if rows_first else own, shape)) if 0 in parts else None]
        out += [None if a is None or i not in parts else np.zeros(shape) for i, a in ((1, self.prob), (2, self.tcost))]
        for o, a in zip(out, (self.succ, self.prob, self.tcost), strict=True):
            if o is not None:
                o[at] = a[src]
        return out

    def padded(self, parts: tuple = (0, 1, 2)) -> list:
        """``[succ, prob, tcost]`` as the padded layout of width ``K``, (S, A, K), built anew.

        Only the arrays listed in ``parts`` (0 succ, 1 prob, 2 tcost) are built, the others
        are None: ``SSP.succ`` on a ragged model does not also pay for ``prob``.
        """
        S = (self.indptr.size - 1) // self.n_actions
        out = [
            None if a is None else a.reshape(S, self.n_actions, self.K)
            for a in self._scatter(np.arange(S * self.n_actions), self.K, rows_first=True, parts=parts)
        ]
        for a in out:
            if a is not None:
                a.flags.writeable = False
        return out

    def first(self) -> list:
        """``[succT, probT, tcT]`` atoms first, (K, S, A), built anew."""
        S = (self.indptr.size - 1) // self.n_actions
        return [
            None if a is None else a.reshape(self.K, S, self.n_actions)
            for a in self.gather(np.arange(S * self.n_actions), self.K)
        ]

    def rows(self, pairs: np.ndarray, w: int) -> list:
        """``[succ, prob, tcost]`` of shape (len(pairs), w): some pairs' rows, first ``w`` slots."""
        return self._scatter(pairs, w, rows_first=True)

    def positive(self, probabilities: bool = True) -> tuple:
        """``(pairs, succ, prob)`` of every slot of positive probability, in pair order (``prob``
        None without ``probabilities``)."""
        # every stored slot has positive probability (canonical rows: zeros dropped)
        pairs = np.repeat(np.arange(self.indptr.size - 1), np.diff(self.indptr))
        return pairs, self.succ, self.prob if probabilities else None


class AtomViews:
    """The views of a stored kernel that the solvers use, whatever its storage: atoms first,
    by width bucket, as rows, as edges. A base class of :class:`ssprisk.SSP`, which provides
    ``_atoms`` (a :class:`PaddedAtoms` or :class:`RaggedAtoms`), ``_widths`` (S, A),
    ``n_states``, ``n_actions``, ``n_successors`` and ``storage``.
    """

    @property
    def atoms_first(self) -> tuple[np.ndarray, np.ndarray]:
        """``(succ, prob)`` as contiguous, read-only arrays of shape (K, S, A).

        The layout of the Bellman operator's gather ``J[succ]`` over all pairs: each atom's
        values are one contiguous row for the batched risk kernels. Computed once per SSP on
        padded storage; built on each access when ragged (the operators then use
        :attr:`atom_buckets`).
        """
        return tuple(self._atoms.first()[:2])

    @property
    def atom_widths(self) -> np.ndarray:
        """Read-only int32 array of shape (S, A): one past each pair's last positive-probability atom.

        Atoms beyond it have probability 0 and never change a risk value, so the batched
        kernels evaluate pairs of similar width together on trimmed arrays
        (:func:`ssprisk.operators.bellman.kernel_values`).
        """
        return self._widths

    @cached_property
    def atom_buckets(self) -> tuple[AtomBucket, ...] | None:
        r"""The pairs grouped by atom width, trimmed, for models with a variable number of successors.

        Pairs whose :attr:`atom_widths` lie in :math:`(2^{j-1}, 2^j]` form one
        :class:`AtomBucket` with their first :math:`\min(2^j, K)` atoms, so a batched operator
        over all pairs gathers at most twice the real transitions instead of ``K * S * A``
        slots. None on padded storage holding
        less than :data:`BUCKET_MIN_PADDING` times the slots the widths need (rover grids): the
        padded (K, S, A) arrays are then the fast path. Computed once per SSP.
        """
        widths = self._widths.ravel()
        K = self.n_successors
        if self.storage == "padded" and not worth_bucketing(widths, K):
            return None
        return tuple(AtomBucket(idx, *self._atoms.gather(idx, w)) for w, idx in width_buckets(widths, K))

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
        """``[succT, probT, tcT]`` of the padded storage: :attr:`atoms_first` as views of shape
        (K, S * A), flat pair index ``s * A + a`` (``tcT`` None without outcome costs)."""
        K = self.n_successors
        return [None if a is None else a.reshape(K, -1) for a in self._atoms.first()]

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
        if np.array_equal(pairs, np.arange(self.n_states * self.n_actions)):  # every pair, in order
            if self.atom_buckets is None:
                flat = self._flat_atoms()
                return [(slice(None), *flat[:2], flat[2] if outcome_costs else None)]
            return [(b.pairs, b.succT, b.probT, b.tcostT if outcome_costs else None) for b in self.atom_buckets]
        widths = self._widths.ravel()[pairs]
        if widths.size == 0 or (self.storage == "padded" and not worth_bucketing(widths, K)):
            blocks = [(slice(None), *self._atoms.gather(pairs, K))]
        else:
            blocks = [(idx, *self._atoms.gather(pairs[idx], w)) for w, idx in width_buckets(widths, K)]
        return blocks if outcome_costs else [(*b[:3], None) for b in blocks]

    def positive_atoms(self, *, probabilities: bool = True) -> tuple:
        """Every transition of positive probability: ``(pairs, succ, prob)``, flat arrays in pair
        order (pair ``s * A + a``), the kernel as a list of edges; ``prob`` is None without
        ``probabilities`` (a graph needs only the edges: 10^7 of them on a 10^6-cell grid)."""
        return self._atoms.positive(probabilities)

    @cached_property
    def reverse_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR-style map from a successor state to the pairs ``(s, a)`` that reach it.

        Returns ``(indptr, pairs)``: the flat pair indices ``s * A + a`` with a positive
        probability of moving to state ``t`` are ``pairs[indptr[t]:indptr[t + 1]]``. Every
        attractor computation needs it; computed once per SSP.
        """
        cols, rows, _ = self.positive_atoms(probabilities=False)
        M = sp.csr_array((np.ones(rows.size, dtype=np.int8), (rows.astype(np.int64), cols)),
                         shape=(self.n_states, self._widths.size))  # fmt: skip
        M.sum_duplicates()
        indptr, pairs = M.indptr.astype(np.int64), M.indices.astype(np.int64)
        indptr.flags.writeable = pairs.flags.writeable = False
        return indptr, pairs

    def pair_rows(self, pairs: np.ndarray, width: int | None = None, *, outcome_costs: bool = False) -> list:
        """``[succ, prob]`` (and the outcome costs, or None) of some pairs' rows, shape (n, width).

        ``pairs`` are flat indices ``s * A + a``; ``width`` defaults to their largest
        :attr:`atom_widths`, beyond which every slot has probability 0. The slots are the
        padded layout's, whatever the :attr:`storage`.
        """
        pairs = np.asarray(pairs, dtype=np.int64)
        if width is None:
            width = int(self._widths.ravel()[pairs].max()) if pairs.size else 1
        rows = self._atoms.rows(pairs, width)
        return rows if outcome_costs else rows[:2]


@dataclasses.dataclass(frozen=True)
class RowArrays:
    """The available state-action pairs of an SSP as flat rows (:attr:`SSP.row_arrays`).

    State ``s`` owns the rows ``state_ptr[s]:state_ptr[s + 1]``, in action order; row ``r`` is
    the pair ``(state[r], action[r])`` (flat index ``pair[r]``) and owns the atoms
    ``atom_ptr[r]:atom_ptr[r + 1]`` of ``succ`` and ``prob`` (positive probabilities, distinct
    successors in increasing order); ``cost[r]`` is its expected step cost.
    """

    state_ptr: np.ndarray
    state: np.ndarray
    action: np.ndarray
    pair: np.ndarray
    atom_ptr: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    cost: np.ndarray


def row_arrays(
    pairs: np.ndarray, succ: np.ndarray, prob: np.ndarray, available: np.ndarray, cost: np.ndarray
) -> RowArrays:
    """:class:`RowArrays` from the positive atoms in pair order (``pairs``, ``succ``, ``prob``, as
    :meth:`AtomViews.positive_atoms` gives them), the mask of available pairs (S, A) and the
    expected step costs (S, A); read-only arrays."""
    S, A = available.shape
    avail = available.ravel()
    keep = avail[pairs]
    pairs, succ, prob = pairs[keep], succ[keep], prob[keep]
    row_pair = np.flatnonzero(avail)
    atom_ptr = np.zeros(row_pair.size + 1, dtype=np.int64)
    np.cumsum(np.bincount(pairs, minlength=S * A)[row_pair], out=atom_ptr[1:])
    state_ptr = np.zeros(S + 1, dtype=np.int64)
    np.cumsum(available.sum(axis=1), out=state_ptr[1:])
    arrays = RowArrays(state_ptr, row_pair // A, row_pair % A, row_pair, atom_ptr, succ.astype(np.int64),
                       prob.astype(np.float64), np.asarray(cost, dtype=np.float64).ravel()[row_pair])  # fmt: skip
    for f in dataclasses.fields(arrays):
        getattr(arrays, f.name).flags.writeable = False
    return arrays
