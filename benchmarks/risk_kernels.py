"""CVaR and EVaR evaluations per second on batches of distributions (target: 10^6 five-point
distributions in < 1 s for CVaR and < 3 s for EVaR)."""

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
        for r in (Expectation(), CVaR(0.3), CVaR(0.7), EVaR(0.3), EVaR(0.7)):
            t, _ = best_of(r.value, v, p, repeat=1 if n >= 1_000_000 else 3)
            rows.append({"n": n, "risk": r.name, "seconds": t, "per_second": n / t})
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
