"""The compiled kernels' first-call cost: with an empty cache (a fresh NUMBA_CACHE_DIR), from the
cache, and without numba at all (``import ssprisk`` does not load it).

Each case runs in a fresh process; ``seconds`` is the wall time of the case's code alone, the
interpreter's start excluded. ``first use`` solves Table 1's 4x5 grid under one measure of each
kind and one static problem of each kind, which compiles (or loads) every kernel the solvers
use. The issue's budget: the test suite and ``ssprisk reproduce`` on a fresh clone must not get
slower; the cold column is what a fresh clone pays once per process that first meets a kernel
(the test workers and the notebook kernels each load what another process compiled).
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

from .common import parse, write

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "import ssprisk": "import ssprisk",
    "import the kernels": "import ssprisk.kernels.risk, ssprisk.kernels.levels, ssprisk.kernels.entropic",
    "first use": (
        "import ssprisk\n"
        "from ssprisk.rover.grid import paper_grid\n"
        "ssp = paper_grid(4, 5).ssp\n"
        "for r in ('e', 'cvar:0.3', 'evar:0.3'):\n"
        "    ssprisk.solve(ssp, r)\n"
        "for r in ('cvar:0.3', 'var:0.3', 'evar:0.3'):\n"
        "    ssprisk.solve_static(ssp, r)\n"
    ),
}

TIMER = "import time\nt0 = time.perf_counter()\n{code}\nprint(time.perf_counter() - t0)\n"


def run(code: str, cache: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", TIMER.format(code=code)], env=env, cwd=ROOT, check=True,
                         capture_output=True, text=True)  # fmt: skip
    return float(out.stdout.strip().splitlines()[-1])


def main():
    args = parse(__doc__)
    rows = []
    for name, code in list(CASES.items())[: 2 if args.quick else None]:
        with tempfile.TemporaryDirectory() as cache:
            cold = run(code, cache)  # an empty cache: every kernel this code meets compiles
            warm = min(run(code, cache) for _ in range(1 if args.quick else 3))
        rows.append({"case": name, "cold_cache_s": cold, "warm_cache_s": warm, "compile_s": cold - warm})
    write(pd.DataFrame(rows), args.out, "compile", title="First-call cost of the compiled kernels")


if __name__ == "__main__":
    main()
