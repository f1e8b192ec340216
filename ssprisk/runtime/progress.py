"""Progress bars (tqdm, on stderr) with one convention for the whole package.

Every long-running library function takes ``progress=None|True|False``:

``None`` (the default)
    a bar only when stderr is a terminal (tqdm's ``disable=None``), so notebooks, pipes, log
    files and test runs stay clean of bars; a solver's outer iterations then go to the
    ``"ssprisk"`` logger instead (see below);
``True``
    always a bar (the CLI's ``--progress``);
``False``
    never.

What shows a bar: Monte Carlo runs (:func:`ssprisk.simulate`), the rows of
:func:`ssprisk.paper.table1` and :func:`ssprisk.paper.sensitivity`, the construction of rover grids of at
least :data:`ITERATION_MIN_STATES` cells, the outer iterations of the exact solvers on models
of at least :data:`ITERATION_MIN_STATES` states (with the residual and the elapsed time; smaller
solves take well under a second, where a bar is noise), and the convex-concave iterations of a
DCP (:func:`ssprisk.solve_dcp`).

**Progress in a batch log.** A solve of at least :data:`ITERATION_MIN_STATES` states with
``progress=None`` and stderr not a terminal (a batch job, a pipe, a notebook) draws no bar;
it logs its outer iterations on the ``"ssprisk"`` logger at level INFO instead, at most one
line every :data:`LOG_INTERVAL` seconds, and a closing line if it logged any. Python's
logging drops INFO records unless the application configures a handler
(``logging.basicConfig(level=logging.INFO)``, as ``benchmarks/large_grids.py`` does),
so notebooks and test runs stay silent, and solves shorter than :data:`LOG_INTERVAL` log
nothing at all.
"""

from __future__ import annotations

import logging
import sys
import time

from tqdm import tqdm

__all__ = ["check_progress", "bar", "IterationProgress", "dccp_progress", "ITERATION_MIN_STATES", "LOG_INTERVAL"]

#: Models with at least this many states show a bar per solver iteration.
ITERATION_MIN_STATES = 100_000

#: Seconds between two progress lines of one solve on the ``"ssprisk"`` logger.
LOG_INTERVAL = 5.0

_LOGGER = logging.getLogger("ssprisk")


def check_progress(progress) -> bool | None:
    """Validate a ``progress`` argument (None, True or False) and return it.

    Raises
    ------
    TypeError
        For anything else (e.g. the string ``"yes"``).
    """
    if progress is None or isinstance(progress, bool):
        return progress
    raise TypeError(f"progress must be None (a bar on a terminal), True or False, got {progress!r}")


def _disable(progress) -> bool | None:
    return None if check_progress(progress) is None else not progress


def bar(iterable=None, *, total: int | None = None, desc: str, unit: str = "it", progress=None):
    """A tqdm bar on stderr that disappears when done, shown as ``progress`` says (see above)."""
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, disable=_disable(progress))


class IterationProgress:
    """A solver's outer iterations, with the residual and the elapsed time: a bar or log lines.

    Parameters
    ----------
    desc : str
        The solver's name.
    n_states : int
        The model's size; below :data:`ITERATION_MIN_STATES` nothing is shown.
    progress : None, True or False
        True: a bar; False: nothing; None: a bar on a terminal, otherwise INFO lines on the
        ``"ssprisk"`` logger every :data:`LOG_INTERVAL` seconds (module docstring).
    """

    def __init__(self, desc: str, n_states: int, progress=None):
        show = n_states >= ITERATION_MIN_STATES and _disable(progress) is not True
        self._bar = bar(desc=desc, unit="iter", progress=progress) if show else None
        if self._bar is not None and self._bar.disable:  # None on no terminal: log lines instead
            self._bar = None
            self._log = True
        else:
            self._log = False
        self._desc = desc
        self._count = 0
        self._logged = False
        self._t0 = self._last = time.perf_counter()

    def step(self, residual: float) -> None:
        """Count one iteration that reached relative residual ``residual``."""
        self._count += 1
        if self._bar is not None:
            self._bar.update()
            self._bar.set_postfix_str(f"residual {residual:.2e}")  # redraws: iterations are slow here
        elif self._log:
            now = time.perf_counter()
            if now - self._last >= LOG_INTERVAL:
                self._last, self._logged = now, True
                _LOGGER.info(
                    "%s: iteration %d, residual %.2e, %.1f s", self._desc, self._count, residual, now - self._t0
                )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._logged:
            _LOGGER.info("%s: done, %d iterations in %.1f s", self._desc, self._count, time.perf_counter() - self._t0)
        self._log = self._logged = False


class _DCCPIterations(logging.Handler):
    """Counts dccp's per-iteration debug records ("Iteration k: cost=...") into a bar."""

    def __init__(self, pbar):
        super().__init__(logging.DEBUG)
        self.pbar = pbar

    def emit(self, record):
        if record.msg.startswith("Iteration"):
            self.pbar.update()


class dccp_progress:
    """Show dccp's convex-concave iterations as a bar while the block runs.

    dccp reports each iteration on its ``"dccp"`` logger at DEBUG level; this attaches a
    handler there (and lowers the logger's level for the block only), nothing else.
    """

    def __init__(self, max_iter: int, progress=None):
        self.pbar = bar(total=max_iter, desc="DCCP", unit="iter", progress=progress)
        self.logger = logging.getLogger("dccp")

    def __enter__(self):
        if not self.pbar.disable:
            self.handler = _DCCPIterations(self.pbar)
            self.level = self.logger.level
            self.propagate = self.logger.propagate
            self.logger.addHandler(self.handler)
            self.logger.setLevel(logging.DEBUG)
            self.logger.propagate = False  # the debug records are for the bar, not the user's log
        return self

    def __exit__(self, *exc):
        if not self.pbar.disable:
            self.logger.removeHandler(self.handler)
            self.logger.setLevel(self.level)
            self.logger.propagate = self.propagate
        self.pbar.close()
        return False
