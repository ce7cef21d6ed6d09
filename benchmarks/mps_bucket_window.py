"""The list rebuild of one rank's rows against the size of the global bucket grid (issue
"Distributed-memory MPS"; DESIGN.md section 7: measured, never a timed test).

At a fixed load per rank the global grid grows with the rank count. A rank whose resort
and list build pass over the global grid (the counting sort's counter, the slab counter,
the occupancy test) pays for every bucket of the domain at every rebuild; over the window
of its own buckets (:attr:`~mps_core.parallel.domain.Decomposition.window`) it pays for its
own. Case: a jittered lattice block of ``--cells``³ particles (l0 = 1, list radius 2.31 l0:
re = 2.1 l0 with a skin of 0.1) held by one rank (a one-rank decomposition), in domain
boxes that reach ``--factors`` x the block's side along x and y; per box, the median of
``--repeats`` resorts and list builds. On code without the window the script runs the
same calls over the global grid, so two trees compare side by side.

    python benchmarks/mps_bucket_window.py   # -> benchmarks/results/mps_bucket_window.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mps_bucket_window.json"


def measure(cells: int, factor: float, repeats: int) -> dict:
    from mps_core.neighbours import BucketGrid, build_direct
    from mps_core.parallel import Decomposition
    from mps_core.parallel.comm import SerialComm
    from mps_core.particles import Particles

    rng = np.random.default_rng(3)
    axis = np.arange(cells, dtype=float)
    x = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    x += rng.uniform(-0.1, 0.1, x.shape)
    radius = 2.31
    hi = np.array([factor * cells, factor * cells, cells], dtype=float)
    grid = BucketGrid.covering(np.zeros(3), hi, radius)
    p = Particles.from_positions(x)
    p.gid = np.arange(p.size, dtype=np.int64)
    dec = Decomposition(grid, SerialComm(), layers=2)
    dec.rebuild(p, sort=True)
    windowed = hasattr(dec, "window")

    def build():
        if windowed:
            return build_direct(p.x, dec.window, radius, dec.window_bucket, dec.counter,
                                trim=dec.outside == 0)
        return build_direct(p.x, grid, radius, dec.bucket, dec.counter,
                            trim=dec.outside == 0)

    build()
    resort, lists = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        dec.resort(p)
        t1 = time.perf_counter()
        nl = build()
        t2 = time.perf_counter()
        resort.append(t1 - t0)
        lists.append(t2 - t1)
    return {"factor": factor, "particles": int(p.size), "grid_buckets": grid.count,
            "window_buckets": dec.window.count if windowed else grid.count,
            "entries": int(nl.pairs), "resort_ms": float(np.median(resort) * 1e3),
            "list_ms": float(np.median(lists) * 1e3), "windowed": windowed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=34, help="lattice block side (34: 39,304)")
    ap.add_argument("--factors", type=float, nargs="+", default=[1.0, 4.0, 16.0, 48.0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    rows = [measure(args.cells, f, args.repeats) for f in args.factors]
    result = {"benchmark": "mps_bucket_window",
              "started": datetime.now(UTC).isoformat(timespec="seconds"),
              "command": " ".join(["python", "benchmarks/mps_bucket_window.py",
                                   *(argv if argv is not None else sys.argv[1:])]),
              "machine": {"node": platform.node(), "cpus": os.cpu_count(),
                          "python": platform.python_version()},
              "threads": int(os.environ["NUMBA_NUM_THREADS"]), "rows": rows}
    from swe_stage.atomic import write_json_atomic

    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, result)
    for r in rows:
        print(f"box x{r['factor']:g}: grid {r['grid_buckets']:,} buckets, window "
              f"{r['window_buckets']:,}; resort {r['resort_ms']:.2f} ms, list "
              f"{r['list_ms']:.2f} ms", file=sys.stderr)
    print(f"mps_bucket_window: -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
