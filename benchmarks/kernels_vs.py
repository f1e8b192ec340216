"""The compiled kernels of another checkout (``--old DIR``, e.g. main's) against this one's, in one
process: each case runs old and new alternately, best of ``--repeat``, and reports the ratio
new/old and the largest relative difference of the first output. Without ``--old`` it compares
this checkout with itself (a smoke test: ratios near 1, no differences).

Both copies compile into a fresh numba cache in a temporary folder (the old one from a copy of
its ``ssprisk/kernels``), so neither checkout's ``__pycache__`` is touched.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .common import write

HERE = Path(__file__).resolve().parents[1]


def _load(name: str, kernels_dir: Path, modules) -> dict:
    spec = importlib.util.spec_from_file_location(
        name, kernels_dir / "__init__.py", submodule_search_locations=[str(kernels_dir)]
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return {m: importlib.import_module(f"{name}.{m}") for m in modules}


def _cases(quick: bool) -> list:
    rng = np.random.default_rng(0)
    n5, n9, S = (20_000, 6_000, 2_000) if quick else (1_000_000, 300_000, 20_000)
    cases = []
    for K, n in ((5, n5), (9, n9)):
        v = rng.random((n, K)) * 1e3
        p = rng.dirichlet(np.ones(K), size=n)
        vT, pT = np.ascontiguousarray(v.T), np.ascontiguousarray(p.T)
        m = n // 10
        h = np.full(m, np.nan)
        ev = (np.ascontiguousarray(vT[:, :m]), np.ascontiguousarray(pT[:, :m]), 0.3, 1e-10, 50, h)
        cases += [
            ("cvar_values", K, n, "risk", (vT, pT, 0.3)),
            ("cvar_values_checked", K, n, "risk", (v, p, 0.3, 1e-9)),
            ("cvar_worst_case", K, n, "risk", (v, p, 0.3)),
            ("evar_columns", K, m, "risk", (*ev, False)),
            ("evar_columns (q)", K, m, "risk", (*ev, True)),
        ]
    for K in (5, 9):
        flat = rng.random(5 * S)
        gather = rng.integers(0, 5 * S, (S, 4, K))
        weight, allowed = rng.random((S, 4, K)), rng.random((S, 4)) < 0.9
        cases.append(("level_step", K, S, "levels", (flat, gather, weight, allowed, np.inf, False)))
    S, K, ring = 10 * S, 5, 4
    succ, prob = rng.integers(0, S, (S, K)).astype(np.int32), rng.dirichlet(np.ones(K), size=S)
    steps, y, absorbing = rng.integers(0, ring, (S, K)), rng.random(S), rng.random(S) < 0.1
    cases.append(("push_mass", K, S, "levels", (y, succ, prob, steps, 3, np.zeros((ring, S)))))
    cases.append(("free_step_mass", K, S, "levels", (y, succ, prob, steps, absorbing)))
    return cases


def _first(out):
    return out[0] if isinstance(out, tuple) else out


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--old", default=str(HERE), help="the other checkout (default: this one)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="small sizes of the levels kernels only (a smoke test)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "out"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["NUMBA_CACHE_DIR"] = str(Path(tmp) / "cache")  # before numba is imported
        old_dir = Path(tmp) / "old_kernels"
        shutil.copytree(Path(args.old) / "ssprisk" / "kernels", old_dir, ignore=shutil.ignore_patterns("__pycache__"))
        # quick: the levels kernels only (risk's explicitly typed kernels take most of the compile time)
        modules = ("levels",) if args.quick else ("risk", "levels")
        old, new = (
            _load(n, d, modules) for n, d in (("_old_kernels", old_dir), ("_new_kernels", HERE / "ssprisk" / "kernels"))
        )
        rows = []
        for name, K, n, module, call in (c for c in _cases(args.quick) if c[3] in modules):
            fn = name.split(" ")[0]
            f_old, f_new = getattr(old[module], fn), getattr(new[module], fn)
            a, b = _first(f_old(*call)), _first(f_new(*call))  # compile, and the outputs
            best = [np.inf, np.inf]
            for _ in range(args.repeat):
                for j, f in enumerate((f_old, f_new)):
                    t0 = time.perf_counter()
                    f(*call)
                    best[j] = min(best[j], time.perf_counter() - t0)
            diff = np.nan
            if isinstance(a, np.ndarray):
                fin = np.isfinite(a) & np.isfinite(b)
                diff = float(np.max(np.abs(a - b)[fin] / np.maximum(np.abs(a[fin]), 1e-300), initial=0.0))
            rows.append({"kernel": name, "K": K, "n": n, "old_ms": best[0] * 1e3, "new_ms": best[1] * 1e3,
                         "new_vs_old": best[1] / best[0], "max_rel_diff": diff})  # fmt: skip
    write(pd.DataFrame(rows), args.out, "kernels_vs", title=f"Kernels: {args.old} (old) against {HERE} (new)")


if __name__ == "__main__":
    main()
