r"""Entropic value-at-risk, :math:`\mathrm{EVaR}_\varepsilon`, exact and batched.

Its envelope is :math:`\{q \ll p : \mathrm{KL}(q \| p) \le \ln(1/\varepsilon)\}`; the value
needs a one-dimensional root per distribution, solved by a safeguarded batched Newton
iteration (see :class:`EVaR`).
"""

from __future__ import annotations

import math

import numpy as np

from .base import RiskMeasure, check_level, format_parameter

__all__ = ["EVaR"]


def _atoms_first(x: np.ndarray) -> np.ndarray:
    """A contiguous (K, n) copy of an (..., K) array: the layout of the batched kernels."""
    return np.ascontiguousarray(x.reshape(-1, x.shape[-1]).T)


def _hoeffding_bounds_T(vT: np.ndarray, pT: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Bounds :math:`\mathbb E X \le \mathrm{EVaR}_\varepsilon(X) \le \min(\max X, \mathbb E X
    + (\max X - \min X) \sqrt{\ln(1/\varepsilon)/2})`, atoms first (shapes (K, ...) -> (...)).

    The upper bound is Hoeffding's lemma, :math:`\log \mathbb E e^{t(X - \mathbb E X)} \le
    t^2 (\max X - \min X)^2 / 8`, inserted in the EVaR infimum; every coherent measure lies
    between the mean and the maximum. (CVaR does not use them: its exact value is about as
    cheap as the bounds.)
    """
    pos = pT > 0
    mean = np.einsum("k...,k...->...", vT, pT)
    vmax = np.where(pos, vT, -np.inf).max(axis=0)
    vmin = np.where(pos, vT, np.inf).min(axis=0)
    hi = np.minimum(vmax, mean + (vmax - vmin) * math.sqrt(0.5 * math.log(1.0 / eps)))
    return mean, np.maximum(hi, mean)


class EVaR(RiskMeasure):
    r"""Entropic value-at-risk at confidence level :math:`\varepsilon \in (0, 1]`.

    .. math::
        \mathrm{EVaR}_\varepsilon(X) = \inf_{z>0} \frac1z \log\frac{\mathbb E[e^{zX}]}{\varepsilon}
        = \max\{\langle q, X\rangle : \mathrm{KL}(q\|p) \le \ln(1/\varepsilon)\}.

    **Algorithm.** The objective's derivative in :math:`z` has the sign of
    :math:`\mathrm{KL}(q_z\|p) - \ln(1/\varepsilon)`, where :math:`q_z \propto p\,e^{zX}` is
    the tilted distribution, and :math:`z \mapsto \mathrm{KL}(q_z\|p)` increases from 0 to
    :math:`-\ln P(X = \max X)`. So

    * if :math:`\varepsilon \le P(X = \max X)` the infimum is not attained and
      :math:`\mathrm{EVaR}_\varepsilon(X) = \max X`, with :math:`q^\star = p` restricted to
      the maximal atoms;
    * otherwise the root :math:`z^\star` of :math:`\mathrm{KL}(q_z\|p) = \ln(1/\varepsilon)` is
      found by a safeguarded Newton iteration on :math:`\log z` (bracketed by bisection,
      with 2-cycles broken at the bracket's midpoint and any root left after ``max_iter``
      steps finished by bisection), batched over all distributions; then
      :math:`q^\star = q_{z^\star}` and the value is the objective at :math:`z^\star`.

    For stability the values are shifted by their maximum and scaled by their range, so the
    exponentials never overflow (values of :math:`10^6` and more are fine), and
    :math:`\log \mathbb E e^{zX}` is evaluated with ``log1p``/``expm1`` near :math:`z=0`.

    Parameters
    ----------
    eps : float in (0, 1]
    rtol : float, optional
        Relative tolerance on the root :math:`z^\star` (default 1e-13). The value's error is
        second order in the root's error, since the objective is stationary there.
    max_iter : int, optional
        Newton steps of the root iteration (default 200; at most 23 were needed on 10^6
        random distributions); roots not found by then are finished by bisection.
    """

    def __init__(self, eps: float, *, rtol: float = 1e-13, max_iter: int = 200):
        self.eps = check_level(eps, "EVaR")
        self.name = f"EVaR_{format_parameter(self.eps)}"
        self.rtol = float(rtol)
        self.max_iter = int(max_iter)
        self._log_inv_eps = -math.log(self.eps)

    def __repr__(self):
        return f"EVaR(eps={format_parameter(self.eps)})"

    def bounds_kernel(self, vT, pT):
        return None if self.eps == 1.0 else _hoeffding_bounds_T(vT, pT, self.eps)

    def confines(self, mass, all_in, any_in):
        r"""EVaR of an indicator with mass m is :math:`\max\{x : \mathrm{KL}(x\|m) \le
        \ln(1/\varepsilon)\}` (Bernoulli KL), which is 1 iff :math:`m \ge \varepsilon`: the
        cheapest distribution supported on B has :math:`\mathrm{KL} = -\ln m`."""
        return np.asarray(all_in) if self.eps == 1.0 else np.asarray(all_in) | (np.asarray(mass) >= self.eps)

    def value_kernel(self, vT, pT, warm=None):
        K, shape = vT.shape[0], vT.shape[1:]
        h = None if warm is None else warm.reshape(-1)
        val, _, t = self._evar_T(vT.reshape(K, -1), pT.reshape(K, -1), want_q=False, hint=h)
        return val.reshape(shape), t.reshape(shape)

    def worst_case_kernel(self, v, p, warm=None):
        return self._evar(v, p, want_q=True, hint=warm)

    def _evar(self, v, p, *, want_q: bool, hint: np.ndarray | None = None):
        shape = v.shape
        h = None if hint is None else hint.reshape(-1)
        val, qT, t = self._evar_T(_atoms_first(v), _atoms_first(p), want_q=want_q, hint=h)
        q = None if qT is None else np.ascontiguousarray(qT.T).reshape(shape)
        return val.reshape(shape[:-1]), q, t.reshape(shape[:-1])

    def _evar_T(self, vT, pT, *, want_q: bool, hint: np.ndarray | None = None):
        """(value, q (K, n) or None, root z* (n,)) on atoms-first (K, n) arrays.

        With K ~ 4 atoms, reductions over the atoms are then K - 1 contiguous vector
        additions instead of short strided sums.
        """
        if self.eps == 1.0:
            return (vT * pT).sum(axis=0), (pT.copy() if want_q else None), np.full(vT.shape[1], np.nan)
        pos = pT > 0
        vmax = np.where(pos, vT, -np.inf).max(axis=0)
        vmin = np.where(pos, vT, np.inf).min(axis=0)
        at_max = pos & (vT == vmax)
        p_at_max = np.where(at_max, pT, 0.0).sum(axis=0)
        # Infimum not attained (or a constant): value = max, q = p on the maximal atoms.
        degenerate = (self.eps <= p_at_max) | (vmax == vmin)
        val = vmax.copy()
        idx = np.flatnonzero(~degenerate)
        qi = None
        t_all = np.full(val.shape, np.nan)
        if idx.size:
            vi, pi = vT[:, idx], pT[:, idx]
            r = vmax[idx] - vmin[idx]
            # scaled values in [-1, 0]; zero-probability atoms (which may lie far outside the
            # support's range) are set to -1 without being divided
            y = np.divide(vi - vmax[idx], r, out=np.full_like(vi, -1.0), where=pi > 0)
            with np.errstate(divide="ignore"):
                logp = np.where(pi > 0, np.log(pi), -np.inf)
            # the root is in units of the scaled values y: z* = t / range
            t0 = None if hint is None else hint[idx] * r
            t = self._root(y, pi, t0)
            with np.errstate(over="ignore"):  # subnormal ranges: an infinite hint is ignored
                t_all[idx] = t / r
            val[idx] = vmax[idx] + r * self._objective(t, y, pi, logp)
            if want_q:
                qi = pi * np.exp(t * y)
                qi /= qi.sum(axis=0)
        if not want_q:
            return val, None, t_all
        q = np.where(at_max, pT, 0.0) / np.maximum(p_at_max, 1e-300)
        if qi is not None:
            q[:, idx] = qi
        return val, q, t_all

    @staticmethod
    def _log_tilt(t: np.ndarray, y: np.ndarray, logp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """log E_p exp(t y) and the normalized tilted weights, in the log domain (no underflow).

        Atoms-first layout: ``y`` and ``logp`` have shape (K, n), ``t`` shape (n,); ``logp``
        is log p with -inf on the zero-probability atoms.
        """
        logw = logp + t * y
        lmax = logw.max(axis=0)
        w = np.exp(logw - lmax)
        Z = w.sum(axis=0)
        return lmax + np.log(Z), w / Z

    def _log_mgf(self, t: np.ndarray, y: np.ndarray, p: np.ndarray, logp: np.ndarray) -> np.ndarray:
        # For small t, log1p(E_p expm1(t y)) keeps full relative accuracy; for large t the
        # log-domain sum does (the log1p form would round to log(0)).
        small = t < 1.0
        out = self._log_tilt(t, y, logp)[0]
        if small.any():
            ts = t[small]
            out[small] = np.log1p((p[:, small] * np.expm1(ts * y[:, small])).sum(axis=0))
        return out

    def _objective(self, t, y, p, logp):
        return (self._log_mgf(t, y, p, logp) - math.log(self.eps)) / t

    @staticmethod
    def _kl_gap(logt, y, p, target):
        """KL(q_t || p) - ln(1/eps) and its derivative in log t, per column of (K, n) arrays."""
        t = np.exp(logt)
        # y <= 0 and t > 0, so p e^{t y} <= p: no overflow.
        w = p * np.exp(t * y)
        Z = w.sum(axis=0)
        wy = w * y
        m = wy.sum(axis=0) / Z
        var = np.maximum((wy * y).sum(axis=0) / Z - m * m, 0.0)
        return t * m - np.log(Z) - target, t * t * var

    def _root(self, y, p, t0=None):
        """Solve KL(q_t || p) = ln(1/eps) for t > 0, batched, by safeguarded Newton on log t.

        ``y`` and ``p`` have the atoms-first shape (K, n); returns t of shape (n,). ``t0``
        (shape (n,), NaN: none) is a warm start from an earlier, nearby problem. KL is
        increasing in t, so each iterate also tightens a bisection bracket; a Newton step
        that leaves the bracket is replaced by a step halfway to the bracket's end, and one
        that is caught in a 2-cycle (KL is convex-concave in log t: two steps in a row that
        flip direction without halving) by the bracket's midpoint. Columns left after
        ``max_iter`` steps are finished by bisection, so every root is found to ``rtol``.
        Converged columns are dropped from the working arrays, so the cost is dominated by
        the first few full iterations.
        """
        target = self._log_inv_eps
        n = y.shape[1]
        mean = (p * y).sum(axis=0)
        var_p = np.maximum((p * y * y).sum(axis=0) - mean**2, 1e-300)
        # KL ~ t^2 var/2 for small t: the first guess.
        guess = np.log(np.sqrt(2.0 * target / var_p))
        if t0 is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                guess = np.where(np.isfinite(t0) & (t0 > 0), np.log(t0), guess)
        logt_all = np.clip(guess, -59.0, 79.0)
        cols = np.arange(n)
        ya, pa, logt = y, p, logt_all.copy()
        lo = np.full(n, -60.0)
        hi = np.full(n, 80.0)
        prev = np.full(n, np.nan)  # the last Newton step, signed, from the eighth step on (NaN: none)
        flips = np.zeros(n, dtype=np.int64)
        for it in range(self.max_iter):
            g, dg = self._kl_gap(logt, ya, pa, target)
            lo = np.where(g < 0, logt, lo)
            hi = np.where(g > 0, logt, hi)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                raw = logt - g / dg
            # A Newton step that leaves the bracket goes halfway to the violated end instead
            # (bisection of the whole initial bracket would need ~50 steps).
            new = np.where(np.isfinite(raw), raw, 0.5 * (lo + hi))
            new = np.where(new >= hi, 0.5 * (logt + hi), np.where(new <= lo, 0.5 * (logt + lo), new))
            if it >= 7:  # few columns are left by now: break Newton 2-cycles, which exist where
                # KL(q_z || p) is convex-concave in log z (a case: tests/test_risk.py)
                newton = np.isfinite(raw) & (raw < hi) & (raw > lo)
                d = new - logt
                with np.errstate(invalid="ignore"):  # prev is NaN after a bisection step
                    flip = newton & (d * prev < 0) & (np.abs(d) > 0.5 * np.abs(prev))
                flips = np.where(flip, flips + 1, 0)
                cycle = flips >= 2
                new = np.where(cycle, 0.5 * (lo + hi), new)
                flips[cycle] = 0
                prev = np.where(newton & ~cycle, new - logt, np.nan)
            # |g| tiny: the value (stationary in t) is already exact to round-off
            done = (np.abs(new - logt) <= self.rtol) | (np.abs(g) <= 1e-15 * target) | (hi - lo <= self.rtol)
            logt_all[cols] = new
            if done.all():
                return np.exp(logt_all)
            if done.any():
                keep = ~done
                cols, ya, pa, logt, lo, hi = cols[keep], ya[:, keep], pa[:, keep], new[keep], lo[keep], hi[keep]
                prev, flips = prev[keep], flips[keep]
            else:
                logt = new
        logt_all[cols] = self._bisect(ya, pa, lo, hi, target)
        return np.exp(logt_all)

    def _bisect(self, y, p, lo, hi, target):
        """The roots in log t by bisection of the brackets [lo, hi] (KL is increasing in t).

        200 halvings take a bracket of width 140 below any float spacing; ``rtol`` stops earlier.
        """
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if np.all(hi - lo <= self.rtol):
                break
            g, _ = self._kl_gap(mid, y, p, target)
            lo = np.where(g < 0, mid, lo)
            hi = np.where(g > 0, mid, hi)
            exact = g == 0
            lo[exact] = hi[exact] = mid[exact]
        return mid

    def envelope_contains(self, q, p, atol):
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(q > 0, q * np.log(q / p), 0.0)
        return terms.sum(axis=-1) <= self._log_inv_eps + max(atol, 1e-9)
