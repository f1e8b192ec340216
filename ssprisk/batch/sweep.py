r"""Sweeps: many independent solves, on a local process pool, a Dask cluster or serially; resumable.

A sweep is a declarative grid of tasks. Each *spec* is a dict whose values are scalars or
lists; its Cartesian product is the list of tasks (a list of specs is the union of their
products, in order). A task is one model, one risk measure, one solver setting and
optionally a Monte Carlo test, and gives one flat record.

Keys of a spec
--------------
Rover grids (:class:`ssprisk.rover.RoverGrid`), unless ``model`` is given:
``grid`` (``"10x20"``), ``map_seed`` (the layout seed, default 0), ``slip`` (0.1),
``slip_model`` (``"uniform"``), ``obstacle_fraction`` (0.25), ``n_uncertain`` (0),
``displace_prob`` (0.2), ``obstacle_mode`` (``"passable"``), ``collision_cost`` (none; see
:mod:`ssprisk.rover.gridworld`).

Your own model: ``model`` is a picklable callable (a module-level function, or its name
``"package.module:function"``, as in a TOML config) returning an :class:`~ssprisk.SSP` or a
:class:`~ssprisk.rover.RoverGrid`; every key that is not one of the keys below is passed to it as
a keyword argument (and may be a list to sweep over).

Always: ``risk`` (a spec such as ``"cvar:0.3"``, see :func:`ssprisk.parse_risk`; required),
``objective`` (``"nested"``, the default; ``"static"``: :func:`ssprisk.solve_static` of the
total cost, with ``risk`` one of ``e``, ``var:EPS``, ``cvar:EPS`` and ``cost_scale`` its grid;
its record's ``n_iter`` counts the budget levels, and the Monte Carlo and map analyses, which
are for stationary policies, stay empty; or ``"constrained"``: :func:`ssprisk.solve_constrained`,
``risk`` the objective, ``constraint`` the bounds, e.g. ``"P(failure)<=0.05"``, its record's
fields in :mod:`ssprisk.batch.constrained`),
``method`` (``"auto"``), ``tol``, ``max_iter``, ``linear_solver`` (the solver's options,
defaults as in :func:`ssprisk.solve`), ``runs`` (Monte Carlo runs of the optimal policy,
default 0: none), ``floor`` and ``chain`` (rover grids: also compute the collision floor of
the map, :func:`ssprisk.rover.collision_floor`, and the worst-case chain's horizon and effective
slip, :func:`ssprisk.rover.worst_case_chain`; default False).

Records
-------
One row per task: ``key`` (below), the task's parameters, and ``J`` (:math:`J^*(s_0)`, ``inf``
when certified infinite), ``status`` (a :mod:`ssprisk.status` value, or ``"error"``),
``error_bound`` (the certified relative accuracy), ``n_iter``, ``n_states``, ``time_s``,
``fr`` and ``fr_exact`` (the Monte Carlo failure rate and, on rover grids, the exact
Rao-Blackwellized one averaged over the ``runs`` sampled maps, ``fr_exact_se`` its standard error;
NaN without runs), ``fr_nominal`` (rover
grids: the policy's exact collision probability on the nominal map), ``floor``,
``horizon`` and ``effective_slip`` (NaN unless asked for) and ``error`` (empty, or the
exception of a task that failed: a failing task is a record, never the end of the sweep).
Constrained tasks add ``dual_bound``, ``method_used`` and, after every other column, the
constraints' ``value[SPEC]`` and ``least[SPEC]`` and the outcomes' ``p_OUTCOME``
(:mod:`ssprisk.batch.constrained`).

Keys and seeds
--------------
A task's key is a hash of its parameters, the sweep seed and the ssprisk version. Its
randomness (the Monte Carlo runs) comes from ``numpy.random.SeedSequence([seed, *key])``,
so a record depends only on its task, never on the executor, the number of workers or the
order in which tasks finish: the same sweep gives the same values bit for bit serially, on
a process pool and on a Dask cluster (only ``time_s`` differs).

Nothing lost
------------
With ``out=``, finished records are appended to ``out/parts/`` as Parquet files, each
written atomically (:func:`ssprisk.runtime.outputs.atomic_path`) every ``flush_every`` seconds and at
the end; ``out/results.parquet`` (all records of the sweep, in task order) is written when
the sweep completes. A process killed while writing a part (SIGKILL, a power cut) can leave
a hidden temporary file ``parts/.part-*.tmp.parquet``: it is never read, and can be deleted.
Rerunning a sweep into the same folder skips every task whose key is
already there, so an interrupted (even killed) sweep resumes where it stopped and loses at
most the last ``flush_every`` seconds of work. Parquet rather than CSV: the records keep
their types exactly (float64 bit for bit, integers, booleans, empty strings), and a part is
complete or absent, where an appended CSV line can be cut in half by a kill.

Executors
---------
``executor=None`` runs on a local :class:`concurrent.futures.ProcessPoolExecutor` with
``workers`` processes (default ``os.cpu_count()``), which exit within about a second when
the sweep's process dies, even by ``SIGKILL``
(:func:`ssprisk.runtime.processes.die_with_parent`); ``"serial"`` in this process; any
:class:`concurrent.futures.Executor`; or a ``dask.distributed.Client`` (``pip install
ssprisk[dask]``), through its futures API::

    from dask.distributed import Client, LocalCluster
    client = Client(LocalCluster(n_workers=2, processes=True))  # on this machine
    client = Client("tcp://scheduler:8786")                       # or an existing cluster
    ssprisk.sweep(spec, executor=client, out="sweep-out")

On a cluster, every worker needs ssprisk installed (the same version) and ``out`` is written
by the process that calls :func:`sweep`.

Examples
--------
>>> from ssprisk.batch.sweep import sweep
>>> df = sweep({"grid": "4x5", "map_seed": [0, 1], "risk": ["e", "cvar:0.3"]}, executor="serial")
>>> df[["map_seed", "risk", "status"]].values.tolist()
[[0, 'e', 'optimal'], [0, 'cvar:0.3', 'optimal'], [1, 'e', 'optimal'], [1, 'cvar:0.3', 'optimal']]
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import importlib
import itertools
import json
import math
import os
import re
import secrets
import time
from collections.abc import Callable, Iterable, Iterator
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ssprisk.api import solve
from ssprisk.batch.constrained import CONSTRAINED_KEYS, check_constrained_task, constrained_record
from ssprisk.model.mdp import SSP
from ssprisk.montecarlo import simulate
from ssprisk.risk import parse_risk
from ssprisk.rover.analyses import (
    collision_floor,
    exact_failure_probability,
    static_failure_probability,
    worst_case_chain,
)
from ssprisk.rover.grid import RoverGrid
from ssprisk.runtime.outputs import atomic_path
from ssprisk.runtime.processes import die_with_parent
from ssprisk.runtime.progress import bar, check_progress
from ssprisk.static import solve_static

if TYPE_CHECKING:  # annotations only: pandas loads on first use
    import pandas

__all__ = [
    "sweep",
    "expand",
    "task_key",
    "run_task",
    "run_chunk",
    "load_results",
    "ROVER_KEYS",
    "TASK_KEYS",
    "RECORD_FIELDS",
    "MAX_CHUNK",
]

#: Spec keys that build a rover grid (when no ``model`` is given), with their defaults.
ROVER_KEYS = {
    "grid": None,
    "map_seed": 0,
    "slip": 0.1,
    "slip_model": "uniform",
    "obstacle_fraction": 0.25,
    "n_uncertain": 0,
    "displace_prob": 0.2,
    "obstacle_mode": "passable",
    "collision_cost": None,
}
#: Spec keys of every task: the risk measure, the solver's options, the Monte Carlo runs.
TASK_KEYS = ("risk", "objective", "method", "tol", "max_iter", "linear_solver", "cost_scale", "runs", "floor", "chain",
             *CONSTRAINED_KEYS)  # fmt: skip
#: The objectives of a task: nested risk (the default), static risk of the total cost, or constrained planning.
OBJECTIVES = ("nested", "static", "constrained")
_SOLVER_OPTIONS = ("tol", "max_iter", "linear_solver")
#: The result fields of a record (after the key and the parameters).
RECORD_FIELDS = (
    "J",
    "status",
    "error_bound",
    "n_iter",
    "n_states",
    "time_s",
    "fr",
    "fr_exact",
    "fr_exact_se",
    "fr_nominal",
    "floor",
    "horizon",
    "effective_slip",
    "dual_bound",
    "method_used",
    "error",
)


def _version() -> str:
    try:
        return metadata.version("ssprisk")
    except metadata.PackageNotFoundError:  # running from a source tree
        return "unknown"


def _scalar(key: str, v):
    """A JSON-able scalar (the key hashes its JSON); numpy scalars become Python ones."""
    if isinstance(v, np.generic):
        v = v.item()
    if v is None or isinstance(v, bool | int | float | str):
        return v
    raise TypeError(f"spec value of {key!r} must be a number, a string, a bool or None (or a list of them), got {v!r}")


def _resolve_model(model):
    """A model given by name, ``"package.module:function"``, imported; a callable as it is."""
    if not isinstance(model, str):
        if not callable(model):
            raise TypeError(f"model must be a callable or 'package.module:function', got {model!r}")
        return model
    mod, _, fn = model.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"model {model!r} cannot be imported ({exc}); write it as 'package.module:function'") from None


def _model_name(model) -> str:
    name = f"{getattr(model, '__module__', '?')}:{getattr(model, '__qualname__', repr(model))}"
    if "<lambda>" in name or "<locals>" in name:
        raise TypeError(f"model must be a module-level function (worker processes import it by name), got {name}")
    return name


def expand(spec) -> list[dict]:
    """The tasks of a spec (or a list of specs), in order, each a dict of scalars.

    >>> expand({"grid": "4x5", "slip": [0.05, 0.1], "risk": "e"})[1]["slip"]
    0.1

    Lists (and tuples, ranges) are swept over, in the order of the spec's keys, the last
    key fastest; scalars are shared by every task. Rover tasks get every default of
    :data:`ROVER_KEYS` filled in, so that equal tasks have equal keys; a ``model`` becomes
    the string ``"module:qualname"``.

    Raises
    ------
    ValueError
        For a spec without ``risk``, a rover spec without ``grid`` or with an unknown key
        (naming the valid ones), or an empty list.
    TypeError
        For a value that is not a scalar, or a ``model`` that is not a module-level function.
    """
    return [params for params, _ in _expand(spec)]


def _expand(spec) -> list[tuple[dict, Callable | None]]:
    """(params, model callable or None) per task; see :func:`expand`."""
    specs = [spec] if isinstance(spec, dict) else list(spec)
    tasks = []
    for sp in specs:
        if not isinstance(sp, dict):
            raise TypeError(f"a spec must be a dict of parameter lists, got {type(sp).__name__}")
        sp = dict(sp)
        model = sp.pop("model", None)
        model = None if model is None else _resolve_model(model)
        if "risk" not in sp:
            raise ValueError("every spec needs 'risk' (e.g. 'risk': ['e', 'cvar:0.3'])")
        if model is None:
            unknown = sorted(set(sp) - set(ROVER_KEYS) - set(TASK_KEYS))
            if unknown:
                valid = ", ".join([*ROVER_KEYS, *TASK_KEYS, "model"])
                raise ValueError(f"unknown spec key(s) {', '.join(map(repr, unknown))}; valid keys: {valid}")
            if "grid" not in sp:
                raise ValueError("a rover spec needs 'grid' (e.g. 'grid': '10x10'), or give 'model'")
            rover = {k: sp.pop(k, d) for k, d in ROVER_KEYS.items() if k in sp or d is not None}
            sp = {**rover, **sp}
        axes = []
        for k, v in sp.items():
            vals = list(v) if isinstance(v, list | tuple | range) else [v]
            if not vals:
                raise ValueError(f"spec key {k!r} has an empty list of values")
            axes.append([(k, _scalar(k, x)) for x in vals])
        for combo in itertools.product(*axes):
            task = dict(combo)
            if task.get("objective", "nested") not in OBJECTIVES:
                raise ValueError(f"objective must be one of {OBJECTIVES}, got {task['objective']!r}")
            if task.get("objective", "nested") == "nested" and "cost_scale" in task:
                raise ValueError("cost_scale is the cost grid of objective 'static' and 'constrained', not 'nested'")
            check_constrained_task(task)
            if model is not None:
                task = {"model": _model_name(model), **task}
            tasks.append((task, model))
    return tasks


def task_key(params: dict, seed: int) -> str:
    """A 16-hex-digit hash of a task's parameters, the sweep seed and the ssprisk version."""
    blob = json.dumps({"params": params, "seed": int(seed), "version": _version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _seed_words(key: str) -> list[int]:
    return [int(key[i : i + 8], 16) for i in range(0, 16, 8)]


def _grid_size(text) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(text))
    if not m:
        raise ValueError(f"grid must look like '10x20', got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _build(params: dict, model):
    if model is not None:
        kwargs = {k: v for k, v in params.items() if k not in TASK_KEYS and k != "model"}
        obj = model(**kwargs)
        if not isinstance(obj, SSP | RoverGrid):
            raise TypeError(f"model {params['model']} returned a {type(obj).__name__}, not an SSP or a RoverGrid")
        return obj
    M, N = _grid_size(params["grid"])
    kw = {k: params[k] for k in ROVER_KEYS if k not in ("grid", "map_seed") and k in params}
    return RoverGrid(M, N, seed=params["map_seed"], progress=False, **kw)


def _analyses(obj, sol, params: dict, key: str, seed: int) -> dict:
    """The optional parts of a record: Monte Carlo, nominal failure, floor, worst-case chain."""
    out = {}
    pol = np.where(sol.policy >= 0, sol.policy, 0)
    runs = int(params.get("runs", 0) or 0)
    if runs > 0:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), *_seed_words(key)]))
        mc = simulate(obj, pol, runs=runs, seed=rng, exact=isinstance(obj, RoverGrid), progress=False)
        out.update(fr=float(mc.failure_rate), fr_exact=float(mc.exact_failure), fr_exact_se=float(mc.exact_failure_se))
    if isinstance(obj, RoverGrid):
        out["fr_nominal"] = exact_failure_probability(obj, pol)
        if params.get("floor"):
            out["floor"] = collision_floor(obj).probability
        if params.get("chain"):
            chain = worst_case_chain(obj, parse_risk(params["risk"]), sol)
            out.update(horizon=chain.horizon, effective_slip=chain.effective_slip)
    return out


def _static_record(obj, ssp: SSP, params: dict) -> dict:
    """The record fields of a static task: the value, status and bound of :func:`ssprisk.solve_static`
    (``n_iter`` counts its budget levels, or its ERM solves over beta for EVaR, or its policy
    evaluations for ERM) and, on a rover grid, the exact nominal failure probability of its policy
    (``fr_nominal``; the Monte Carlo and the other map analyses stay empty)."""
    sol = solve_static(ssp, params["risk"], tol=params.get("tol"), cost_scale=params.get("cost_scale"),
                       on_failure="return")  # fmt: skip
    st = sol.stats
    n_iter = st.levels or len(st.beta_points) or st.evaluations
    out = {"J": float(sol.value), "status": sol.status, "error_bound": float(sol.error_bound),
           "n_iter": int(n_iter), "n_states": int(ssp.n_states)}  # fmt: skip
    if isinstance(obj, RoverGrid) and np.isfinite(sol.value):
        out["fr_nominal"] = static_failure_probability(obj, sol.policy)
    return out


def _nested_fields(out: dict, obj, ssp: SSP, params: dict, key: str, seed: int) -> None:
    """Fill in ``out`` for a nested task: :func:`ssprisk.solve`'s answer, then the analyses (a
    failing analysis leaves the answer in the record)."""
    opts = {k: params[k] for k in _SOLVER_OPTIONS if k in params}
    sol = solve(ssp, parse_risk(params["risk"]), method=params.get("method", "auto"), on_failure="return",
                progress=False, **opts)  # fmt: skip
    out.update(J=float(sol.value_at()), status=sol.status, n_iter=int(sol.n_iter), n_states=int(ssp.n_states))
    out["error_bound"] = float(sol.stats.error_bound) if sol.stats.error_bound is not None else math.nan
    if np.isfinite(sol.J[ssp.start]):
        out.update(_analyses(obj, sol, params, key, seed))


def run_task(params: dict, key: str, seed: int, model: Callable | None = None) -> dict:
    """Run one task and return its record (see the module docstring); never raises for a task's failure."""
    t0 = time.perf_counter()
    rec = {"key": key, **params}
    out = {"J": math.nan, "status": "error", "error_bound": math.nan, "n_iter": -1, "n_states": -1}
    out.update(fr=math.nan, fr_exact=math.nan, fr_exact_se=math.nan, fr_nominal=math.nan, floor=math.nan,
               horizon=math.nan)  # fmt: skip
    out.update(effective_slip=math.nan, dual_bound=math.nan, method_used="", error="")
    try:
        obj = _build(params, model)
        ssp = obj.ssp if isinstance(obj, RoverGrid) else obj
        objective = params.get("objective", "nested")
        if objective == "constrained":
            out.update(constrained_record(ssp, params, np.random.SeedSequence([int(seed), *_seed_words(key)])))
        elif objective == "static":
            out.update(_static_record(obj, ssp, params))
        else:
            _nested_fields(out, obj, ssp, params, key, seed)
    except Exception as exc:  # a failing task is a record with its error, never the end of the sweep
        out.update(status="error", error=f"{type(exc).__name__}: {exc}"[:500])
    rec.update(out)
    rec["time_s"] = time.perf_counter() - t0
    return rec


# ------------------------------------------------------------------------------ storage
def _parts(out: Path) -> list[Path]:
    return sorted((out / "parts").glob("part-*.parquet"))


def load_results(out: Path | str) -> pandas.DataFrame:
    """Every record stored under ``out`` (all sweeps run into it), one row per task key."""
    import pandas as pd  # loads on first use: import ssprisk stays fast

    parts = _parts(Path(out))
    if not parts:
        return pd.DataFrame(columns=["key"])
    frames = [pd.read_parquet(p) for p in parts]
    # parts are named by time: a task recomputed with resume=False keeps its newest record
    return pd.concat(frames, ignore_index=True).drop_duplicates("key", keep="last").reset_index(drop=True)


def _write_part(out: Path, records: list[dict]) -> None:
    import pandas as pd  # loads on first use: import ssprisk stays fast

    if not records:
        return
    folder = out / "parts"
    folder.mkdir(parents=True, exist_ok=True)
    name = f"part-{time.time_ns():020d}-{secrets.token_hex(3)}.parquet"
    with atomic_path(folder / name) as tmp:  # complete or absent, even when killed
        pd.DataFrame.from_records(records).to_parquet(tmp, index=False)


# ------------------------------------------------------------------------------ executors
def _is_dask_client(executor) -> bool:
    return type(executor).__name__ == "Client" and type(executor).__module__.startswith("distributed")


def run_chunk(jobs: list[tuple]) -> list[dict]:
    """:func:`run_task` for each job of a chunk (what a worker receives), in order."""
    return [run_task(*job) for job in jobs]


#: Most tasks sent to a worker at once: chunks amortize the scheduling of small solves, and a
#: chunk is the most work an interrupted sweep can lose beyond ``flush_every``.
MAX_CHUNK = 5


def _chunks(jobs: list[tuple], n_workers: int) -> list[list[tuple]]:
    """Chunks of at most MAX_CHUNK jobs, at least eight per worker while there are enough jobs."""
    size = max(1, min(MAX_CHUNK, len(jobs) // (8 * max(1, n_workers))))
    return [jobs[i : i + size] for i in range(0, len(jobs), size)]


def _completed(executor, jobs: list[tuple], workers: int | None) -> Iterator[dict]:
    """Run ``run_task(*job)`` for every job; yield the records as they finish."""
    if executor == "serial":
        for job in jobs:
            yield run_task(*job)
        return
    if _is_dask_client(executor):
        from distributed import as_completed

        chunks = _chunks(jobs, len(executor.scheduler_info().get("workers", {})))
        # one batched submission and batched result transfers: a round trip per task would
        # cost more than a small solve
        futures = executor.map(run_chunk, chunks, key=[f"ssprisk-chunk-{c[0][1]}-{len(c)}" for c in chunks],
                               pure=False)  # fmt: skip
        try:
            for _, recs in as_completed(futures, with_results=True):
                yield from recs
        finally:
            executor.cancel([f for f in futures if not f.done()])
        return
    if executor is None:
        n = workers or os.cpu_count() or 1
        # workers exit when this process dies, by any signal: no orphan blocks on the queue's lock
        with cf.ProcessPoolExecutor(max_workers=n, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            yield from _executor_completed(pool, _chunks(jobs, n))
        return
    if not isinstance(executor, cf.Executor):
        raise TypeError(
            "executor must be None (a local process pool), 'serial', a concurrent.futures.Executor or a "
            f"dask.distributed.Client, got {type(executor).__name__}"
        )
    yield from _executor_completed(executor, _chunks(jobs, 1))


def _executor_completed(executor: cf.Executor, chunks: list[list[tuple]]) -> Iterator[dict]:
    futures = [executor.submit(run_chunk, chunk) for chunk in chunks]
    try:
        for fut in cf.as_completed(futures):
            yield from fut.result()
    finally:
        for fut in futures:
            fut.cancel()


def sweep(
    spec,
    *,
    out: Path | str | None = None,
    executor=None,
    workers: int | None = None,
    seed: int = 0,
    resume: bool = True,
    flush_every: float = 2.0,
    progress: bool | None = None,
) -> pandas.DataFrame:
    """Run every task of ``spec`` and return one record per task, in task order.

    Parameters
    ----------
    spec : dict or list of dict
        The tasks (see the module docstring and :func:`expand`).
    out : path-like, optional
        A folder for the records: finished tasks are stored as they finish, and a rerun
        skips them (see "Nothing lost" above). Without it nothing is written.
    executor : None, "serial", concurrent.futures.Executor or dask.distributed.Client
        Where the tasks run (default: a local process pool).
    workers : int, optional
        Processes of the local pool (default ``os.cpu_count()``); only with ``executor=None``.
    seed : int
        The sweep seed; every task's Monte Carlo seed derives from it and the task's key.
    resume : bool
        Reuse the records already in ``out`` (default). False recomputes every task of this
        sweep (the old records of other sweeps in ``out`` are kept).
    flush_every : float
        Seconds between writes of finished records to ``out``.
    progress : None, True or False
        A bar over the tasks (None: only on a terminal).

    Returns
    -------
    pandas.DataFrame
        Columns ``key``, the parameters, then :data:`RECORD_FIELDS`; ``attrs["reused"]`` and
        ``attrs["computed"]`` count the records taken from ``out`` and those computed now.
    """
    import pandas as pd  # loads on first use: import ssprisk stays fast

    check_progress(progress)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if workers is not None and (executor is not None or int(workers) < 1):
        raise ValueError(f"workers={workers!r} sets the size of the local pool: a positive integer with executor=None")
    tasks = _expand(spec)
    keys = [task_key(params, seed) for params, _ in tasks]
    if len(set(keys)) < len(keys):
        raise ValueError("the spec lists the same task twice (two equal parameter sets)")
    folder = Path(out) if out is not None else None
    done = pd.DataFrame(columns=["key"])
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        done = load_results(folder) if resume else done
    have = set(done["key"]) & set(keys)
    jobs = [
        (params, key, int(seed), model) for (params, model), key in zip(tasks, keys, strict=True) if key not in have
    ]
    fresh = _run_jobs(executor, jobs, workers, folder, flush_every, progress, total=len(keys), initial=len(have))
    position = {k: i for i, k in enumerate(keys)}
    fresh.sort(key=lambda rec: position[rec["key"]])  # task order, not completion order: the columns' order too
    frames = [f for f in (done[done["key"].isin(have)], pd.DataFrame.from_records(fresh)) if len(f)]
    records = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["key"])
    result = _in_task_order(records, keys, list(dict.fromkeys(k for params, _ in tasks for k in params)))
    result.attrs.update(reused=len(have), computed=len(fresh))
    if folder is not None:
        with atomic_path(folder / "results.parquet") as tmp:
            result.to_parquet(tmp, index=False)
    return result


def _run_jobs(executor, jobs, workers, folder, flush_every, progress, *, total, initial) -> list[dict]:
    """Run the jobs, storing finished records every ``flush_every`` s; on an interrupt store what finished."""
    fresh: list[dict] = []
    pending: list[dict] = []
    last = time.monotonic()
    pbar = bar(total=total, desc="sweep", unit="task", progress=progress)
    pbar.update(initial)
    try:
        for rec in _completed(executor, jobs, workers) if jobs else ():
            fresh.append(rec)
            pending.append(rec)
            pbar.update()
            if folder is not None and time.monotonic() - last >= flush_every:
                _write_part(folder, pending)
                pending, last = [], time.monotonic()
    finally:  # also on Ctrl-C: what finished is kept for the rerun
        if folder is not None:
            _write_part(folder, pending)
        pbar.close()
    return fresh


def _in_task_order(records: pandas.DataFrame, keys: Iterable[str], params: list[str]) -> pandas.DataFrame:
    """The records in task order: the key, the parameters, :data:`RECORD_FIELDS`, then the fields
    of some tasks only (a constrained task's constraints and outcomes)."""
    keys = list(keys)
    order = {k: i for i, k in enumerate(keys)}
    df = records.assign(_order=records["key"].map(order)).sort_values("_order", kind="stable")
    df = df.drop(columns="_order").reset_index(drop=True)
    params = [c for c in params if c in df.columns and c not in RECORD_FIELDS]  # "floor" is both: one column
    fields = [f for f in RECORD_FIELDS if f in df.columns]
    extra = [c for c in df.columns if c not in ("key", *params, *fields)]
    return df[["key", *params, *fields, *extra]]
