"""Results do not depend on how the kernels were compiled (``mps_core/jit.py``): a run whose
kernels numba compiles in the process, a run that loads them from the cache the first one
wrote, on another thread count, and a restart from the first run's checkpoint give the same
bits. Each run is a process of its own on a fresh ``NUMBA_CACHE_DIR``; numba's per-kernel
cache counters prove which run compiled and which loaded."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

from mps_core.io import read_index, read_snapshot

ROOT = Path(__file__).resolve().parents[2]

#: 2D dam break, 200 fluid particles, 400 E-MPS steps; a checkpoint at step ~200
CASE = {
    "name": "cache_dam",
    "case": {"type": "dam_break", "dim": 2, "l0": 0.01, "a": 0.1, "tank_length": 0.3},
    "mps": {"threads": 0},
    "run": {"end_time": 0.04, "output_interval": 0.02, "checkpoint_interval": 0.02,
            "progress": False},
    "output": {"float32": False},
    "probes": {"pressure": [{"name": "left_wall", "position": [0.0, 0.01]}],
               "water_level": [{"name": "column", "position": 0.05}]},
}

KERNELS = {"mps_core.operators": ["_number_density", "_pressure_gradient", "_laplacian"],
           "mps_core.neighbours": ["_scan_direct"]}

SCRIPT = r"""
import importlib, json, sys
import numba
numba.set_num_threads(int(sys.argv[1]))
from mps_core.cli import main
rc = main(sys.argv[3:])
stats = {}
for mod, names in json.loads(sys.argv[2]).items():
    m = importlib.import_module(mod)
    for n in names:
        st = getattr(m, n).stats
        stats[f"{mod}.{n}"] = [sum(st.cache_hits.values()), sum(st.cache_misses.values())]
print("STATS " + json.dumps(stats))
sys.exit(rc)
"""


def _run(cache: Path, threads: int, *args) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), NUMBA_DISABLE_JIT="0",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(threads), json.dumps(KERNELS),
                           *map(str, args)],
                          env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    line = [x for x in proc.stdout.splitlines() if x.startswith("STATS ")][-1]
    return json.loads(line[len("STATS "):])


def _final(out: Path) -> dict:
    last = read_index(out / "particles.xdmf")[-1]
    return read_snapshot(out / last.file)


def test_compiled_cached_and_restarted_runs_agree_to_the_bit(tmp_path):
    cfg = tmp_path / "case.yaml"
    cfg.write_text(yaml.safe_dump(CASE))
    cache = tmp_path / "numba_cache"
    fresh = _run(cache, 2, "case", cfg, "--out", tmp_path / "fresh")
    warm = _run(cache, 1, "case", cfg, "--out", tmp_path / "warm")
    ckpt = sorted((tmp_path / "fresh" / "checkpoints").glob("checkpoint_*.h5"))[0]
    restarted = _run(cache, 2, "case", cfg, "--out", tmp_path / "restarted", "--restart", ckpt)
    for name, (hits, misses) in fresh.items():
        assert misses >= 1 and hits == 0, (name, hits, misses)  # compiled in the process
    for stats in (warm, restarted):
        for name, (hits, misses) in stats.items():
            assert hits >= 1 and misses == 0, (name, hits, misses)  # loaded from the cache
    a = _final(tmp_path / "fresh")
    assert a["attrs"]["step"] > 300
    for other in ("warm", "restarted"):
        b = _final(tmp_path / other)
        assert a["attrs"]["step"] == b["attrs"]["step"] and a["attrs"]["time"] == b["attrs"][
            "time"]
        for field in ("position", "velocity", "pressure", "number_density", "gid"):
            assert np.array_equal(a[field], b[field]), (other, field)
        with xr.open_dataset(tmp_path / "fresh" / "probes.nc") as pa, \
                xr.open_dataset(tmp_path / other / "probes.nc") as pb:
            for var in ("pressure", "eta"):
                assert np.array_equal(pa[var].values, pb[var].values, equal_nan=True), var
