"""Compiled kernels (numba) for the hot loops: internal, not part of the public API.

Each function here takes trusted, already validated arrays of fixed dtypes and does one pass
that numpy would do as many whole-array operations: the CVaR value and worst case of short
distributions and the validation of distributions (:mod:`ssprisk.kernels.risk`), one level of
the static budget DP and the exact cost distribution's push between levels
(:mod:`ssprisk.kernels.levels`), the Q-values of static ERM and the log-domain step of its
divergence certificate (:mod:`ssprisk.kernels.entropic`). The numpy code they replaced is kept only where a test uses it
as an independent reference.

The modules import numba at their top, so they are *heavy* (``docs/architecture.md``): the
units above import them inside the functions that call them, and ``import ssprisk`` does not
load numba (about 0.4 s). Every kernel is ``@njit(cache=True)``: the first call in a fresh
checkout compiles it (the time is measured in ``benchmarks/compile.py``), later processes load
it from ``__pycache__``. The kernels are written to do the floating-point operations of the
numpy code they replace in the same order, so their results are the same to the last bit
(``tests/test_kernels.py`` checks it on random input).

This unit imports nothing from ssprisk.
"""
