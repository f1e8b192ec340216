"""The 10^6-cell and 4·10^6-cell rover grids, two implementations side by side.

Each case (side, risk, implementation) runs in a fresh subprocess, ``RoverGrid(n, n, seed=1)``
then ``solve(ssp, risk)``: the solve time includes loading (or compiling) the numba kernels,
and the peak resident memory (ru_maxrss) is the case's own. With ``--old PATH`` every case
runs first with ``PYTHONPATH=PATH`` (e.g. a checkout of the previous commit) and then with
this checkout, back to back, and the table gives new / old. The child configures the
``"ssprisk"`` logger at INFO, so a solve's progress lines (one every
``ssprisk.runtime.progress.LOG_INTERVAL`` seconds) go to this process's stderr: a batch
job's log shows where a long solve is.

    python -m benchmarks.large_grids --sides 1000 --risks E CVaR_0.3 EVaR_0.7 --old /path/to/main

``--quick``: the 150×150 grid (22,500 cells, enough for the AMG backend) under E, this checkout only.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

from .common import write

_CHILD = r"""
import json, logging, resource, sys, time
import ssprisk
logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr)
logging.getLogger("ssprisk").info("ssprisk from %s", ssprisk.__file__)
from ssprisk.rover.grid import RoverGrid
n, spec = int(sys.argv[1]), sys.argv[2]
t0 = time.perf_counter(); ssp = RoverGrid(n, n, seed=1).ssp; build = time.perf_counter() - t0
t0 = time.perf_counter(); sol = ssprisk.solve(ssp, spec); seconds = time.perf_counter() - t0
lin = sol.stats.linear
print(json.dumps({"side": n, "risk": spec, "seconds": seconds, "build_seconds": build, "status": sol.status,
                  "newton_steps": sol.n_iter, "amg_setups": lin.amg_setups, "krylov": lin.krylov_iterations,
                  "fallbacks": lin.fallbacks, "value": float(sol.value_at(ssp.start)), "bound": sol.error_bound,
                  "peak_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run_case(side: int, risk: str, pythonpath: str) -> dict:
    env = dict(os.environ, PYTHONPATH=pythonpath)
    with tempfile.TemporaryDirectory() as cwd:  # "python -c" puts the working directory first on sys.path
        cmd = [sys.executable, "-c", _CHILD, str(side), risk]
        out = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sides", type=int, nargs="+", default=[1000])
    p.add_argument("--risks", nargs="+", default=["E", "CVaR_0.3", "EVaR_0.7"])
    p.add_argument("--old", help="PYTHONPATH of the implementation to compare with (run first)")
    p.add_argument("--quick", action="store_true", help="the 150x150 grid under E only (a smoke test)")
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    args = p.parse_args()
    if args.quick:
        args.sides, args.risks = [150], ["E"]
    here = str(Path(__file__).resolve().parent.parent)
    impls = ([("old", args.old)] if args.old else []) + [("new", here)]
    head = ["grid", "risk", "impl", "solve [s]", "Newton steps", "AMG setups", "Krylov", "status", "value", "bound"]
    head += ["peak RSS [MiB]", "new/old"]
    table = []
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for side in args.sides:
        for risk in args.risks:
            rows = {}
            for name, path in impls:
                r = rows[name] = run_case(side, risk, path)
                ratio = f"{r['seconds'] / rows['old']['seconds']:.2f}" if name == "new" and "old" in rows else ""
                cells = [f"{side}×{side}", risk, name, f"{r['seconds']:.1f}", r["newton_steps"], r["amg_setups"]]
                cells += [r["krylov"], r["status"], f"{r['value']:.10g}", f"{r['bound']:.1e}"]
                cells += [f"{r['peak_MiB']:,.0f}", ratio]
                print("| " + " | ".join(map(str, cells)) + " |", flush=True)
                table.append(dict(r, impl=name, new_over_old=ratio))
    title = "Rover grids, RoverGrid(n, n, seed=1), solve(ssp, risk), fresh process per case"
    write(pd.DataFrame(table), args.out, "large_grids", title=title)


if __name__ == "__main__":
    main()
