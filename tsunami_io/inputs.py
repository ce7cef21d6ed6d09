"""Input checks every stage makes before any work: numbers in a config are finite, the YAML
is read with a one-line error, the arrays fit the machine's memory, and the output directory
can be written.

YAML spells NaN and infinity ``.nan`` and ``.inf``; to JSON schema they are numbers, so every
``minimum``/``maximum`` lets them through (``nan < 0`` and ``nan > 0`` are both false). The
stages therefore walk the loaded document with :func:`nonfinite_entries` before the schema.

Standard library only.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["MEMORY_ENV", "InputError", "first_nonfinite", "memory_budget", "memory_refusal",
           "nonfinite_entries", "prepare_output_dir", "read_yaml_mapping", "remove_if_empty",
           "yaml_error_line"]


class InputError(ValueError):
    """A refused input; ``key`` names the config key, option or file."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


def _join(prefix: str, part: str | int) -> str:
    if isinstance(part, int):
        return f"{prefix}[{part}]"
    return f"{prefix}.{part}" if prefix else str(part)


def nonfinite_entries(doc: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    """``(key, value)`` of every NaN or infinite float in ``doc`` (mappings and lists,
    depth first, keys in their order); ``key`` is dotted from ``prefix``."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from nonfinite_entries(v, _join(prefix, str(k)))
    elif isinstance(doc, list | tuple):
        for k, v in enumerate(doc):
            yield from nonfinite_entries(v, _join(prefix, k))
    elif isinstance(doc, float) and not math.isfinite(doc):
        yield prefix, doc


def first_nonfinite(doc: Any, prefix: str = "") -> tuple[str, str] | None:
    """``(key, message)`` of the first non-finite number in ``doc``, or None."""
    for key, value in nonfinite_entries(doc, prefix):
        return key or prefix or "config", f"must be a finite number, got {value}"
    return None


def yaml_error_line(exc: Exception) -> str:
    """A YAML parse error on one line: what went wrong and where (line, column)."""
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None)
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    if problem is None:
        return " ".join(str(exc).split())
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{' '.join(str(problem).split())}{where}"


def prepare_output_dir(path: str | os.PathLike[str], key: str = "--out") -> list[Path]:
    """Create the output directory ``path`` (and its parents) or check that it is a
    writable directory; raises InputError naming ``key`` (a file in the way, no permission,
    a file system that refuses) and leaves nothing behind. Returns the directories it
    created, outermost first (for :func:`remove_if_empty` after an interrupted run)."""
    target = Path(path)
    missing: list[Path] = []
    probe = target
    while not probe.exists():
        if probe.is_symlink():
            raise InputError(key, f"{probe} is a broken symbolic link")
        missing.append(probe)
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        what = "the output directory" if probe == target else f"a parent of {target}"
        raise InputError(key, f"{probe} is a file, not a directory ({what})")
    created: list[Path] = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        tmp = target / f".write-test-{os.getpid()}"
        with open(tmp, "wb") as fh:
            fh.write(b"x")
        tmp.unlink()
    except OSError as exc:
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
        reason = exc.strerror or str(exc)
        raise InputError(key, f"cannot write into {target}: {reason}") from None
    return created


def remove_if_empty(created: list[Path]) -> None:
    """Remove the directories of :func:`prepare_output_dir` that are still empty, innermost
    first (a run interrupted before its first output leaves no empty tree behind)."""
    for d in reversed(created):
        try:
            d.rmdir()
        except OSError:
            return


#: environment variable that caps the memory a run may plan for (GB); default: the
#: machine's physical memory
MEMORY_ENV = "TSUNAMI_MAX_MEMORY_GB"


def memory_budget() -> float:
    """Bytes a run may plan to use: ``$TSUNAMI_MAX_MEMORY_GB`` or the physical memory."""
    value = os.environ.get(MEMORY_ENV)
    if value:
        return float(value) * 1e9
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def memory_refusal(count: float, bytes_each: float, what: str) -> str | None:
    """Why ``count`` items of ``bytes_each`` bytes do not fit :func:`memory_budget`, or None:
    a typo in a grid size or a spacing is refused before the arrays are allocated."""
    need, budget = count * bytes_each, memory_budget()
    if need <= budget:
        return None
    return (f"about {count:.3g} {what} need about {need / 1e9:.3g} GB, more than the "
            f"{budget / 1e9:.3g} GB of this machine (${MEMORY_ENV} sets the limit)")


def read_yaml_mapping(path: str | os.PathLike[str]) -> dict:
    """The YAML mapping in the file ``path``; InputError naming the file when it is missing,
    unreadable, not YAML (one line, with its line and column) or not a mapping."""
    import yaml

    target = Path(path)
    if not target.is_file():
        raise InputError(str(target), "config file does not exist")
    try:
        with open(target, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise InputError(str(target), f"not valid YAML: {yaml_error_line(exc)}") from None
    except (UnicodeDecodeError, OSError) as exc:
        raise InputError(str(target), f"cannot read the config: {exc}") from None
    if not isinstance(doc, dict):
        raise InputError(str(target), "the config must be a mapping")
    return doc
