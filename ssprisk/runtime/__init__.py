"""Running work safely: progress bars, atomic and manifest-checked outputs, worker processes.

Owns :mod:`~ssprisk.runtime.progress` (tqdm bars on stderr, shown when stderr is a terminal),
:mod:`~ssprisk.runtime.outputs` (atomic writes, journaled staged folders, ``manifest.json``)
and :mod:`~ssprisk.runtime.processes` (pool workers that die with their parent, signals
deferred across a commit).
May import only :mod:`ssprisk.errors` and :mod:`ssprisk.status`: everything else builds on it.
"""
