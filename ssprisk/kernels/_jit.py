"""``@kernel``: numba's ``@njit(cache=True)``, compiling and loading with SIGINT/SIGTERM held back.

numba compiles a kernel, or loads it from the cache, in ``Dispatcher.compile``, which calls back
from LLVM into Python through ctypes. A ``KeyboardInterrupt`` raised in such a callback is
printed and dropped ("Exception ignored on calling ctypes callback function"), and numba then
fails with "no compiled object yet". So every kernel's ``compile`` runs inside
:func:`ssprisk.runtime.processes.deferred_signals`: a signal that arrives during it is raised
right after it returns, with the kernel compiled, and an interrupted run exits as interrupted.
Compiled calls do not pass through here: only the first call of a new signature pays the two
handler swaps.
"""

from __future__ import annotations

import functools

from numba import njit

from ssprisk.runtime.processes import deferred_signals

__all__ = ["kernel"]


def kernel(*signatures, **options):
    """``@njit(*signatures, cache=True, **options)`` whose compilations hold signals back.

    With ``signatures`` they are compiled (or loaded) now and no other types compile later,
    as with ``njit(signature)``; without, each new argument type compiles on its first call.
    """

    def wrap(func):
        dispatcher = njit(cache=True, **options)(func)
        compile_ = dispatcher.compile

        @functools.wraps(compile_)
        def compile(sig):
            with deferred_signals():
                return compile_(sig)

        dispatcher.compile = compile  # numba calls self.compile for every new signature
        for sig in signatures:
            dispatcher.compile(sig)
        if signatures:
            dispatcher.disable_compile()
        return dispatcher

    return wrap
