"""Compiled kernels (numba) for the hot loops: internal, not part of the public API.

Each function here takes trusted, already validated arrays of fixed dtypes and does in one
compiled pass what numpy would do as many whole-array operations: the CVaR and EVaR values,
worst cases and roots of short distributions and their validation
(:mod:`ssprisk.kernels.risk`), one level of the static budget DP and the exact cost
distribution's push between levels (:mod:`ssprisk.kernels.levels`), the Q-values of static ERM
and the log-domain step of its divergence certificate (:mod:`ssprisk.kernels.entropic`), the
longest run of a set of pairs (:mod:`ssprisk.kernels.graph`). Each module docstring states the
kernels' error bounds; ``tests/test_kernels.py`` checks them on random input against numpy
references written in the tests.

The modules import numba at their top, so they are *heavy* (``docs/architecture.md``): the
units above import them inside the functions that call them, and ``import ssprisk`` does not
load numba. Every kernel is compiled with ``cache=True``: the first call in a fresh checkout compiles
it, later processes load it from ``__pycache__`` (or numba's user cache where that folder is
read-only); a process pays about 0.8 s once for numba itself and its first cached kernel
(``benchmarks/compile.py`` measures both).

Each is declared with ``@kernel`` (``ssprisk.kernels._jit``): ``@njit(cache=True)`` whose
compilations and cache loads hold SIGINT and SIGTERM back, since a Ctrl-C inside one of numba's
LLVM callbacks is dropped and leaves the kernel broken. This unit imports only
:mod:`ssprisk.runtime` (for :func:`~ssprisk.runtime.processes.deferred_signals`).
"""
