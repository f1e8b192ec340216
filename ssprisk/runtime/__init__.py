"""Running work safely: progress bars and atomic, manifest-checked outputs.

Owns :mod:`~ssprisk.runtime.progress` (tqdm bars on stderr, shown when stderr is a terminal)
and :mod:`~ssprisk.runtime.outputs` (atomic writes, staged folders, ``manifest.json``).
May import only :mod:`ssprisk.errors` and :mod:`ssprisk.status`: everything else builds on it.
"""
