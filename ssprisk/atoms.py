"""The atom layout of a padded kernel: pairs grouped by how many successor slots they use.

PRISM models store every state-action pair padded to the largest number of successors ``K``
(one csma choice has 64, most have one or two). Trailing slots of probability 0 never change a
risk value, so pairs of similar *atom width* are evaluated together on trimmed arrays
(:attr:`ssprisk.SSP.atom_buckets`, :meth:`ssprisk.SSP.pair_atoms`): the work is then
proportional to the transitions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AtomBucket", "BUCKET_MIN_PADDING", "width_buckets", "worth_bucketing"]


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
