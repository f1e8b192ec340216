"""CVaR and EVaR evaluations per second on batches of distributions (targets: 10^6 five-point
distributions in < 1 s for CVaR and < 3 s for EVaR; the performance issue: CVaR at most 0.5x a
plain per-row ``np.sort`` of the same values, measured in the same run (``vs_sort``), EVaR
<= 1.5 s)."""

import numpy as np
import pandas as pd

from ssprisk import CVaR, EVaR, Expectation

from .common import best_of, parse, write


def main():
    args = parse(__doc__)
    sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000]
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        v = rng.random((n, 5)) * 1e3
        p = rng.dirichlet(np.ones(5), size=n)
        t_sort, _ = best_of(np.sort, v, -1, repeat=3)
        rows.append({"n": n, "risk": "np.sort", "seconds": t_sort, "per_second": n / t_sort, "vs_sort": 1.0})
        for r in (Expectation(), CVaR(0.3), CVaR(0.7), EVaR(0.3), EVaR(0.7)):
            t, _ = best_of(r.value, v, p, repeat=3)
            rows.append({"n": n, "risk": r.name, "seconds": t, "per_second": n / t, "vs_sort": t / t_sort})
    write(
        pd.DataFrame(rows),
        args.out,
        "risk_kernels",
        title="Risk kernels: batched value()",
        x="n",
        y="seconds",
        hue="risk",
    )


if __name__ == "__main__":
    main()
