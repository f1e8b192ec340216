"""Sweep throughput: 200 solves of 30x30 CVaR_0.3 grids, serially, on the local process pool
(2 workers) and on a 2-worker Dask LocalCluster; speed-up over serial and overhead per task.

Targets (the sweep issue): a speed-up of at least 1.7x over serial on this 2-core machine for
both executors, and a per-task overhead under 20 ms, where the overhead is
``(workers * parallel time - serial time) / tasks``: the time a worker spends on a task
beyond the solve itself (pickling, scheduling, process start-up shared over the tasks).
The local pool is created by each :func:`ssprisk.sweep` call, so its start-up counts; the
Dask cluster is started once before timing, as a user's cluster would be. Each executor runs
the sweep three times (once in ``--quick``): the speed-up is the best time's, as elsewhere in
``benchmarks/``, and ``worst_speedup`` shows the spread (on 2 cores the Dask scheduler and
nannies share the CPUs with the workers, and the runs vary by up to 30%). A control, a
pure-Python loop on a 2-process pool, measures what parallel speed-up the machine gives at
that moment; ``speedup_vs_capacity`` is the sweep's speed-up divided by it.
"""

import concurrent.futures as cf
import time

import pandas as pd

from ssprisk.batch.sweep import sweep

from .common import parse, write


def _busy(n: int = 2_000_000) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def control(workers: int, tasks: int = 8) -> float:
    """The machine's parallel capacity right now: a pure-Python loop, pool time vs serial time.

    On this shared 2-core VM it varies between runs (1.4-2.3x), so the sweep's speed-ups are
    also reported relative to it.
    """
    t0 = time.perf_counter()
    for _ in range(tasks):
        _busy()
    serial = time.perf_counter() - t0
    with cf.ProcessPoolExecutor(workers) as pool:
        list(pool.map(_busy, [2_000_000] * workers))  # start the workers first
        t0 = time.perf_counter()
        list(pool.map(_busy, [2_000_000] * tasks))
        return serial / (time.perf_counter() - t0)


def spec(n: int) -> dict:
    return {"grid": "30x30", "map_seed": list(range(n)), "risk": "cvar:0.3"}


def timed(fn, repeat: int) -> tuple[float, float, pd.DataFrame]:
    """(best, worst) wall time of ``repeat`` calls, and the last result."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), max(times), out


def main():
    args = parse(__doc__)
    n, workers, repeat = (20, 2, 1) if args.quick else (200, 2, 3)
    t_serial, _, ref = timed(lambda: sweep(spec(n), executor="serial", seed=1), repeat)
    rows = [{"executor": "serial", "tasks": n, "seconds": t_serial, "speedup": 1.0, "worst_speedup": 1.0,
             "overhead_ms_per_task": 0.0}]  # fmt: skip
    runs = [("process pool (2 workers)", *timed(lambda: sweep(spec(n), workers=workers, seed=1), repeat))]
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # the [dask] extra is optional
        Client = None
    if Client is not None:
        with (
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
            Client(cluster) as client,
        ):
            sweep(spec(workers), executor=client, seed=2)  # warm the workers' imports
            runs.append(
                ("dask LocalCluster (2 workers)", *timed(lambda: sweep(spec(n), executor=client, seed=1), repeat))
            )
    for name, t, worst, df in runs:
        same = df.drop(columns="time_s").equals(ref.drop(columns="time_s"))
        assert same, f"{name} gave different records than the serial run"
        overhead = (workers * t - t_serial) / n
        rows.append(
            {
                "executor": name,
                "tasks": n,
                "seconds": t,
                "speedup": t_serial / t,
                "worst_speedup": t_serial / worst,
                "overhead_ms_per_task": 1e3 * overhead,
            }
        )
    capacity = control(workers)
    for row in rows:
        row["speedup_vs_capacity"] = row["speedup"] / capacity
    rows.append({"executor": "control: pure-Python loop", "tasks": 8, "seconds": float("nan"), "speedup": capacity})
    write(pd.DataFrame(rows), args.out, "sweep", title="Sweep: 30x30 CVaR_0.3 solves")
    print(pd.DataFrame(rows).to_string(index=False))


if __name__ == "__main__":
    main()
