"""Atomic output files: a file appears under its final name complete, or not at all.

Every writer of the package (the CLI's tables, :func:`ssprisk.paper.figures.save`) goes through
:func:`atomic_path`: the content is written to a hidden temporary file in the *same* folder (so
the final :func:`os.replace` is a rename within one file system, atomic on POSIX), flushed to
disk, and only then moved over the final name. An exception or a ``KeyboardInterrupt`` while
writing removes the temporary file and leaves whatever was under the final name before (a
previous run's output) untouched.

A command that writes several files (``ssprisk reproduce``) writes them into a
:func:`staged_folder` and moves them into place only when all exist, then writes a
``manifest.json`` (:func:`write_manifest`) last: its presence, with matching checksums
(:func:`verify_manifest`), is what marks a folder as holding one complete run.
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
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path

__all__ = [
    "atomic_path",
    "write_text",
    "staged_folder",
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


@contextlib.contextmanager
def staged_folder(folder: Path | str) -> Iterator[Path]:
    """Yield a hidden staging folder inside ``folder``; on success move its files into ``folder``.

    A run writes all its outputs into the staging folder; only when the block ends without an
    exception is each file moved over its final name with :func:`os.replace` (milliseconds for
    all of them), and the staging folder is removed. An exception or an interrupt while
    computing removes the staging folder and leaves every file of a previous run untouched.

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
    stage = folder / f".staging-{secrets.token_hex(4)}"
    stage.mkdir(parents=True)
    try:
        yield stage
        for src in sorted(stage.rglob("*")):
            if src.is_file():
                dst = folder / src.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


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
