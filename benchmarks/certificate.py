"""The robust certificate's cost against the solve it certifies (nested CVaR_0.7), model by model.

For each model of ``benchmarks/storm.py`` (the rover grids, stormpy's PRISM examples and, with
``--suite``, the benchmark suite's MDPs), in the same process, best of ``--repeat``:

* ``solve``: ``ssprisk.solve(ssp, CVaR(0.7), on_failure="return")``, which decides finiteness
  with ``finite_certificate`` inside;
* ``cert_decide``: ``robust_certificate(ssp, CVaR(0.7), bound=False)``;
* ``cert_bound``: ``robust_certificate(ssp, CVaR(0.7))``, the default: the all-policies
  verdict and the certified value of the attractor's policy (``bound_method`` says which bound
  was used: ``evaluation``, or ``tau`` where the evaluation could not certify);
* ``ratio = cert_bound / solve`` (target: at most 1);
* ``cert_tau`` and ``tau_bound``: the same with ``method="tau"``, the scanned bound
  :math:`\tau \bar c / (1 - \bar u_\tau)` along that policy, for comparison;
* ``max_J``: the largest finite value of the solve, which every bound must exceed.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ssprisk import CVaR, robust_certificate, solve
from ssprisk.io.storm import from_storm
from ssprisk.rover.grid import RoverGrid

from .common import write
from .storm import model_arguments, prism_cases, rover_sides, timed


def measure(name: str, ssp, repeat: int) -> dict:
    risk = CVaR(0.7)
    t_solve, sol = timed(lambda: solve(ssp, risk, on_failure="return"), repeat)
    t_decide, _ = timed(lambda: robust_certificate(ssp, risk, bound=False), repeat)
    t_bound, cert = timed(lambda: robust_certificate(ssp, risk), repeat)
    t_tau, tau = timed(lambda: robust_certificate(ssp, risk, method="tau"), repeat)
    finite = np.isfinite(sol.J)
    return {"model": name, "states": ssp.n_states, "solve": t_solve, "status": sol.status,
            "cert_decide": t_decide, "cert_bound": t_bound, "ratio": t_bound / t_solve,
            "bound_method": cert.bound_method, "bound": cert.bound, "cert_tau": t_tau, "tau_bound": tau.bound,
            "max_J": float(sol.J[finite].max()) if finite.any() else np.nan, "tau": cert.tau}  # fmt: skip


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
