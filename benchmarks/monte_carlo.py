"""Monte Carlo throughput: rover steps per second, and 10^5 runs on the 10x20 grid (target >= 10^6 steps/s)."""

import pandas as pd

import ssprisk
from ssprisk.montecarlo import simulate
from ssprisk.rover.grid import paper_grid

from .common import best_of, parse, write


def main():
    args = parse(__doc__)
    runs_list = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000]
    rows = []
    for M, N in ((4, 5), (10, 20)):
        grid = paper_grid(M, N)
        pol = ssprisk.solve(grid.ssp, ssprisk.CVaR(0.7)).policy
        for runs in runs_list:
            t, mc = best_of(simulate, grid, pol, runs=runs, seed=0, exact=False, progress=False, repeat=1)
            steps = int(mc.lengths.sum())
            rows.append({"grid": f"{M}x{N}", "runs": runs, "seconds": t, "steps": steps, "steps_per_second": steps / t})
    write(
        pd.DataFrame(rows), args.out, "monte_carlo", title="Monte Carlo throughput", x="runs", y="seconds", hue="grid"
    )


if __name__ == "__main__":
    main()
