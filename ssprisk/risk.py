r"""One-step coherent risk measures (the paper's Definitions 2-5, Proposition 1, Appendix).

Every measure here is a *Markov* risk transition mapping :math:`\sigma(v, s, p)`: it acts on
the values :math:`v` of the successors of a state-action pair and on their probabilities
:math:`p`. All are coherent (convex, monotone, translation invariant, positively
homogeneous), so by Proposition 1 they have a dual representation

.. math::  \rho_p(v) = \max_{q \in \mathcal Q(p)} \langle q, v \rangle ,

with a closed convex *risk envelope* :math:`\mathcal Q(p)` of probability vectors. The
maximizer :math:`q^\star` returned by :meth:`RiskMeasure.worst_case` is a subgradient of
:math:`v \mapsto \rho_p(v)`; because :math:`\rho_p` is positively homogeneous the
linearization is exact at the point, :math:`\rho_p(v) = \langle q^\star, v\rangle`. The
solvers and the DCP linearization rely on that.

=========================  ==========================================================
measure                     envelope :math:`\mathcal Q(p)`
=========================  ==========================================================
``Expectation()``           :math:`\{p\}`
``CVaR(eps)``               :math:`\{q : 0 \le q \le p/\varepsilon, \sum q = 1\}`
``EVaR(eps)``               :math:`\{q \ll p : \mathrm{KL}(q \| p) \le \ln(1/\varepsilon)\}`
``WorstCase()``             all distributions on the support of :math:`p`
``MeanSemideviation(k)``    :math:`\{p(1 + h - \langle p, h\rangle) : 0 \le h \le \kappa\}`
=========================  ==========================================================

All methods are batched: ``v`` and ``p`` have shape ``(..., K)`` (broadcastable) and the
value has shape ``(...)``. Atoms of zero probability never matter, and ties are handled.

The paper's convention for the confidence level is used throughout: :math:`\varepsilon = 1`
is risk neutral and smaller :math:`\varepsilon` is more risk averse (:math:`\varepsilon =
0.3` is more risk averse than :math:`0.7`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

__all__ = [
    "RiskMeasure",
    "Expectation",
    "CVaR",
    "EVaR",
    "WorstCase",
    "MeanSemideviation",
    "parse_risk",
    "coherence_check",
]

_PROB_TOL = 1e-9


def _prepare(v, p, *, validate: bool = True) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    if v.ndim == 0 or p.ndim == 0:
        raise ValueError("v and p must have a last axis of successors, shape (..., K)")
    if v.shape[-1] != p.shape[-1]:
        raise ValueError(f"v and p must have the same last axis (K); got shapes {v.shape} and {p.shape}")
    v, p = np.broadcast_arrays(v, p)
    if validate:
        if not np.all(np.isfinite(p)) or np.any(p < 0):
            raise ValueError("p must contain finite, non-negative probabilities")
        s = p.sum(axis=-1)
        if np.any(np.abs(s - 1.0) > _PROB_TOL):
            i = np.unravel_index(np.argmax(np.abs(s - 1.0)), s.shape)
            raise ValueError(f"p must sum to 1 along its last axis; the distribution at index {i} sums to {s[i]!r}")
        if np.any(np.isnan(v)):
            raise ValueError("v contains NaN")
    return v, p


def _check_level(eps, name: str) -> float:
    try:
        e = float(eps)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: the confidence level eps must be a number in (0, 1], got {eps!r}") from None
    if not (0.0 < e <= 1.0):  # also rejects NaN
        raise ValueError(f"{name}: the confidence level eps must lie in (0, 1], got {eps!r}")
    return e


# CVaR values use a sorting network up to this many atoms, argsort beyond.
_NETWORK_MAX_ATOMS = 8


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


def _support_max(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Max of v over the atoms with positive probability."""
    return np.where(p > 0, v, -np.inf).max(axis=-1)


class RiskMeasure(ABC):
    """Protocol of a one-step coherent risk measure.

    Subclasses implement :meth:`_value` and :meth:`_worst_case` on already validated,
    broadcast arrays; the public :meth:`value` and :meth:`worst_case` validate first. The
    solvers call the underscore versions on arrays they built themselves.
    """

    #: short name used in tables, e.g. ``"CVaR_0.3"``
    name: str

    def value(self, v, p) -> np.ndarray:
        r"""Risk :math:`\rho_p(v)` of the successor values.

        Parameters
        ----------
        v : array_like of shape (..., K)
            Values of the successors (costs-to-go).
        p : array_like of shape (..., K)
            Their probabilities; each row must sum to 1.

        Returns
        -------
        ndarray of shape (...)
        """
        v, p = _prepare(v, p)
        return self._value(v, p)

    def worst_case(self, v, p) -> np.ndarray:
        r"""The maximizing distribution :math:`q^\star` of the dual representation.

        It lies in the risk envelope :math:`\mathcal Q(p)`, attains
        ``value(v, p) == (q * v).sum(-1)`` and is a subgradient of ``value`` in ``v``.

        Parameters
        ----------
        v, p : array_like of shape (..., K)

        Returns
        -------
        ndarray of shape (..., K)
        """
        v, p = _prepare(v, p)
        return self._worst_case(v, p)

    def value_and_worst_case(self, v, p) -> tuple[np.ndarray, np.ndarray]:
        """Both :meth:`value` and :meth:`worst_case`, sharing the work."""
        v, p = _prepare(v, p)
        return self._value_and_worst_case(v, p)

    # --- to implement -------------------------------------------------------------
    @abstractmethod
    def _value_and_worst_case(self, v: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def _value(self, v: np.ndarray, p: np.ndarray) -> np.ndarray:
        return self._value_and_worst_case(v, p)[0]

    def _worst_case(self, v: np.ndarray, p: np.ndarray) -> np.ndarray:
        return self._value_and_worst_case(v, p)[1]

    def _hinted(self, v: np.ndarray, p: np.ndarray, hint: np.ndarray | None, *, want_q: bool):
        """(value, worst case or None, new hint) with a warm start from an earlier call.

        ``hint`` has shape (...) (NaN: none) and holds whatever the measure's iterative
        kernel can start from (EVaR: its root z*). Solvers keep it between iterations, when
        the values move little. Measures with closed forms ignore it and return None.
        """
        if want_q:
            val, q = self._value_and_worst_case(v, p)
            return val, q, None
        return self._value(v, p), None, None

    def _indicator_score(self, mass: np.ndarray, tol: float) -> np.ndarray | None:
        r"""A score for :math:`\rho(\mathbf 1_B)` from :math:`P(B)` = ``mass`` alone, or None.

        It must be below ``1 - tol`` exactly when :math:`\rho(\mathbf 1_B)` is, and order
        the masses as :math:`\rho(\mathbf 1_B)` does (the robust attractor only uses that).
        """
        return None

    # Atoms-first variants, used by the Bellman operator on (K, S, A) gathers: vT and pT have
    # shape (K, ...) and the results shape (...). The defaults move the axis back.
    def _value_T(self, vT: np.ndarray, pT: np.ndarray) -> np.ndarray:
        return self._value(np.moveaxis(vT, 0, -1), np.moveaxis(pT, 0, -1))

    def _hinted_T(self, vT: np.ndarray, pT: np.ndarray, hint: np.ndarray | None):
        """Atoms-first :meth:`_hinted` for values only: returns (value, new hint or None)."""
        return self._value_T(vT, pT), None

    def _bounds_T(self, vT: np.ndarray, pT: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Cheap lower and upper bounds on the value, shape (...), or None if the value is cheap.

        The Bellman operator uses them to skip the exact value of actions that cannot be
        the minimizer (see ``ssprisk.bellman``).
        """
        return None

    def in_envelope(self, q, p, *, atol: float = 1e-9) -> np.ndarray:
        """Whether each ``q`` is a probability vector in the risk envelope of ``p``.

        Returns a boolean ndarray of shape (...).
        """
        q, p = _prepare(q, p, validate=False)
        ok = np.all(q >= -atol, axis=-1) & (np.abs(q.sum(axis=-1) - 1.0) <= atol)
        ok &= np.all((p > 0) | (np.abs(q) <= atol), axis=-1)  # absolutely continuous
        return ok & self._in_envelope(q, p, atol)

    @abstractmethod
    def _in_envelope(self, q: np.ndarray, p: np.ndarray, atol: float) -> np.ndarray: ...

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other) -> bool:
        # equal parameters exactly (repr rounds them for display)
        return type(self) is type(other) and self.__dict__ == other.__dict__

    def __hash__(self) -> int:
        return hash((type(self).__name__, tuple(sorted(self.__dict__.items()))))


class Expectation(RiskMeasure):
    r"""The risk-neutral conditional expectation :math:`\mathbb E_p[v]`."""

    name = "E"

    def _value(self, v, p):
        return np.einsum("...k,...k->...", v, p)

    def _value_T(self, vT, pT):
        return np.einsum("k...,k...->...", vT, pT)  # no (K, ...) temporary

    def _value_and_worst_case(self, v, p):
        return self._value(v, p), np.array(p, copy=True)

    def _in_envelope(self, q, p, atol):
        return np.all(np.abs(q - p) <= atol, axis=-1)


class CVaR(RiskMeasure):
    r"""Conditional value-at-risk at confidence level :math:`\varepsilon \in (0, 1]`.

    .. math::
        \mathrm{CVaR}_\varepsilon(X) = \inf_{\zeta\in\mathbb R}
        \Big\{\zeta + \tfrac1\varepsilon \mathbb E[(X-\zeta)_+]\Big\}
        = \max\{\langle q, X\rangle : 0 \le q \le p/\varepsilon,\ \textstyle\sum q = 1\},

    the mean of the worst :math:`\varepsilon` of the probability mass. It is computed
    exactly by sorting the atoms in decreasing order and filling the envelope's upper
    bound :math:`p/\varepsilon` greedily: no LP and no sampling. :math:`\varepsilon = 1`
    gives the mean and :math:`\varepsilon \to 0` the (essential) maximum.

    Parameters
    ----------
    eps : float in (0, 1]

    Examples
    --------
    >>> from ssprisk import CVaR
    >>> float(CVaR(0.5).value([0.0, 1.0, 2.0], [0.5, 0.25, 0.25]))
    1.5
    """

    def __init__(self, eps: float):
        self.eps = _check_level(eps, "CVaR")
        self.name = f"CVaR_{self.eps:g}"

    def __repr__(self):
        return f"CVaR(eps={self.eps:g})"

    def _indicator_score(self, mass, tol):
        return np.minimum(1.0, mass / self.eps)  # exactly CVaR(1_B)

    def _value_T(self, vT, pT):
        K = vT.shape[0]
        if self.eps == 1.0 or K > _NETWORK_MAX_ATOMS:
            return super()._value_T(vT, pT)
        # An odd-even transposition sorting network (K rounds of compare-exchanges on whole
        # vectors, atoms first): for the few atoms of a grid world this is several times
        # faster than argsort on short rows. Then fill p/eps greedily, largest values first.
        vs, ps = list(vT), list(pT)
        for r in range(K):
            for i in range(r % 2, K - 1, 2):
                swap = vs[i] < vs[i + 1]
                vs[i], vs[i + 1] = np.where(swap, vs[i + 1], vs[i]), np.where(swap, vs[i], vs[i + 1])
                ps[i], ps[i + 1] = np.where(swap, ps[i + 1], ps[i]), np.where(swap, ps[i], ps[i + 1])
        before = np.zeros(vT.shape[1:])
        total = np.zeros(vT.shape[1:])
        for vk, pk in zip(vs, ps, strict=True):
            total += np.clip(np.minimum(pk, self.eps - before), 0.0, None) * vk
            before += pk
        return total / self.eps

    def _value_and_worst_case(self, v, p):
        if self.eps == 1.0:
            return np.einsum("...k,...k->...", v, p), np.array(p, copy=True)
        # Sort atoms by decreasing value; zero-probability atoms get no mass anyway.
        order = np.argsort(-v, axis=-1, kind="stable")
        ps = np.take_along_axis(p, order, axis=-1)
        before = np.cumsum(ps, axis=-1) - ps
        qs = np.clip(np.minimum(ps, self.eps - before), 0.0, None) / self.eps
        q = np.empty_like(qs)
        np.put_along_axis(q, order, qs, axis=-1)
        return np.einsum("...k,...k->...", q, v), q

    def _in_envelope(self, q, p, atol):
        return np.all(q <= p / self.eps + atol, axis=-1)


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
      found by a safeguarded Newton iteration on :math:`\log z` (bracketed by bisection),
      batched over all distributions; then :math:`q^\star = q_{z^\star}` and the value is
      the objective at :math:`z^\star`.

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
        Cap on the root iterations (default 200; bisection alone needs about 100).
    """

    def __init__(self, eps: float, *, rtol: float = 1e-13, max_iter: int = 200):
        self.eps = _check_level(eps, "EVaR")
        self.name = f"EVaR_{self.eps:g}"
        self.rtol = float(rtol)
        self.max_iter = int(max_iter)
        self._log_inv_eps = -math.log(self.eps)

    def __repr__(self):
        return f"EVaR(eps={self.eps:g})"

    def _bounds_T(self, vT, pT):
        return None if self.eps == 1.0 else _hoeffding_bounds_T(vT, pT, self.eps)

    def _indicator_score(self, mass, tol):
        r"""EVaR of an indicator with mass m is :math:`x^*(m) = \max\{x : \mathrm{KL}(x\|m) \le
        \ln(1/arepsilon)\}` (Bernoulli KL), increasing in m and equal to 1 iff m >= eps. As
        KL(x||m) increases in x > m, :math:`x^* < 1 - tol` iff m < 1 - tol and KL(1 - tol||m)
        > ln(1/eps): a closed-form decision. The score is then (1 - 2 tol) m (same order)."""
        m = np.asarray(mass, dtype=np.float64)
        if self.eps == 1.0:
            return m
        x = 1.0 - tol
        with np.errstate(divide="ignore", invalid="ignore"):
            kl = x * np.log(x / m) + (1.0 - x) * np.log((1.0 - x) / (1.0 - m))
        escapes = (m < self.eps) & (m < x) & ((m <= 0) | (kl > self._log_inv_eps))
        return np.where(escapes, (1.0 - 2.0 * tol) * m, 1.0)

    def _value_T(self, vT, pT):
        return self._hinted_T(vT, pT, None)[0]

    def _hinted_T(self, vT, pT, hint):
        K, shape = vT.shape[0], vT.shape[1:]
        h = None if hint is None else hint.reshape(-1)
        val, _, t = self._evar_T(vT.reshape(K, -1), pT.reshape(K, -1), want_q=False, hint=h)
        return val.reshape(shape), t.reshape(shape)

    def _value(self, v, p):
        return self._evar(v, p, want_q=False)[0]

    def _value_and_worst_case(self, v, p):
        return self._evar(v, p, want_q=True)[:2]

    def _hinted(self, v, p, hint, *, want_q):
        return self._evar(v, p, want_q=want_q, hint=hint)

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

    def _root(self, y, p, t0=None):
        """Solve KL(q_t || p) = ln(1/eps) for t > 0, batched, by safeguarded Newton on log t.

        ``y`` and ``p`` have the atoms-first shape (K, n); returns t of shape (n,). ``t0``
        (shape (n,), NaN: none) is a warm start from an earlier, nearby problem. KL is
        increasing in t, so each iterate also tightens a bisection bracket; a Newton step
        that leaves the bracket is replaced by a step halfway to the bracket's end.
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
        for _ in range(self.max_iter):
            t = np.exp(logt)
            # y <= 0 and t > 0, so p e^{t y} <= p: no overflow.
            w = pa * np.exp(t * ya)
            Z = w.sum(axis=0)
            wy = w * ya
            m = wy.sum(axis=0) / Z
            var = np.maximum((wy * ya).sum(axis=0) / Z - m * m, 0.0)
            g = t * m - np.log(Z) - target  # KL(q_t || p) - ln(1/eps)
            lo = np.where(g < 0, logt, lo)
            hi = np.where(g > 0, logt, hi)
            dg = t * t * var  # d KL / d log t
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                new = logt - g / dg
            # A Newton step that leaves the bracket goes halfway to the violated end instead
            # (bisection of the whole initial bracket would need ~50 steps).
            new = np.where(np.isfinite(new), new, 0.5 * (lo + hi))
            new = np.where(new >= hi, 0.5 * (logt + hi), np.where(new <= lo, 0.5 * (logt + lo), new))
            # |g| tiny: the value (stationary in t) is already exact to round-off
            done = (np.abs(new - logt) <= self.rtol) | (np.abs(g) <= 1e-15 * target) | (hi - lo <= self.rtol)
            logt_all[cols] = new
            if done.all():
                break
            if done.any():
                keep = ~done
                cols, ya, pa, logt, lo, hi = cols[keep], ya[:, keep], pa[:, keep], new[keep], lo[keep], hi[keep]
            else:
                logt = new
        return np.exp(logt_all)

    def _in_envelope(self, q, p, atol):
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(q > 0, q * np.log(q / p), 0.0)
        return terms.sum(axis=-1) <= self._log_inv_eps + max(atol, 1e-9)


class WorstCase(RiskMeasure):
    r"""The essential supremum :math:`\max\{v_k : p_k > 0\}` (robust, worst-case planning).

    Its envelope is every distribution on the support of :math:`p`; the returned
    :math:`q^\star` spreads the mass over the maximal atoms in proportion to :math:`p`.
    """

    name = "max"

    def _value_and_worst_case(self, v, p):
        vmax = _support_max(v, p)
        at_max = (p > 0) & (v == vmax[..., None])
        w = np.where(at_max, p, 0.0)
        return vmax, w / w.sum(axis=-1, keepdims=True)

    def _in_envelope(self, q, p, atol):
        return np.ones(q.shape[:-1], dtype=bool)


class MeanSemideviation(RiskMeasure):
    r"""Mean-upper-semideviation of order 1, :math:`\mathbb E X + \kappa\,\mathbb E[(X-\mathbb E X)_+]`.

    Coherent for :math:`\kappa \in [0, 1]`. Its envelope is
    :math:`\{p\,(1 + h - \langle p, h\rangle) : 0 \le h \le \kappa\}`, and the maximizer is
    :math:`h = \kappa\,\mathbf 1\{X > \mathbb E X\}`.

    Parameters
    ----------
    kappa : float in [0, 1]
    """

    def __init__(self, kappa: float):
        try:
            k = float(kappa)
        except (TypeError, ValueError):
            raise ValueError(f"MeanSemideviation: kappa must be a number in [0, 1], got {kappa!r}") from None
        if not (0.0 <= k <= 1.0):
            raise ValueError(f"MeanSemideviation: kappa must lie in [0, 1] to be coherent, got {kappa!r}")
        self.kappa = k
        self.name = f"MSD_{k:g}"

    def __repr__(self):
        return f"MeanSemideviation(kappa={self.kappa:g})"

    def _value_and_worst_case(self, v, p):
        m = np.einsum("...k,...k->...", v, p)
        h = self.kappa * (v > m[..., None])
        q = p * (1.0 + h - np.einsum("...k,...k->...", p, h)[..., None])
        return np.einsum("...k,...k->...", q, v), q

    def _in_envelope(self, q, p, atol):
        # The density d = q/p equals 1 + h - c with c = <p, h>; some h in [0, kappa] exists
        # iff c can be chosen in [max d - kappa, min d], i.e. iff max d - min d <= kappa.
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(p > 0, q / p, np.nan)
        return np.nanmax(d, axis=-1) - np.nanmin(d, axis=-1) <= self.kappa + atol


def parse_risk(spec: str | RiskMeasure) -> RiskMeasure:
    """Build a risk measure from a short spec such as ``"cvar:0.3"``.

    Accepted: ``"e"``/``"expectation"``/``"mean"``, ``"cvar:EPS"``, ``"evar:EPS"``,
    ``"max"``/``"worst"``, ``"msd:KAPPA"``. A :class:`RiskMeasure` is returned unchanged.

    Raises
    ------
    ValueError
        For an unknown name or a parameter out of range.
    """
    if isinstance(spec, RiskMeasure):
        return spec
    if not isinstance(spec, str):
        raise ValueError(f"risk spec must be a string like 'cvar:0.3', got {spec!r}")
    name, _, arg = spec.strip().lower().partition(":")
    simple = {"e": Expectation, "expectation": Expectation, "mean": Expectation, "max": WorstCase, "worst": WorstCase}
    param = {"cvar": CVaR, "evar": EVaR, "msd": MeanSemideviation}
    if name in simple:
        if arg:
            raise ValueError(f"risk measure {name!r} takes no parameter, got {spec!r}")
        return simple[name]()
    if name in param:
        if not arg:
            raise ValueError(f"risk measure {name!r} needs a parameter, e.g. '{name}:0.3'")
        try:
            x = float(arg)
        except ValueError:
            raise ValueError(f"risk parameter in {spec!r} is not a number") from None
        return param[name](x)
    raise ValueError(f"unknown risk measure {spec!r}; use e, cvar:EPS, evar:EPS, max or msd:KAPPA")


def coherence_check(risk: RiskMeasure, *, n: int = 2000, K: int = 5, seed: int = 0) -> dict:
    """Largest numerical violation of each coherence axiom on random distributions.

    Draws ``n`` random distributions with ``K`` atoms (some of zero probability, some tied
    values) and random perturbations, and measures

    * ``monotonicity``: :math:`\\max(\\rho(v) - \\rho(v + |d|))_+`;
    * ``translation``: :math:`\\max|\\rho(v + c) - \\rho(v) - c|`;
    * ``homogeneity``: :math:`\\max|\\rho(\\beta v) - \\beta\\rho(v)|`;
    * ``convexity``: :math:`\\max(\\rho(\\lambda v + (1-\\lambda) w) - \\lambda\\rho(v) - (1-\\lambda)\\rho(w))_+`;
    * ``envelope``: the largest :math:`|\\langle q^\\star, v\\rangle - \\rho(v)|` of the dual maximizer,

    all relative to the scale of the values. A coherent measure gives round-off only.

    Returns
    -------
    dict of str to float
    """
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.ones(K), size=n)
    p = np.where(rng.random((n, K)) < 0.15, 0.0, p)
    p[:, 0] += 1e-3
    p /= p.sum(axis=1, keepdims=True)
    v = rng.normal(size=(n, K)) * rng.uniform(0.1, 100, size=(n, 1))
    v[: n // 5, 1] = v[: n // 5, 0]
    w = rng.normal(size=(n, K)) * 10
    c = rng.normal(size=(n, 1)) * 10
    beta = rng.uniform(0, 10, size=(n, 1))
    lam = rng.uniform(0, 1, size=(n, 1))
    scale = 1.0 + np.abs(v).max() + np.abs(w).max()
    r = risk.value
    rv, rw = r(v, p), r(w, p)
    val, q = risk.value_and_worst_case(v, p)
    return {
        "monotonicity": float(np.maximum(rv - r(v + np.abs(w), p), 0).max() / scale),
        "translation": float(np.abs(r(v + c, p) - rv - c[:, 0]).max() / scale),
        "homogeneity": float(np.abs(r(beta * v, p) - beta[:, 0] * rv).max() / scale / 10),
        "convexity": float(
            np.maximum(r(lam * v + (1 - lam) * w, p) - lam[:, 0] * rv - (1 - lam[:, 0]) * rw, 0).max() / scale
        ),
        "envelope": float(np.abs((q * v).sum(-1) - val).max() / scale),
        "in_envelope": bool(risk.in_envelope(q, p).all()),
    }
