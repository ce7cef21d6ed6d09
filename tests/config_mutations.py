"""Random mutations of a valid config, for the property tests of each CLI's config checks
(tests/swe/test_swe_config_properties.py, tests/mps/test_mps_config_properties.py).

A mutation picks one entry of the document and replaces a number by NaN, an infinity, a
negative, zero, a huge value, a string or a list; drops a key; misspells a key; or breaks a
file path. The checks must answer exit 0 or exit 2 with one line naming a key, never a
traceback, and write nothing.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import pytest
from hypothesis import HealthCheck
from hypothesis import strategies as st

from tsunami_io.inputs import MEMORY_ENV

#: hypothesis settings of every config property test (reproducible, no example database)
COMMON = dict(deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture,
                                     HealthCheck.too_slow])


@pytest.fixture
def cli_guard(monkeypatch):
    """A 2 GB memory budget, so that mutated sizes are refused before they allocate (the
    machine is shared), and the numba thread count restored after the CLI set its own."""
    import numba

    monkeypatch.setenv(MEMORY_ENV, "2")
    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)

#: what a number may become
NUMBER_VALUES = (math.nan, math.inf, -math.inf, -1.0, -1, 0, 0.0, 1.0e-300, 1.0e300, 10**12,
                 "text", "1e-6", [1.0, 2.0], [], None, True, {"a": 1})
#: what a string may become
STRING_VALUES = ("", "nowhere/missing.nc", "/nonexistent/file.nc", "../up", 1.0, math.nan,
                 None, ["x"])


def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Paths (tuples of keys and indices) of every entry in ``doc``, containers included."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append((*prefix, k))
            out.extend(paths(v, (*prefix, k)))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append((*prefix, i))
            out.extend(paths(v, (*prefix, i)))
    return out


def _parent(doc: Any, path: tuple) -> Any:
    for p in path[:-1]:
        doc = doc[p]
    return doc


def apply(doc: dict, path: tuple, op: str, value: Any) -> dict:
    """``doc`` (copied) with ``op`` applied at ``path``: ``set`` (to ``value``), ``drop`` or
    ``misspell`` (the key gets a trailing ``x``; list entries are dropped instead)."""
    doc = copy.deepcopy(doc)
    parent, last = _parent(doc, path), path[-1]
    if op == "set":
        parent[last] = value
    elif isinstance(parent, list):
        del parent[last]
    elif op == "drop":
        del parent[last]
    else:
        parent[f"{last}x"] = parent.pop(last)
    return doc


@st.composite
def mutation(draw, doc: dict) -> tuple[tuple, str, Any]:
    """One (path, op, value) for ``doc``."""
    path = draw(st.sampled_from(paths(doc)))
    current = _parent(doc, path)[path[-1]]
    if isinstance(current, bool):
        options = ["drop", "misspell", "set"]
        values = st.sampled_from(("yes", 2, None))
    elif isinstance(current, int | float):
        options = ["set"] * 4 + ["drop", "misspell"]
        values = st.one_of(st.sampled_from(NUMBER_VALUES),
                           st.floats(allow_nan=True, allow_infinity=True),
                           st.integers(-10**15, 10**15))
    elif isinstance(current, str):
        options = ["set"] * 2 + ["drop", "misspell"]
        values = st.one_of(st.sampled_from(STRING_VALUES), st.text(max_size=8))
    else:
        options = ["drop", "misspell", "set"]
        values = st.sampled_from(({}, [], None, 1.0, "x"))
    op = draw(st.sampled_from(options))
    return path, op, draw(values) if op == "set" else None


@st.composite
def mutated(draw, doc: dict, most: int = 3) -> tuple[dict, list]:
    """``doc`` with one to ``most`` mutations; returns (document, the mutations)."""
    done = []
    for _ in range(draw(st.integers(1, most))):
        if not isinstance(doc, dict) or not paths(doc):
            break
        m = draw(mutation(doc))
        doc = apply(doc, *m)
        done.append(m)
    return doc, done
