"""Interrupting a stage CLI at a chosen moment, shared by the signal tests of both CLIs
(tests/swe/test_swe_cli_reliability.py, tests/mps/test_mps_cli_reliability.py): the run
must end within seconds with exit 128 + the signal's number and a one-line message."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable


def interrupt(proc: subprocess.Popen, signum: int, when: str, started: Callable[[], bool],
              settle: float) -> tuple[int, str, float]:
    """Send ``signum`` to ``proc`` at ``start`` (0.5 s in), in the ``middle`` (``settle``
    s after ``started()`` holds) or during the ``writes`` (when the process prints
    WRITING); returns (exit status, stderr, seconds from the signal to the exit)."""
    try:
        if when == "start":
            time.sleep(0.5)
        elif when == "middle":
            t0 = time.monotonic()
            while not started():
                assert time.monotonic() - t0 < 120 and proc.poll() is None, "never started"
                time.sleep(0.05)
            time.sleep(settle)
        else:
            assert proc.stdout.readline().strip() == "WRITING"
        sent = time.monotonic()
        proc.send_signal(signum)
        rc = proc.wait(timeout=30)
        took = time.monotonic() - sent
    finally:
        proc.kill()
        proc.wait()
    return rc, proc.stderr.read(), took


def check_interrupted(rc: int, err: str, took: float, signum: int, when: str) -> None:
    """Exit 128 + signum with one 'interrupted by' line and no traceback, within 10 s (at
    the start, perhaps before main() installed its handlers: killed by the signal)."""
    if when == "start":
        assert rc in (128 + signum, -signum), (rc, err)
    else:
        assert rc == 128 + signum, (rc, err)
        assert "Traceback" not in err and f"interrupted by {signal.Signals(signum).name}" in err
    assert took < 10.0, took
