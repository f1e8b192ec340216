"""Atomic output files: a file appears under its final name complete, or not at all.

Every writer of the package (the CLI's tables, :func:`ssprisk.paper.figures.save`) goes through
:func:`atomic_path`: the content is written to a hidden temporary file in the *same* folder (so
the final :func:`os.replace` is a rename within one file system, atomic on POSIX), flushed to
disk, and only then moved over the final name. An exception or a ``KeyboardInterrupt`` while
writing removes the temporary file and leaves whatever was under the final name before (a
previous run's output) untouched.

A command that writes several files (``ssprisk reproduce``) writes them, and a
``manifest.json`` listing them (:func:`write_manifest`), into a :func:`staged_folder`, which
commits them into place as a whole only when all exist: journaled, with interrupts deferred,
so that the folder holds one whole run at any moment (or a journal that the next run rolls
forward). The manifest's presence, with matching checksums (:func:`verify_manifest`), marks a
folder as holding one complete run; :func:`foreign_files` lists the files no manifest of
ours accounts for.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import secrets
import shutil
import sys
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path

from ssprisk.runtime.processes import deferred_signals

__all__ = [
    "atomic_path",
    "write_text",
    "staged_folder",
    "recover",
    "foreign_files",
    "JOURNAL",
    "write_manifest",
    "read_manifest",
    "verify_manifest",
    "file_digest",
    "MANIFEST",
]


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it over ``path`` atomically.

    Parameters
    ----------
    path : path-like
        The final name. Its folder must exist. The temporary name keeps the suffix (writers
        such as ``Figure.savefig`` infer the format from it) and starts with a dot.

    Yields
    ------
    Path
        Where to write. Nothing needs to be closed or renamed by the caller.

    Examples
    --------
    >>> import pandas, tempfile
    >>> out = Path(tempfile.mkdtemp()) / "table.csv"
    >>> with atomic_path(out) as tmp:
    ...     pandas.DataFrame({"J": [1.0]}).to_csv(tmp, index=False)
    >>> out.read_text()
    'J\\n1.0\\n'
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"the writer did not create {tmp} (the temporary file for {path})")
        with open(tmp, "rb+") as fh:  # on disk before the rename, so a crash cannot leave an empty file
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_text(path: Path | str, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`); return the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


MANIFEST = "manifest.json"
_VERSIONED = ("numpy", "scipy", "pandas", "matplotlib", "cvxpy", "dccp", "tqdm")


def file_digest(path: Path | str) -> str:
    """The SHA-256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("ssprisk", *_VERSIONED):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


#: The commit journal of a staged folder (see :func:`staged_folder`).
JOURNAL = ".ssprisk-commit.json"
_STAGE = ".staging-"

#: Called with each file name right after :func:`staged_folder` moves it into place (None: no
#: call). A hook for tests that interrupt a commit in the middle of its moves.
commit_hook: Callable[[str], None] | None = None


@contextlib.contextmanager
def staged_folder(folder: Path | str) -> Iterator[Path]:
    """Yield a hidden staging folder inside ``folder``; on success commit its files into ``folder``.

    A run writes all its outputs, its manifest included, into the staging folder. When the
    block ends without an exception they are *committed*: a journal (:data:`JOURNAL`) naming
    the staged files and the previous run's files to remove is written atomically, then each
    file is moved over its final name with :func:`os.replace` (the manifest last, the old one
    removed first), the previous run's other files are removed, and the staging folder and
    the journal go. ``SIGINT`` and ``SIGTERM`` are deferred across the commit
    (:func:`ssprisk.runtime.processes.deferred_signals`): an interrupt there arrives once the
    folder holds the whole new run.

    **At any moment the folder holds one whole run, or a journal that settles it.** An
    exception or an interrupt before the commit removes the staging folder and leaves every
    file of the previous run untouched. A ``SIGKILL`` before the journal exists leaves an
    orphan staging folder, which the next :func:`recover` (called on entry here) removes: the
    previous run stands. A ``SIGKILL`` after it leaves the journal, and the next
    :func:`recover` rolls the commit forward: the staged files are all there (the journal is
    written only after the block), so the new run is completed.

    Examples
    --------
    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp())
    >>> with staged_folder(out) as stage:
    ...     _ = (stage / "a.txt").write_text("done")
    >>> sorted(p.name for p in out.iterdir())
    ['a.txt']
    """
    folder = Path(folder)
    recover(folder)
    stage = folder / f"{_STAGE}{os.getpid()}-{secrets.token_hex(4)}"
    stage.mkdir(parents=True)
    try:
        yield stage
        _commit(folder, stage)
    finally:
        if _journal(folder) is None:  # a journal left by a failed commit keeps its stage for recover
            shutil.rmtree(stage, ignore_errors=True)


def _journal(folder: Path) -> dict | None:
    try:
        return json.loads((folder / JOURNAL).read_text(encoding="utf-8"))
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def _commit(folder: Path, stage: Path) -> None:
    """Journal the moves of ``stage``'s files into ``folder``, then make them (see staged_folder)."""
    names = sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file())
    old = read_manifest(folder)
    remove = sorted(set(old["files"] if old else ()) - set(names))
    doc = {"stage": stage.name, "files": names, "remove": remove}
    with deferred_signals():
        write_text(folder / JOURNAL, json.dumps(doc, indent=1))
        _roll_forward(folder, doc)


def _roll_forward(folder: Path, doc: dict) -> None:
    """Make the journaled moves that are not yet made, then drop the stage and the journal (idempotent)."""
    stage = folder / doc["stage"]
    files = [n for n in doc["files"] if n != MANIFEST] + [n for n in doc["files"] if n == MANIFEST]
    if (stage / MANIFEST).is_file():  # the new manifest not yet in place: the old one must not outlive the move
        (folder / MANIFEST).unlink(missing_ok=True)
    for name in files:
        src = stage / name
        if src.is_file():
            dst = folder / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
            if commit_hook is not None:
                commit_hook(name)
    for name in doc["remove"]:
        (folder / name).unlink(missing_ok=True)
    shutil.rmtree(stage, ignore_errors=True)
    (folder / JOURNAL).unlink(missing_ok=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def recover(folder: Path | str) -> None:
    """Settle what an earlier run killed in ``folder`` left: roll a journaled commit forward,
    and remove staging folders whose process is gone and leftover temporary journals.

    A staging folder of a process still running (a concurrent run) is left alone.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return
    with deferred_signals():
        doc = _journal(folder)
        if doc is not None:
            _roll_forward(folder, doc)
        for tmp in folder.glob(f".{Path(JOURNAL).stem}.*.tmp.json"):
            tmp.unlink(missing_ok=True)
        for stage in folder.glob(f"{_STAGE}*"):
            pid = stage.name[len(_STAGE) :].partition("-")[0]
            if stage.is_dir() and not (pid.isdigit() and _pid_alive(int(pid))):  # this process's are alive too
                shutil.rmtree(stage, ignore_errors=True)


def foreign_files(folder: Path | str) -> list[str]:
    """The files in ``folder`` (recursively, relative names, sorted) that are not of ssprisk's
    making: neither listed by its manifest nor the manifest, the journal or a staging folder.

    Call :func:`recover` first, so that an interrupted commit is settled."""
    folder = Path(folder)
    doc = read_manifest(folder)
    ours = {MANIFEST, JOURNAL, *(doc["files"] if doc else ())}
    out = []
    for p in folder.rglob("*"):
        rel = p.relative_to(folder)
        if p.is_file() and str(rel) not in ours and not rel.parts[0].startswith(_STAGE):
            out.append(str(rel))
    return sorted(out)


def write_manifest(folder: Path | str, names, *, command=None, seeds=None, timings=None) -> Path:
    """Write ``manifest.json`` into ``folder``, last, listing ``names`` with their SHA-256.

    The manifest marks a run as complete: it records every output file (name, bytes, SHA-256),
    the versions of Python, ssprisk and its dependencies, the seeds, the command line and the
    timings (seconds by step). It is written atomically after all outputs exist, so a folder
    with a manifest whose checksums match (:func:`verify_manifest`) holds one complete run.

    Parameters
    ----------
    folder : path-like
    names : iterable of str
        Output file names relative to ``folder``.
    command : list of str, optional
        The command line (default ``sys.argv``).
    seeds : dict, optional
    timings : dict of str to float, optional

    Returns
    -------
    Path
        The manifest's path.
    """
    folder = Path(folder)
    files = {}
    for name in sorted(set(map(str, names))):
        p = folder / name
        if not p.is_file():
            raise FileNotFoundError(f"manifest: output {name!r} does not exist in {folder}")
        files[name] = {"bytes": p.stat().st_size, "sha256": file_digest(p)}
    doc = {
        "complete": True,
        "command": list(sys.argv if command is None else command),
        "versions": _versions(),
        "seeds": dict(seeds or {}),
        "timings_s": {k: round(float(v), 6) for k, v in (timings or {}).items()},
        "files": files,
    }
    return write_text(folder / MANIFEST, json.dumps(doc, indent=2, sort_keys=True) + "\n")


def read_manifest(folder: Path | str) -> dict | None:
    """The manifest of ``folder`` as a dict, or None if there is none (or it is unreadable)."""
    try:
        return json.loads((Path(folder) / MANIFEST).read_text(encoding="utf-8"))
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def verify_manifest(folder: Path | str) -> list[str]:
    """The files of ``folder``'s manifest that are missing or whose checksum differs.

    Raises
    ------
    FileNotFoundError
        If ``folder`` has no (readable) manifest.
    """
    doc = read_manifest(folder)
    if doc is None:
        raise FileNotFoundError(f"{folder} has no readable {MANIFEST}")
    bad = []
    for name, meta in doc["files"].items():
        p = Path(folder) / name
        if not p.is_file() or file_digest(p) != meta["sha256"]:
            bad.append(name)
    return bad
