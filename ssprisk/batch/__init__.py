"""Batches of solves: parameter sweeps on a process pool or a Dask cluster, resumable.

Owns :func:`sweep` (task expansion, seeds from task keys, Parquet parts written atomically,
resume) and the default task on rover grids. May import :mod:`ssprisk.rover`,
:mod:`ssprisk.api` and everything below them.
"""

from ssprisk.batch.sweep import expand, load_results, sweep, task_key

__all__ = ["sweep", "expand", "task_key", "load_results"]
