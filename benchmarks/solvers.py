"""VI, PI, Newton and the naive baseline on rover grids (issue #3: 100x100 CVaR_0.3 < 2 s, EVaR_0.7 < 5 s)."""

import warnings

import pandas as pd

import ssprisk
from ssprisk import CVaR, EVaR, Expectation
from ssprisk.rover.grid import RoverGrid

from .baseline import naive_newton
from .common import best_of, parse, write


def main():
    args = parse(__doc__)
    sizes = [10, 20] if args.quick else [10, 30, 100, 300]
    rows = []
    for n in sizes:
        grid = RoverGrid(n, n, seed=1)
        for risk in (Expectation(), CVaR(0.3), EVaR(0.7)):
            ref = None
            for method in ("newton", "pi", "vi"):
                opts = {"max_iter": 20_000} if method == "vi" else {}
                if method == "vi" and n >= 300:
                    opts["max_iter"] = 300  # capped: VI would need tens of thousands of sweeps here
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ssprisk.ConvergenceWarning)
                    t, sol = best_of(
                        ssprisk.solve,
                        grid.ssp,
                        risk,
                        method=method,
                        repeat=3 if n <= 30 else 1,
                        on_failure="return",
                        **opts,
                    )
                ref = sol.value_at() if ref is None else ref
                rows.append(
                    {
                        "grid": f"{n}x{n}",
                        "states": n * n,
                        "risk": risk.name,
                        "method": method,
                        "seconds": t,
                        "iterations": sol.n_iter,
                        "converged": sol.converged,
                        "residual": sol.residual,
                        "J(s0)": sol.value_at(),
                        "rel_diff_to_newton": abs(sol.value_at() - ref) / ref,
                    }
                )
            base = naive_newton(grid.ssp, risk)
            rows.append(
                {
                    "grid": f"{n}x{n}",
                    "states": n * n,
                    "risk": risk.name,
                    "method": "naive",
                    "seconds": base["seconds"],
                    "iterations": base["steps"],
                    "converged": base["converged"],
                    "residual": base["residual"],
                    "J(s0)": base["J(s0)"],
                    "rel_diff_to_newton": abs(base["J(s0)"] - ref) / ref,
                }
            )
    df = pd.DataFrame(rows)
    write(
        df, args.out, "solvers", title="Exact solvers on rover grids", x="states", y="seconds", hue=["risk", "method"]
    )


if __name__ == "__main__":
    main()
