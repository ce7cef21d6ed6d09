"""Atomic file output: a reader sees either the old file, the complete new file, or nothing.

Every artefact the pipeline hands from one stage to the next (handoff netCDF files, JSON
summaries) is written through :func:`atomic_output`: the writer fills a temporary file in the
destination directory and, only once the writer has finished without raising, the temporary
is renamed onto the destination with :func:`os.replace` (atomic on POSIX when both names are on
the same file system, which is why the temporary lives in the same directory). A crash or an
exception part way through leaves no half-written file under the final name, so Snakemake (or
the next stage) never mistakes a truncated file for a finished one.

Standard library only (and :mod:`tsunami_io.signals`); importable by both ``swe_stage``
and ``mps_core``.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tsunami_io.signals import deferred_signals

__all__ = ["atomic_output", "temporary_name", "write_json_atomic"]


def temporary_name(path: str | os.PathLike[str]) -> Path:
    """Return a fresh temporary path next to ``path``: ``.{name}.tmp-{pid}-{random}``."""
    target = Path(path)
    return target.with_name(f".{target.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")


def _fsync_path(path: Path, *, directory: bool = False) -> None:
    """Flush ``path`` (a file, or a directory entry table) to disk; best effort."""
    flags = os.O_RDONLY
    if directory:
        flags |= getattr(os, "O_DIRECTORY", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path in the directory of ``path``; publish it on success.

    The caller writes the complete file to the yielded path (and closes it). On normal exit
    of the ``with`` block the temporary is flushed (``fsync=True``) and renamed onto ``path``
    with :func:`os.replace`, replacing any previous file. If the block raises, the temporary
    is removed, ``path`` is left untouched, and the exception propagates. Parent directories
    of ``path`` are created as needed.

    SIGINT and SIGTERM are held while the block runs and delivered once the file is
    published or removed (:func:`tsunami_io.signals.deferred_signals`): a signal never
    interrupts a netCDF or HDF5 writer, and never leaves the temporary behind.
    """
    with deferred_signals():
        with _publish(Path(path), fsync) as tmp:
            yield tmp


@contextlib.contextmanager
def _publish(target: Path, fsync: bool) -> Iterator[Path]:
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(target)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(
                f"atomic_output({target}): the writer did not create the temporary file {tmp}"
            )
        if fsync:
            _fsync_path(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_path(target.parent, directory=True)


def write_json_atomic(
    path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2, sort_keys: bool = False
) -> Path:
    """Serialise ``obj`` as JSON (UTF-8, trailing newline) to ``path`` atomically.

    The object is serialised before anything touches the disk, so an object that JSON cannot
    encode raises ``TypeError`` (or ``ValueError`` for NaN/inf, which strict JSON has no
    spelling for) and leaves no file behind. Returns ``path`` as a ``Path``.
    """
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"
    target = Path(path)
    with atomic_output(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return target
