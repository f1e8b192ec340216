r"""CVaR and EVaR of many short distributions at once: values, worst-case distributions, roots.

**CVaR.** For one distribution :math:`(v_k, p_k)_{k<K}` sorted by decreasing value (stably:
equal values keep their order), the maximizer of the CVaR envelope fills the upper bound
:math:`p/\varepsilon` greedily,

.. math::
    w_k = \max\big(0, \min(p_k, \varepsilon - P_{<k})\big), \qquad q_k = w_k / \varepsilon,
    \qquad \mathrm{CVaR}_\varepsilon = \frac{1}{\varepsilon} \sum_k w_k v_k,

with :math:`P_{<k}` the mass of the atoms before :math:`k` (Rockafellar & Uryasev, 2002; see
:class:`ssprisk.CVaR`). Every kernel computes :math:`P_{<k}` as a running sum and the value as
one straight sum of :math:`w_k v_k` in sorted order, divided once by :math:`\varepsilon`; so
:func:`cvar_values`, :func:`cvar_values_checked` and the value of :func:`cvar_worst_case` agree
to the bit. Against exact arithmetic, :math:`P_{<k}` is within :math:`K u` (:math:`u =
2^{-53}`), which moves only the weight of the atom where the fill stops, and the value is within
:math:`O(K u)\,(\sum_k q_k |v_k| + |v_{\text{edge}}| / \varepsilon)`, the scale of
:meth:`ssprisk.CVaR.rounding_scale`.

The sort is an odd-even transposition network (:math:`K` rounds of compare-exchanges of
neighbours, which never exchange equal values) run on blocks of :data:`_BLOCK` distributions
that stay in cache, each compare-exchange a branch-free select across the block, which
vectorizes (a sort per distribution branches on every comparison and is slower).

The public ``CVaR.value`` goes through :func:`cvar_values_checked`, which reads the rows in
order, checks the common case of the input (as :func:`plainly_valid`) and computes the values
in the same pass (the :meth:`ssprisk.RiskMeasure.checked_value_kernel` hook).

**EVaR.** :func:`evar_columns` is :class:`ssprisk.EVaR`'s algorithm, its safeguarded Newton
iteration on :math:`\log z` for the root of :math:`\mathrm{KL}(q_z \| p) = \ln(1/\varepsilon)`,
one column at a time; a column still open after ``max_iter`` Newton steps is bisected until its
own bracket is below ``rtol``. Its sums over the atoms are straight sums of terms of one sign
(:math:`p_k e^{t y_k} > 0`, :math:`p_k \operatorname{expm1}(t y_k) \le 0` on the scaled values
:math:`y \le 0`), so each has a relative error below :math:`K u` and needs no compensation;
the certified EVaR (:meth:`ssprisk.EVaR.precise_kernel`) takes the root only as a starting
point and bounds its own error at any root. ``tests/test_risk.py`` checks the values against
independent methods (1-D minimization, golden section, the Newton fixed point).
"""

from __future__ import annotations

import math

import numpy as np
from numba import types

from ._jit import kernel

# Explicit signatures over read-only arrays of any layout, which every float64 array matches:
# one compilation per kernel, when the module first loads (then from the cache).
_IN2 = types.Array(types.float64, 2, "A", readonly=True)
_VALUES = types.float64[:](_IN2, _IN2, types.float64)
_WORST = types.Tuple((types.float64[:], types.float64[:, :]))(_IN2, _IN2, types.float64)
_CHECKED = types.Tuple((types.float64[:], types.boolean))(_IN2, _IN2, types.float64, types.float64)

__all__ = ["cvar_values", "cvar_values_checked", "cvar_worst_case", "plainly_valid", "evar_columns"]


#: columns sorted together: the compare-exchanges run across a block, branch-free, in cache
_BLOCK = 256


@kernel()
def _sorted_block(vT, pT, start, m, vs, ps):
    """Copy columns ``start .. start + m`` of the atoms-first ``vT``, ``pT`` (shape (K, n)) into
    ``vs``, ``ps`` (shape (K, block)) and sort them with :func:`_network`."""
    K = vT.shape[0]
    for k in range(K):
        for i in range(m):
            vs[k, i] = vT[k, start + i]
            ps[k, i] = pT[k, start + i]
    _network(vs, ps, m)


@kernel()
def _network(vs, ps, m):
    """Sort the first ``m`` columns of ``vs`` (shape (K, block)) by decreasing value, in place,
    with ``ps`` permuted alongside.

    An odd-even transposition network: K rounds of compare-exchanges of neighbours, which sort
    any K values. A pair is exchanged only if the first value is strictly smaller, so equal
    values keep their order (the sort is stable). Each compare-exchange is a select across the
    block, without branches, which vectorizes.
    """
    K = vs.shape[0]
    for r in range(K):
        for a in range(r % 2, K - 1, 2):
            for i in range(m):
                x, y = vs[a, i], vs[a + 1, i]
                px, py = ps[a, i], ps[a + 1, i]
                swap = x < y
                vs[a, i] = y if swap else x
                vs[a + 1, i] = x if swap else y
                ps[a, i] = py if swap else px
                ps[a + 1, i] = px if swap else py


@kernel()
def _fill(vs, ps, m, eps, before, total, out, start):
    r"""``out[start + i]`` for ``i < m``: the CVaR of sorted column ``i`` of ``vs``, ``ps``,
    :math:`\frac{1}{\varepsilon}\sum_k w_k v_k` with :math:`w_k = \max(0, \min(p_k, \varepsilon -
    P_{<k}))`, the running mass :math:`P_{<k}` in ``before`` and the sum in ``total`` (scratch
    of shape (block,))."""
    before[:m] = 0.0
    total[:m] = 0.0
    for k in range(vs.shape[0]):
        for i in range(m):
            w = max(0.0, min(ps[k, i], eps - before[i]))
            total[i] += w * vs[k, i]
            before[i] += ps[k, i]
    for i in range(m):
        out[start + i] = total[i] / eps


@kernel(_VALUES)
def cvar_values(vT, pT, eps):
    r""":math:`\mathrm{CVaR}_\varepsilon` of each column of the atoms-first ``vT``, ``pT``.

    Parameters
    ----------
    vT, pT : ndarray of float64, shape (K, n)
        Values and probabilities (trusted: no NaN, columns of ``pT`` summing to 1).
    eps : float in (0, 1)

    Returns
    -------
    ndarray of shape (n,)
    """
    K, N = vT.shape
    out = np.empty(N)
    vs, ps = np.empty((K, _BLOCK)), np.empty((K, _BLOCK))
    before, total = np.empty(_BLOCK), np.empty(_BLOCK)
    for start in range(0, N, _BLOCK):
        m = min(_BLOCK, N - start)
        _sorted_block(vT, pT, start, m, vs, ps)
        _fill(vs, ps, m, eps, before, total, out, start)
    return out


@kernel(_CHECKED)
def cvar_values_checked(v, p, eps, tol):
    r""":func:`cvar_values` of the rows of the atoms-last ``v``, ``p``, validated in the same pass.

    Parameters
    ----------
    v, p : ndarray of float64, shape (n, K)
    eps : float in (0, 1)
    tol : float
        The tolerance of the row sums of ``p``.

    Returns
    -------
    values : ndarray of shape (n,)
        Equal to :func:`cvar_values` of ``v.T``, ``p.T`` to the bit when ``ok``; unset otherwise.
    ok : bool
        :func:`plainly_valid` of ``v``, ``p``: when False the caller takes the full checks.

    Notes
    -----
    Each row is read once, in order, checked and copied into the sorting block; the atoms-first
    kernel on atoms-last input would read it with strides.
    """
    N, K = v.shape
    out = np.empty(N)
    vs, ps = np.empty((K, _BLOCK)), np.empty((K, _BLOCK))
    before, total = np.empty(_BLOCK), np.empty(_BLOCK)
    if N == 0 or K == 0:
        return out, False
    for start in range(0, N, _BLOCK):
        m = min(_BLOCK, N - start)
        # plainly_valid's check, fused with the copy into the block
        for i in range(m):
            mass = 0.0
            for k in range(K):
                x, q = v[start + i, k], p[start + i, k]
                if not q > 0.0 or x != x:
                    return out, False
                vs[k, i], ps[k, i] = x, q
                mass += q
            if not abs(mass - 1.0) <= tol:
                return out, False
        _network(vs, ps, m)
        _fill(vs, ps, m, eps, before, total, out, start)
    return out, True


@kernel(_WORST)
def cvar_worst_case(v, p, eps):
    r"""The CVaR value and maximizer :math:`q^\star` of each row.

    Parameters
    ----------
    v, p : ndarray of float64, shape (n, K)
        Atoms last (trusted, as for :func:`cvar_values`).
    eps : float in (0, 1)

    Returns
    -------
    value : ndarray of shape (n,)
        :math:`\frac{1}{\varepsilon}\sum_k w_k v_k`, equal to :func:`cvar_values` of the same
        rows to the bit; it equals :math:`\langle q^\star, v\rangle` up to round-off.
    q : ndarray of shape (n, K)
        :math:`q^\star_k = w_k / \varepsilon` at the atom's own position: :math:`0 \le q^\star
        \le p / \varepsilon`, and :math:`\sum_k q^\star_k = 1` up to round-off.
    """
    N, K = v.shape
    value = np.empty(N)
    q = np.empty((N, K))
    vs, ps, atom = np.empty((K, _BLOCK)), np.empty((K, _BLOCK)), np.empty((K, _BLOCK))
    before, total = np.empty(_BLOCK), np.empty(_BLOCK)
    for start in range(0, N, _BLOCK):
        m = min(_BLOCK, N - start)
        for i in range(m):
            for k in range(K):
                vs[k, i], atom[k, i] = v[start + i, k], k
        _network(vs, atom, m)  # the atoms' indices in sorted order (exact as floats)
        before[:m] = 0.0
        total[:m] = 0.0
        for k in range(K):
            for i in range(m):
                pk = p[start + i, int(atom[k, i])]
                w = max(0.0, min(pk, eps - before[i]))
                total[i] += w * vs[k, i]
                before[i] += pk
                ps[k, i] = w / eps
        for i in range(m):
            value[start + i] = total[i] / eps
            for k in range(K):
                q[start + i, int(atom[k, i])] = ps[k, i]
    return value, q


@kernel(types.boolean(_IN2, _IN2, types.float64))
def plainly_valid(v, p, tol):
    """Whether ``v``, ``p`` (shape (n, K), n, K > 0) are the common case of a valid input: every
    probability positive, every row of ``p`` summing to 1 within ``tol`` (a straight sum), no
    value NaN. A NaN or infinite probability fails the row sum."""
    N, K = p.shape
    if N == 0 or K == 0:
        return False
    for n in range(N):
        total = 0.0
        for k in range(K):
            if not p[n, k] > 0.0 or v[n, k] != v[n, k]:
                return False
            total += p[n, k]
        if not abs(total - 1.0) <= tol:
            return False
    return True


# error_model="numpy": a division by zero gives inf or NaN (IEEE), it does not raise
@kernel(error_model="numpy")
def _kl_gap(logt, y, p, target):
    r""":math:`g = \mathrm{KL}(q_t \| p) - \ln(1/\varepsilon)` and :math:`dg / d\log t` for one
    distribution ``y``, ``p`` (shape (K,), :math:`y \le 0`), at :math:`t = e^{\log t}`.

    With :math:`w_k = p_k e^{t y_k}`, :math:`Z = \sum_k w_k`, :math:`m = \sum_k w_k y_k / Z` and
    :math:`\sigma^2 = \sum_k w_k y_k^2 / Z - m^2` (the mean and variance of :math:`y` under
    :math:`q_t = w / Z`): :math:`g = t m - \log Z - \ln(1/\varepsilon)` and :math:`dg/d\log t =
    t^2 \sigma^2` (``target`` is :math:`\ln(1/\varepsilon)`; :math:`\sigma^2` clipped at 0).
    """
    t = math.exp(logt)
    Z = first = second = 0.0
    for k in range(y.shape[0]):
        w = p[k] * math.exp(t * y[k])  # y <= 0 and t > 0: no overflow
        wy = w * y[k]
        Z += w
        first += wy
        second += wy * y[k]
    m = first / Z
    var = max(second / Z - m * m, 0.0)
    return t * m - math.log(Z) - target, t * t * var


@kernel(error_model="numpy")
def _evar_root(y, p, target, t0, rtol, max_iter):
    r"""The root :math:`t > 0` of :math:`\mathrm{KL}(q_t \| p) = \ln(1/\varepsilon)` (``target``)
    of one distribution (shape (K,), :math:`y \le 0`).

    The safeguarded Newton iteration on :math:`\log t` of :class:`ssprisk.EVaR`, started from
    ``t0`` if it is finite and positive, else from :math:`\sqrt{2 \ln(1/\varepsilon) /
    \operatorname{Var}_p y}` (:math:`\mathrm{KL} \approx t^2 \operatorname{Var}_p y / 2` for
    small :math:`t`): the bracket :math:`[-60, 80]` of :math:`\log t` shrinks at every step, a
    step that leaves it goes halfway to its end, 2-cycles are broken at the midpoint from the
    eighth step on; a root still open after ``max_iter`` steps is bisected until its bracket is
    below ``rtol``.
    """
    mean = second = 0.0
    for k in range(y.shape[0]):
        py = p[k] * y[k]
        mean += py
        second += py * y[k]
    var_p = max(second - mean**2, 1e-300)
    guess = math.log(math.sqrt(2.0 * target / var_p))
    if math.isfinite(t0) and t0 > 0:
        guess = math.log(t0)
    logt = min(max(guess, -59.0), 79.0)
    lo, hi, prev, flips = -60.0, 80.0, np.nan, 0
    for it in range(max_iter):
        g, dg = _kl_gap(logt, y, p, target)
        if g < 0:
            lo = logt
        if g > 0:
            hi = logt
        raw = logt - g / dg
        new = raw if math.isfinite(raw) else 0.5 * (lo + hi)
        new = 0.5 * (logt + hi) if new >= hi else (0.5 * (logt + lo) if new <= lo else new)
        if it >= 7:  # break Newton 2-cycles (KL is convex-concave in log t)
            newton = math.isfinite(raw) and raw < hi and raw > lo
            d = new - logt
            flip = newton and d * prev < 0 and abs(d) > 0.5 * abs(prev)
            flips = flips + 1 if flip else 0
            cycle = flips >= 2
            if cycle:
                new, flips = 0.5 * (lo + hi), 0
            prev = new - logt if (newton and not cycle) else np.nan
        if abs(new - logt) <= rtol or abs(g) <= 1e-15 * target or hi - lo <= rtol:
            return math.exp(new)
        logt = new
    mid = 0.5 * (lo + hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if hi - lo <= rtol:
            break
        g, _ = _kl_gap(mid, y, p, target)
        if g < 0:
            lo = mid
        if g > 0:
            hi = mid
        if g == 0:
            lo = hi = mid
    return math.exp(mid)


@kernel(error_model="numpy")
def evar_columns(vT, pT, eps, rtol, max_iter, hint, want_q):
    r""":math:`\mathrm{EVaR}_\varepsilon` of each column of the atoms-first ``vT``, ``pT``: its
    value, worst-case distribution and root.

    The algorithm of :class:`ssprisk.EVaR`. A column whose maximal atoms hold mass at least
    :math:`\varepsilon`, or with one value, has the maximum as its value (the infimum is not
    attained; :math:`q` is :math:`p` restricted to the maximal atoms). Otherwise the values are
    scaled into :math:`y = (v - \max v) / R \in [-1, 0]`, :math:`R` the range, the root
    :math:`t` of :func:`_evar_root` is found in those units (warm-started from ``hint``), and
    the value is :math:`\max v + R\,(\log \mathbb E_p e^{t y} + \ln(1/\varepsilon)) / t`
    (:func:`_log_mgf`).

    Parameters
    ----------
    vT, pT : ndarray of float64, shape (K, n)
        Values and probabilities (trusted: no NaN, columns of ``pT`` summing to 1).
    eps : float in (0, 1)
    rtol : float
        The tolerance of the root in :math:`\log t`.
    max_iter : int
        Newton steps before bisection.
    hint : ndarray of float64, shape (n,)
        A root :math:`z^\star` in the units of ``v`` to start from (NaN: none).
    want_q : bool

    Returns
    -------
    value : ndarray of shape (n,)
    q : ndarray of shape (K, n), or (K, 0) without ``want_q``
        The worst case :math:`q \propto p\, e^{z^\star v}`.
    root : ndarray of shape (n,)
        :math:`z^\star = t / R` in the units of ``v`` (NaN on the columns without a root).
    """
    K, N = vT.shape
    target, log_eps = -math.log(eps), math.log(eps)
    value, root = np.empty(N), np.full(N, np.nan)
    q = np.zeros((K, N if want_q else 0))
    y, p = np.empty(K), np.empty(K)
    for n in range(N):
        vmax, vmin = -np.inf, np.inf
        for k in range(K):
            if pT[k, n] > 0:
                vmax, vmin = max(vmax, vT[k, n]), min(vmin, vT[k, n])
        at_max = 0.0  # the mass of the maximal atoms
        for k in range(K):
            if pT[k, n] > 0 and vT[k, n] == vmax:
                at_max += pT[k, n]
        value[n] = vmax
        if eps <= at_max or vmax == vmin:
            if want_q:
                for k in range(K):
                    if pT[k, n] > 0 and vT[k, n] == vmax:
                        q[k, n] = pT[k, n] / max(at_max, 1e-300)
            continue
        r = vmax - vmin
        for k in range(K):
            p[k] = pT[k, n]
            y[k] = (vT[k, n] - vmax) / r if pT[k, n] > 0 else -1.0
        t = _evar_root(y, p, target, hint[n] * r, rtol, max_iter)
        root[n] = t / r
        value[n] = vmax + r * ((_log_mgf(t, y, p) - log_eps) / t)
        if want_q:
            Z = 0.0
            for k in range(K):
                q[k, n] = p[k] * math.exp(t * y[k])
                Z += q[k, n]
            for k in range(K):
                q[k, n] /= Z
    return value, q, root


@kernel(error_model="numpy")
def _log_mgf(t, y, p):
    r""":math:`\log \mathbb E_p e^{t y}` of one distribution (shape (K,), :math:`y \le 0`).

    For :math:`t < 1`, :math:`\operatorname{log1p}(\sum_k p_k \operatorname{expm1}(t y_k))`,
    accurate to a few ulps relative to the result however small it is; beyond, the log-sum-exp
    shifted by its largest term, which cannot underflow to :math:`\log 0`.
    """
    K = y.shape[0]
    if t < 1.0:
        s = 0.0
        for k in range(K):
            s += p[k] * math.expm1(t * y[k])
        return math.log1p(s)
    lmax = -np.inf
    for k in range(K):
        if p[k] > 0:
            lmax = max(lmax, math.log(p[k]) + t * y[k])
    s = 0.0
    for k in range(K):
        if p[k] > 0:
            s += math.exp(math.log(p[k]) + t * y[k] - lmax)
    return lmax + math.log(s)
