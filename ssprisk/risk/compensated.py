r"""Double-double arithmetic for residuals beyond float64's round-off (error-free transformations).

A value is a pair ``(hi, lo)`` of float64 arrays with :math:`x = hi + lo` exactly and
:math:`|lo| \le \epsilon_{\mathrm{mach}} |hi|/2`: about 32 significant digits. The two
error-free transformations are Knuth's ``two_sum`` (:math:`a + b = s + e` exactly) and
Dekker's ``two_prod`` (:math:`ab = p + e` exactly, by splitting each factor into two 26-bit
halves; valid while :math:`|a|, |b| < 10^{290}`). Each double-double operation then errs by
a few :math:`\epsilon_{\mathrm{mach}}^2` relative to its operands (Dekker 1971; Shewchuk
1997), so a sum of :math:`K` products is within :math:`4K\epsilon_{\mathrm{mach}}^2
\sum_k |a_k b_k|` of the exact value.

The certificate needs it where the values are huge and the residuals tiny: :math:`c + \rho(J -
J(s))` for values of :math:`10^{13}` whose differences are of the same size (a state next to
the goal in a long protocol), where float64 leaves an error of :math:`10^{-3}` on a residual
that must be certified to :math:`10^{-6}`. See :meth:`ssprisk.RiskMeasure.precise_kernel`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SPLIT_LIMIT", "dd_add", "dd_div", "dd_dot", "dd_mul", "dd_pos", "dd_scale", "dd_sub", "two_prod", "two_sum"]

_SPLITTER = 134217729.0  # 2^27 + 1
#: Largest magnitude :func:`two_prod` splits without overflow.
SPLIT_LIMIT = 1e290


def two_sum(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(s, e)`` with ``s = fl(a + b)`` and ``a + b = s + e`` exactly (Knuth)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _split(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = _SPLITTER * a
    hi = t - (t - a)
    return hi, a - hi


def two_prod(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p, e)`` with ``p = fl(a b)`` and ``a b = p + e`` exactly (Dekker), for ``|a|, |b| <``
    :data:`SPLIT_LIMIT`."""
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _renorm(hi: np.ndarray, lo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = hi + lo
    return s, lo - (s - hi)


def dd_add(x: tuple, y: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``x + y`` of two double-doubles."""
    s, e = two_sum(x[0], y[0])
    return _renorm(s, e + (x[1] + y[1]))


def dd_sub(x: tuple, y: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``x - y`` of two double-doubles."""
    return dd_add(x, (-y[0], -y[1]))


def dd_scale(x: tuple, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x * b`` of a double-double and a float64 array."""
    p, e = two_prod(x[0], b)
    return _renorm(p, e + x[1] * b)


def dd_mul(x: tuple, y: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``x * y`` of two double-doubles."""
    p, e = two_prod(x[0], y[0])
    return _renorm(p, e + (x[0] * y[1] + x[1] * y[0]))


def dd_div(x: tuple, b: float) -> tuple[np.ndarray, np.ndarray]:
    """``x / b`` of a double-double and a positive float."""
    q = x[0] / b
    p, e = two_prod(q, np.full_like(q, b))
    r = ((x[0] - p) - e + x[1]) / b
    return _renorm(q, r)


def dd_dot(pT: np.ndarray, dT: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``sum_k p_k d_k`` over the leading (atom) axis, for float64 ``p`` and double-double ``d``."""
    acc = (np.zeros(pT.shape[1:]), np.zeros(pT.shape[1:]))
    for k in range(pT.shape[0]):
        acc = dd_add(acc, dd_scale((dT[0][k], dT[1][k]), pT[k]))
    return acc


def dd_pos(x: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The positive part ``max(x, 0)`` of a double-double (its sign is the high part's, or the low
    part's where the high part is 0)."""
    up = (x[0] > 0) | ((x[0] == 0) & (x[1] > 0))
    return np.where(up, x[0], 0.0), np.where(up, x[1], 0.0)
