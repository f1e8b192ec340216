"""The robust certificate's cost against the solve it certifies (nested CVaR_0.7), model by model.

For each model of ``benchmarks/storm.py`` (the rover grids, stormpy's PRISM examples and, with
``--suite``, the benchmark suite's MDPs), in the same process, best of ``--repeat``:

* ``solve``: ``ssprisk.solve(ssp, CVaR(0.7), on_failure="return")``, which decides finiteness
  with ``robust_certificate(bound=False)`` inside;
* ``cert_decide``: ``robust_certificate(ssp, CVaR(0.7), bound=False)``;
* ``cert_bound``: ``robust_certificate(ssp, CVaR(0.7))``, the default, which adds the
  all-policies verdict and the bound :math:`\\tau \\bar c / (1 - \\bar u_\\tau)` scanned over
  :math:`\\tau`;
* ``ratio = cert_bound / solve``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ssprisk import CVaR, robust_certificate, solve
from ssprisk.io import from_storm
from ssprisk.rover import RoverGrid

from .common import write
from .storm import EXAMPLES, PRISM, QUICK, SUITE, prism_model, timed


def measure(name: str, ssp, repeat: int) -> dict:
    risk = CVaR(0.7)
    t_solve, sol = timed(lambda: solve(ssp, risk, on_failure="return"), repeat)
    t_decide, _ = timed(lambda: robust_certificate(ssp, risk, bound=False), repeat)
    t_bound, cert = timed(lambda: robust_certificate(ssp, risk), repeat)
    finite = np.isfinite(sol.J)
    return {"model": name, "states": ssp.n_states, "solve": t_solve, "status": sol.status,
            "cert_decide": t_decide, "cert_bound": t_bound, "ratio": t_bound / t_solve, "tau": cert.tau,
            "bound": cert.bound, "max_J": float(sol.J[finite].max()) if finite.any() else np.nan}  # fmt: skip


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one small PRISM model and a 20x20 rover")
    p.add_argument("--suite", help="a checkout of prismmodelchecker/prism-benchmarks: add its MDPs")
    p.add_argument("--rover", default="100,300", help="rover sides, comma-separated (default 100,300)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    args = p.parse_args()
    cases = QUICK if args.quick else PRISM + (SUITE if args.suite else [])
    sides = [20] if args.quick else [int(s) for s in args.rover.split(",") if s]
    rows = []
    for side in sides:
        rows.append(measure(f"rover {side}x{side}", RoverGrid(side, side, seed=1).ssp, args.repeat))
        print(rows[-1], flush=True)
    for name, _family, file, constants, reward, target in cases:
        path = Path(args.suite) / "models" / "mdps" / file[6:] if file.startswith("suite:") else EXAMPLES / file
        model, _, label = prism_model(path, constants, reward, target)
        rows.append(measure(name, from_storm(model, reward=reward, target=label), args.repeat))
        print(rows[-1], flush=True)
    title = "robust_certificate(bound=True) against the CVaR_0.7 solve"
    write(pd.DataFrame(rows), args.out, "certificate", title=title)


if __name__ == "__main__":
    main()
