"""SIGINT and SIGTERM: a clean end at any moment, never inside a file writer.

:func:`handle_signals` (the CLIs' entry points) turns both signals into :class:`Interrupted`,
which unwinds the run like Ctrl-C does; the CLI exits with ``128 + signum`` (130, 143).
:func:`deferred_signals` (around every file write, see :func:`tsunami_io.atomic.
atomic_output`) holds a signal that arrives while a writer runs and delivers it when the
writer has finished: the netCDF and HDF5 libraries are never interrupted while they hold a
lock (xarray's cleanup after an interrupted ``to_netcdf`` waits forever on the lock the
interrupted call holds), and the temporary file is either renamed complete or removed.

Signal handlers belong to the main thread; in another thread both context managers do
nothing. Standard library only.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["SIGNALS", "Interrupted", "deferred_signals", "exit_code", "handle_signals"]

#: the signals that end a run cleanly
SIGNALS = (signal.SIGINT, signal.SIGTERM)

_depth = 0
_pending: list[int] = []


class Interrupted(KeyboardInterrupt):
    """The run was ended by a signal (``signum``); code that handles Ctrl-C handles it."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum


def exit_code(exc: BaseException) -> int:
    """Exit status of a run ended by ``exc``: 128 + the signal number (SIGINT: 130)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def _raise(signum: int, _frame) -> None:
    raise Interrupted(signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (previous handlers
    restored on exit)."""
    if not _main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _hold(signum: int, _frame) -> None:
    _pending.append(signum)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT and SIGTERM inside the block and deliver the first one held to the
    previous handler when the block ends (nested blocks deliver at the outermost end)."""
    global _depth
    if not _main_thread():
        yield
        return
    if _depth == 0:
        _pending.clear()
        old = {s: signal.signal(s, _hold) for s in SIGNALS}
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0:
            for s, h in old.items():
                signal.signal(s, h)
            if _pending:
                signum = _pending[0]
                _pending.clear()
                signal.raise_signal(signum)
