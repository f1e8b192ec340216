"""Scaling of the exact solver with the grid size: time, iterations, peak memory, growth exponent.

Each (size, risk) runs in a fresh subprocess so that its peak resident memory (ru_maxrss) is its
own. Default sides 10, 30, 100, 300; ``--max-side 1000`` adds the 10^6-state grid (slow today: see
RESULTS.md).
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
from ssprisk.rover import RoverGrid
n, spec = int(sys.argv[1]), sys.argv[2]
t0 = time.perf_counter(); grid = RoverGrid(n, n, seed=1); build = time.perf_counter() - t0
t0 = time.perf_counter(); sol = ssprisk.solve(grid.ssp, ssprisk.parse_risk(spec), method="newton")
t = time.perf_counter() - t0
print(json.dumps({"side": n, "states": n * n, "risk": sol.risk.name, "seconds": t, "build_seconds": build,
                  "iterations": sol.n_iter, "residual": sol.residual, "converged": sol.converged,
                  "peak_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--max-side", type=int, default=300)
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    args = p.parse_args()
    sides = [10, 20, 30] if args.quick else [s for s in (10, 30, 100, 300, 1000) if s <= args.max_side]
    rows = []
    for n in sides:
        for spec in ("e", "cvar:0.3", "evar:0.7"):
            res = subprocess.run([sys.executable, "-c", _CHILD, str(n), spec], capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(res.stderr[-2000:])
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    df = pd.DataFrame(rows)
    # growth exponent: slope of log(time) against log(states), per measure, on the sizes >= 100 states
    for risk, g in df.groupby("risk"):
        g = g[g.states >= 100]
        if len(g) >= 2:
            slope = np.polyfit(np.log(g.states), np.log(g.seconds), 1)[0]
            df.loc[df.risk == risk, "growth_exponent"] = slope
    write(df, args.out, "scaling", title="Scaling of the exact solver (Newton)", x="states", y="seconds", hue="risk")


if __name__ == "__main__":
    main()
