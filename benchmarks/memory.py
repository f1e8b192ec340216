"""Memory against the transitions: the SSP's storage and a solve's peak, model by model.

For each model of ``benchmarks/storm.py`` (the rover grids, stormpy's PRISM examples and, with
``--suite``, the benchmark suite's MDPs), measured with ``tracemalloc`` (numpy's allocations):

* ``csr_mb``: the CSR size of Storm's transition matrix of the model (float64 values, int32
  columns, int64 row pointers per choice), the reference of the performance issue;
* ``ssp_mb``: ``SSP.nbytes`` (kernel, atom widths, costs) as built (``storage="auto"``) and ``padded_mb`` as
  ``storage="padded"`` would hold it (12 bytes per padded slot), with their ratios to CSR;
* ``build_peak_mb``: the peak while ``from_storm`` builds the SSP (its input is padded);
* ``solve_peak_mb``: the peak above the model during ``solve(ssp, "e")``, and ``buckets_mb``,
  the cached width buckets the solve adds to the model.
"""

from __future__ import annotations

import gc
import tracemalloc

import pandas as pd

from ssprisk import solve
from ssprisk.io.storm import from_storm
from ssprisk.rover.grid import RoverGrid

from .common import write
from .storm import model_arguments, prism_cases, rover_sides


def peak_mb(fn) -> tuple[float, object]:
    """(peak bytes above the start, in MB, while ``fn()`` runs; its result)."""
    gc.collect()
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    out = fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return (peak - base) / 1e6, out


def measure(name: str, build, csr_bytes: int) -> dict:
    build_peak, ssp = peak_mb(build)
    held = ssp.nbytes  # as built: a padded SSP adds an atoms-first copy once it is solved
    solve_peak, sol = peak_mb(lambda: solve(ssp, "e", on_failure="return"))
    buckets = sum(b.succT.nbytes + b.probT.nbytes for b in ssp.atom_buckets or ())
    padded = ssp.n_states * ssp.n_actions * ssp.n_successors * 12
    csr = csr_bytes / 1e6
    return {"model": name, "states": ssp.n_states, "K": ssp.n_successors, "storage": ssp.storage,
            "csr_mb": csr, "ssp_mb": held / 1e6, "ssp/csr": held / csr_bytes,
            "padded_mb": padded / 1e6, "padded/csr": padded / csr_bytes, "build_peak_mb": build_peak,
            "solve_peak_mb": solve_peak, "buckets_mb": buckets / 1e6, "status": sol.status}  # fmt: skip


def storm_csr_bytes(model) -> int:
    M = model.transition_matrix
    return M.nr_entries * 12 + (M.nr_rows + 1) * 8


def main():
    args = model_arguments(__doc__.splitlines()[0]).parse_args()
    rows = []
    for side in rover_sides(args):
        ssp = RoverGrid(side, side, seed=1).ssp
        pairs, _, _ = ssp.positive_atoms()
        csr = pairs.size * 12 + (int(ssp.available.sum()) + 1) * 8
        rows.append(measure(f"rover {side}x{side}", lambda s=side: RoverGrid(s, s, seed=1).ssp, csr))
        print(rows[-1], flush=True)
    for name, _family, _constants, source, model, label in prism_cases(args):
        build = lambda m=model, r=source["reward"], t=label: from_storm(m, reward=r, target=t)  # noqa: E731
        rows.append(measure(name, build, storm_csr_bytes(model)))
        print(rows[-1], flush=True)
    write(pd.DataFrame(rows), args.out, "memory", title="SSP storage and solve peak against the CSR size")


if __name__ == "__main__":
    main()
