"""Table 1's 15 rows: our exact solvers (Newton, the default, and PI), VI, the naive baseline
and both DCPs against the paper's reported times."""

import warnings

import pandas as pd

import ssprisk
from ssprisk.paper.reproduction import PAPER_RISKS, paper_table
from ssprisk.rover.grid import PAPER_SIZES, paper_grid

from .baseline import naive_newton
from .common import best_of, parse, write


def main():
    args = parse(__doc__)
    sizes = PAPER_SIZES[:1] if args.quick else PAPER_SIZES
    ref = paper_table()
    rows = []
    for M, N in sizes:
        grid = paper_grid(M, N)
        for risk in PAPER_RISKS:
            row = {"grid": f"{M}x{N}", "states": M * N, "risk": risk.name}
            t, sol = best_of(ssprisk.solve, grid.ssp, risk, repeat=7, on_failure="return")
            row.update(newton_s=t, newton_residual=sol.residual)
            row["pi_s"], _ = best_of(ssprisk.solve, grid.ssp, risk, method="pi", repeat=5, on_failure="return")
            row["naive_s"] = min(naive_newton(grid.ssp, risk)["seconds"] for _ in range(3))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ssprisk.ConvergenceWarning)
                # VI is capped at 20,000 sweeps: the EVaR_0.3 rows would need far more
                row["vi_s"], vi = best_of(
                    ssprisk.solve, grid.ssp, risk, method="vi", max_iter=20_000, repeat=1, on_failure="return"
                )
                row["vi_converged"] = vi.converged
            for f in ("exact", "paper"):
                try:
                    row[f"dcp_{f}_s"], _ = best_of(ssprisk.solve_dcp, grid.ssp, risk, formulation=f, repeat=1)
                except (ssprisk.SolverError, ssprisk.IllPosedError):
                    row[f"dcp_{f}_s"] = float("nan")
            p = ref[(ref.M == M) & (ref.N == N) & (ref.risk == risk.name)]
            row["paper_s"] = float(p.time_paper_s.iloc[0])
            row["speedup_vs_paper"] = row["paper_s"] / row["newton_s"]
            row["speedup_vs_vi"] = row["vi_s"] / row["newton_s"]
            row["speedup_vs_naive"] = row["naive_s"] / row["newton_s"]
            rows.append(row)
    df = pd.DataFrame(rows)
    write(df, args.out, "paper_sizes", title="Paper sizes: wall time per solve", x="states", y="newton_s", hue="risk")
    print(f"all rows together (Newton): {df.newton_s.sum():.3f} s; slowest row {df.newton_s.max() * 1e3:.1f} ms")
    print(f"all rows together (PI): {df.pi_s.sum():.3f} s; naive baseline: {df.naive_s.sum():.3f} s")


if __name__ == "__main__":
    main()
