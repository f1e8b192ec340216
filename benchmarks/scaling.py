"""Scaling of the exact solver with the grid size: time, iterations, peak memory, growth exponent.

Each (size, risk, method) runs in a fresh subprocess so that its peak resident memory
(ru_maxrss) is its own. Default sides 10, 30, 100, 300; ``--max-side 1000`` adds the
10^6-state grid. The naive baseline (benchmarks/baseline.py: a fresh sparse LU per Newton step
from J = 0) runs up to 300x300; at 10^6 states one such LU alone takes about 34 s and 3.8 GB.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from .common import write

_CHILD = r"""
import json, resource, sys, time
import ssprisk
from ssprisk.rover.grid import RoverGrid
n, spec = int(sys.argv[1]), sys.argv[2]
t0 = time.perf_counter(); grid = RoverGrid(n, n, seed=1); build = time.perf_counter() - t0
risk = ssprisk.parse_risk(spec)
if sys.argv[3] == "naive":
    from benchmarks.baseline import naive_newton
    out = naive_newton(grid.ssp, risk)
    row = {"seconds": out["seconds"], "iterations": out["steps"], "residual": out["residual"],
           "converged": out["converged"], "linear_solves": out["lu_solves"], "backend": "direct"}
else:
    t0 = time.perf_counter()
    sol = ssprisk.solve(grid.ssp, risk, method="newton", on_failure="return")
    t = time.perf_counter() - t0
    row = {"seconds": t, "iterations": sol.n_iter, "residual": sol.residual, "converged": sol.converged,
           "linear_solves": sol.stats.linear.solves, "backend": sol.stats.linear.backend}
row.update(side=n, states=n * n, risk=risk.name, method=sys.argv[3], build_seconds=build,
           peak_MB=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
print(json.dumps(row))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--max-side", type=int, default=300)
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    args = p.parse_args()
    sides = [10, 20] if args.quick else [s for s in (10, 30, 100, 300, 1000) if s <= args.max_side]
    rows = []
    for n in sides:
        for spec in ("e", "cvar:0.3") if args.quick else ("e", "cvar:0.3", "evar:0.7"):
            for method in ("newton", "naive") if n <= 300 else ("newton",):
                cmd = [sys.executable, "-c", _CHILD, str(n), spec, method]
                res = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).parent.parent)
                if res.returncode != 0:
                    raise RuntimeError(res.stderr[-2000:])
                rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    df = pd.DataFrame(rows)
    cols = ["side", "states", "risk", "method", "seconds", "iterations", "linear_solves", "backend", "converged"]
    df = df[cols + [c for c in df.columns if c not in cols]]
    # growth exponent: slope of log(time) against log(states), per measure, on the sizes >= 100 states
    for (risk, method), g in df.groupby(["risk", "method"]):
        g = g[g.states >= 100]
        if len(g) >= 2:
            slope = np.polyfit(np.log(g.states), np.log(g.seconds), 1)[0]
            df.loc[(df.risk == risk) & (df.method == method), "growth_exponent"] = slope
    title = "Scaling of the exact solver (Newton) and the naive baseline"
    write(df, args.out, "scaling", title=title, x="states", y="seconds", hue=["risk", "method"])


if __name__ == "__main__":
    main()
