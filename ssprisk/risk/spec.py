"""Risk measures from short specs (``"cvar:0.3"``) and a numerical check of the coherence axioms."""

from __future__ import annotations

import numpy as np

from .base import RiskMeasure
from .evar import EVaR
from .measures import CVaR, Expectation, MeanSemideviation, WorstCase

__all__ = ["parse_risk", "as_measure", "coherence_check"]


def parse_risk(spec: str | RiskMeasure) -> RiskMeasure:
    """Build a risk measure from a short spec such as ``"cvar:0.3"``.

    Accepted: ``"e"``/``"expectation"``/``"mean"``, ``"cvar:EPS"``, ``"evar:EPS"``,
    ``"max"``/``"worst"``, ``"msd:KAPPA"``, case-insensitive; the measures' display names
    (``"E"``, ``"CVaR_0.3"``, ...: ``RiskMeasure.name``) too, so ``parse_risk(r.name) == r``.
    A :class:`RiskMeasure` is returned unchanged.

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
    if not arg and "_" in name:  # a display name such as "CVaR_0.3"
        name, _, arg = name.partition("_")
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


def as_measure(risk):
    """``risk`` parsed by :func:`parse_risk` when it is a spec string, else as it is (the
    solvers' :func:`~ssprisk.risk.base.check_risk` rejects what is not a measure)."""
    return parse_risk(risk) if isinstance(risk, str) else risk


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
