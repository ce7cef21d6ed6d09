"""``run.json``: the summary every stage writes last, so that a results directory holding
one is a complete, finished run (``docs/outputs.md``, ``docs/mps_outputs.md``).

Strict JSON: numpy scalars and arrays become Python values, paths strings, and non-finite
floats ``null``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tsunami_io.atomic import write_json_atomic


def to_jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into Python values, paths into str and
    non-finite floats into None (strict JSON has no NaN)."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def write_run_json(path: str | os.PathLike[str], summary: Mapping[str, Any]) -> Path:
    """Write ``summary`` as strict JSON, atomically (write it last: its presence marks a
    finished run)."""
    return write_json_atomic(path, to_jsonable(summary))
