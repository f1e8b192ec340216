r"""What the DCP solves instead of the given model, when that one has no finite optimum or is off
double precision's scale: the finite part, and costs scaled by a power of two.

* **Infinite values the start cannot reach.** The program has one variable per state and no
  finite optimum when some :math:`J^*(s) = \infty`; when the start cannot reach those states it
  is solved on the finite part (:func:`ssprisk.wellposed.finite_part`), whose values are
  :math:`J^*` there, and expanded back with ``inf`` (:func:`on_finite_part`).
* **Costs far from 1** (above :math:`2^{20}` or below :math:`2^{-20}`). Every measure the DCP
  takes (E, CVaR, EVaR) is positively homogeneous, :math:`\rho(kX) = k\rho(X)` for
  :math:`k > 0`, so :math:`J^*` of the costs :math:`kc` is :math:`k J^*` of :math:`c`: the
  program is solved with the costs scaled by the power of two :math:`k = 2^{-n}` nearest to
  :math:`1/\max c` (exact in floating point) and its values scaled back (:func:`rescaled`).
  The conic solvers' tolerances are absolute, and values of 1e300 leave them nothing to work
  with (cvxpy reported ``unbounded``, dccp failed to linearize). Values whose scaled-back
  size exceeds float64 get status ``"overflow"``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from ssprisk.model.mdp import SSP
from ssprisk.risk import CVaR, RiskMeasure
from ssprisk.solvers.settings import DCPSettings
from ssprisk.solvers.solution import Solution
from ssprisk.status import OVERFLOW
from ssprisk.wellposed import RobustCertificate, finite_part

__all__ = ["SCALE_LIMIT", "check_init", "cost_scale", "on_finite_part", "rescaled"]

#: Costs whose largest is within [2^-SCALE_LIMIT, 2^SCALE_LIMIT] are solved as given.
SCALE_LIMIT = 20

Solve = Callable[[SSP, RiskMeasure, DCPSettings], Solution]


def check_init(ssp: SSP, init):
    """``init`` as given (a name) or as a checked warm start of shape (S,)."""
    if isinstance(init, str):
        return init
    init = np.asarray(init, dtype=np.float64)  # a warm start, e.g. a previous solution
    if init.shape != (ssp.n_states,) or not np.all(np.isfinite(init)) or np.any(init < 0):
        raise ValueError(f"init must be a finite nonnegative array of shape ({ssp.n_states},)")
    return init


def on_finite_part(ssp: SSP, risk: RiskMeasure, s: DCPSettings, cert: RobustCertificate, solve: Solve) -> Solution:
    """``solve`` on the finite states alone, expanded back with ``inf`` elsewhere (see the module)."""
    sub, states = finite_part(ssp, cert)
    init = s.init if isinstance(s.init, str) else np.asarray(s.init, dtype=np.float64)[states]
    sol = solve(sub, risk, dataclasses.replace(s, init=init))
    J = np.full(ssp.n_states, np.inf)
    J[states] = sol.J
    policy = np.zeros(ssp.n_states, dtype=np.int64)
    policy[states] = sol.policy
    message = sol.message + cert.unreachable_note()
    return dataclasses.replace(sol, J=J, policy=policy, start=ssp.start, message=message, certificate=cert)


def cost_scale(ssp: SSP) -> int:
    """The exponent :math:`n` with costs to be multiplied by :math:`2^{-n}` (0: solve as given)."""
    top = float(np.max(np.where(ssp.available & ~ssp.is_goal[:, None], ssp.step_cost_max, 0.0)))
    if not top > 0 or not np.isfinite(top):
        return 0
    n = round(math.log2(top))
    return n if abs(n) > SCALE_LIMIT else 0


def rescaled(ssp: SSP, risk: RiskMeasure, s: DCPSettings, n: int, solve: Solve) -> Solution:
    """``solve`` with the costs times :math:`2^{-n}`, its values times :math:`2^n` (see the module)."""
    k = math.ldexp(1.0, n)
    tcost = ssp.outcome_cost
    scaled = SSP.from_successors(ssp.succ, ssp.prob, ssp.cost / k, ssp.goals, ssp.start, available=ssp.available,
                                 outcome_cost=None if tcost is None else tcost / k)  # fmt: skip
    zeta = s.zeta_bounds
    if zeta is not None and isinstance(risk, CVaR):  # CVaR's threshold is in cost units; EVaR's zeta has none
        zeta = (zeta[0] / k, zeta[1] / k)
    init = s.init if isinstance(s.init, str) else np.asarray(s.init, dtype=np.float64) / k
    upper = None if s.upper is None else s.upper / k
    sol = solve(scaled, risk, dataclasses.replace(s, init=init, upper=upper, zeta_bounds=zeta))
    with np.errstate(over="ignore"):
        J = np.ldexp(sol.J, n)
    message = (
        f"{sol.message}; solved with the costs scaled by 2^{-n} and the values scaled back "
        "(J* is positively homogeneous in the costs)"
    )
    status = sol.status
    if np.any(np.isinf(J) & np.isfinite(sol.J)):
        status, message = OVERFLOW, message + "; the values overflow double precision"
    info = {**sol.info, "cost_scale": k, "upper": sol.info.get("upper", np.nan) * k}
    return dataclasses.replace(sol, J=J, status=status, message=message, info=info, settings=s)
