"""The robust certificate's cost against the solve it certifies (nested CVaR_0.7), model by model.

For each model of ``benchmarks/storm.py`` (the rover grids, stormpy's PRISM examples and, with
``--suite``, the benchmark suite's MDPs), in the same process, best of ``--repeat``:

* ``solve``: ``ssprisk.solve(ssp, CVaR(0.7), on_failure="return")``, which decides finiteness
  with ``robust_certificate(bound=False)`` inside;
* ``cert_decide``: ``robust_certificate(ssp, CVaR(0.7), bound=False)``;
* ``cert_bound``: ``robust_certificate(ssp, CVaR(0.7))``, the default, which adds the
  all-policies verdict and the bound :math:`\\tau \\bar c / (1 - \\bar u_\\tau)` scanned over
  :math:`\\tau`;
* ``ratio = cert_bound / solve``;
* for the decision about a bound that is not a scan: ``policy_eval``, the time of
  ``evaluate_policy(ssp, CVaR(0.7), cert.policy, tol=1e-3)`` (the attractor's policy, whose
  value bounds J*), ``eval_bound = max J_mu (1 + 1e-3)`` over the finite states, its status,
  and ``eval_ratio = (cert_decide + policy_eval) / solve``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ssprisk import CVaR, evaluate_policy, robust_certificate, solve
from ssprisk.io import from_storm
from ssprisk.rover import RoverGrid

from .common import write
from .storm import model_arguments, prism_cases, rover_sides, timed


def measure(name: str, ssp, repeat: int) -> dict:
    risk = CVaR(0.7)
    t_solve, sol = timed(lambda: solve(ssp, risk, on_failure="return"), repeat)
    t_decide, _ = timed(lambda: robust_certificate(ssp, risk, bound=False), repeat)
    t_bound, cert = timed(lambda: robust_certificate(ssp, risk), repeat)
    finite = np.isfinite(sol.J)
    pol = np.where(cert.policy >= 0, cert.policy, 0)
    t_eval, ev = timed(lambda: evaluate_policy(ssp, risk, pol, tol=1e-3, on_failure="return"), repeat)
    F = cert.finite_states
    eval_bound = float(ev.J[F].max()) * (1 + 1e-3) if F.any() and ev.status == "optimal" else np.nan
    return {"model": name, "states": ssp.n_states, "solve": t_solve, "status": sol.status,
            "cert_decide": t_decide, "cert_bound": t_bound, "ratio": t_bound / t_solve, "tau": cert.tau,
            "bound": cert.bound, "max_J": float(sol.J[finite].max()) if finite.any() else np.nan,
            "policy_eval": t_eval, "eval_status": ev.status, "eval_bound": eval_bound,
            "eval_ratio": (t_decide + t_eval) / t_solve}  # fmt: skip


def main():
    args = model_arguments(__doc__.splitlines()[0]).parse_args()
    rows = []
    for side in rover_sides(args):
        rows.append(measure(f"rover {side}x{side}", RoverGrid(side, side, seed=1).ssp, args.repeat))
        print(rows[-1], flush=True)
    for name, _family, _constants, source, model, label in prism_cases(args):
        rows.append(measure(name, from_storm(model, reward=source["reward"], target=label), args.repeat))
        print(rows[-1], flush=True)
    title = "robust_certificate(bound=True) against the CVaR_0.7 solve"
    write(pd.DataFrame(rows), args.out, "certificate", title=title)


if __name__ == "__main__":
    main()
