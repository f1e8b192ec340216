"""Worker processes that die with their parent, and signals deferred across a critical section.

**Pool workers.** A local process pool's workers share the pipes and locks of their parent's
call queue. When the parent is killed (``kill -9``, an out-of-memory kill, a closed terminal),
nothing tells them: a worker waiting for the queue's lock waits forever, because another
worker holds the pipe's write end open. :func:`die_with_parent` is the pool's initializer. On
Linux it asks the kernel to send the worker ``SIGKILL`` when its parent dies
(``prctl(PR_SET_PDEATHSIG)``, which no lock can block); everywhere it also starts a daemon
thread that checks the parent's pid every :data:`WATCH_INTERVAL` seconds and exits the
worker when it has changed (the worker was re-parented).

**Deferred signals.** :func:`deferred_signals` holds ``SIGINT`` and ``SIGTERM`` back across a
short critical section (the moves that commit a run's outputs), then delivers them: the
section runs to its end, and the interrupt still happens, right after it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator

__all__ = ["WATCH_INTERVAL", "Terminated", "die_with_parent", "deferred_signals", "sigterm_raises"]

#: Seconds between two checks of the parent's pid in a worker (where the kernel cannot do it).
WATCH_INTERVAL = 1.0

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _kernel_death_signal() -> bool:
    """Ask Linux to SIGKILL this process when its parent thread exits; whether it worked."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _die() -> None:
    # at once, from any thread, without the interpreter's shutdown (which could wait on the locks)
    os.kill(os.getpid(), signal.SIGKILL)


def _watch(parent: int) -> None:
    while True:
        time.sleep(WATCH_INTERVAL)
        if os.getppid() != parent:
            _die()  # the parent is gone: nothing will collect this worker's results


def die_with_parent(parent: int) -> None:
    """Initializer of a pool worker: exit when the process ``parent`` dies, by any signal.

    Parameters
    ----------
    parent : int
        The pid of the process that owns the pool (``os.getpid()`` there).

    Notes
    -----
    ``SIGTERM`` is reset to its default action, so that ``kill`` ends a worker whatever the
    parent had installed. The parent may already be gone when this runs; then the worker
    exits at once.
    """
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _kernel_death_signal()
    if os.getppid() != parent:  # died before the kernel was asked
        _die()
    threading.Thread(target=_watch, args=(parent,), name="ssprisk-parent-watch", daemon=True).start()


_DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold ``SIGINT`` and ``SIGTERM`` back until the block ends, then deliver them.

    In the main thread, each signal whose handler is not ``SIG_IGN`` is recorded instead of
    handled while the block runs; at its end the previous handlers come back and each recorded
    signal is raised again, once (``SIGINT``: a ``KeyboardInterrupt`` right after the block).
    Elsewhere (a thread cannot set handlers) the block runs as is. ``SIGKILL`` cannot be held
    back: the journal of :func:`ssprisk.runtime.outputs.staged_folder` covers it.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {}
    for sig in _DEFERRED:
        old = signal.getsignal(sig)
        if old is signal.SIG_IGN or old is None:  # ignored (a background job), or not set from Python
            continue
        previous[sig] = old
        signal.signal(sig, lambda num, _frame: caught.append(num))
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        for sig in dict.fromkeys(caught):
            signal.raise_signal(sig)


class Terminated(KeyboardInterrupt):
    """``SIGTERM`` as an exception (:func:`sigterm_raises`): cleanup runs as for Ctrl-C."""


def _raise_terminated(num, frame):
    raise Terminated("SIGTERM")


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Within the block, ``SIGTERM`` raises :class:`Terminated` (where its action is the default:
    the process would otherwise end without running ``finally`` blocks, leaving a staging
    folder behind). A handler set by the caller is kept; threads other than the main one run
    the block as is."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
