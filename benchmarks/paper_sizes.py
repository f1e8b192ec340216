"""Table 1's 15 rows: our exact solver, VI and both DCPs against the paper's reported times."""

import warnings

import pandas as pd

import ssprisk
from ssprisk.experiments import PAPER_RISKS, paper_table
from ssprisk.rover import PAPER_SIZES, paper_grid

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
            t, sol = best_of(ssprisk.solve, grid.ssp, risk, repeat=5)
            row.update(pi_s=t, pi_residual=sol.residual)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ssprisk.ConvergenceWarning)
                # VI is capped at 20,000 sweeps: the EVaR_0.3 rows would need far more
                row["vi_s"], vi = best_of(ssprisk.solve, grid.ssp, risk, method="vi", max_iter=20_000, repeat=1)
                row["vi_converged"] = vi.converged
            for f in ("exact", "paper"):
                try:
                    row[f"dcp_{f}_s"], _ = best_of(ssprisk.solve_dcp, grid.ssp, risk, formulation=f, repeat=1)
                except (ssprisk.SolverError, ssprisk.IllPosedError):
                    row[f"dcp_{f}_s"] = float("nan")
            p = ref[(ref.M == M) & (ref.N == N) & (ref.risk == risk.name)]
            row["paper_s"] = float(p.time_paper_s.iloc[0])
            row["speedup_vs_paper"] = row["paper_s"] / row["pi_s"]
            row["speedup_vs_vi"] = row["vi_s"] / row["pi_s"]
            rows.append(row)
    df = pd.DataFrame(rows)
    write(df, args.out, "paper_sizes", title="Paper sizes: wall time per solve", x="states", y="pi_s", hue="risk")
    print(f"all rows together (PI): {df.pi_s.sum():.3f} s; slowest row {df.pi_s.max() * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
