"""Does the memory order of the bucket rows change the cost of a pair pass (issue: the MPS
engine; DESIGN.md section 7)?

The buckets are numbered x fastest, then y, then z, and the particles sorted by bucket, so
a particle's neighbours one bucket plane below were last touched a whole plane of
particles earlier. If that cost cache misses, the pass would get dearer per list entry as
the domain grows, and numbering the (y, z) rows in tiles (each x row kept whole, as the
scans' runs need) would make it cheaper. This benchmark measures both on a jittered
lattice (0.2 l0) of nx x ny x nz particles, re = 2.1 l0, a list at 1.1 re: the same list
in the bucket order and permuted to tiles of ``--tile`` x ``--tile`` rows; the Laplacian
of a 3-vector (the viscosity pass) and the number density, alternated ``--repeats`` times
in one process, one thread; medians in ns per particle and per list entry.

    python benchmarks/mps_bucket_order.py --sizes 120x40x30,320x80x51 --tile 4 \\
        --out benchmarks/results/mps_bucket_order.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RE = 2.1  # re / l0
LIST = 1.1  # list radius / re


def tiled_order(x: np.ndarray, side: float, tile: int) -> np.ndarray:
    """Particle order with the (y, z) bucket rows in tiles of tile x tile rows (rows y then
    z inside a tile, tiles y then z), each row's particles in their present order."""
    b = np.floor((x - x.min(0)) / side).astype(np.int64)
    inner = b[:, 1] % tile + tile * (b[:, 2] % tile)
    return np.lexsort((np.arange(x.shape[0]), b[:, 0], inner, b[:, 1] // tile,
                       b[:, 2] // tile))


def permute_list(start: np.ndarray, index: np.ndarray, order: np.ndarray):
    """The CSR list of the particles taken in ``order`` (row k = old row order[k])."""
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    counts = np.diff(start)[order]
    new_start = np.zeros(order.size + 1, dtype=np.int64)
    new_start[1:] = np.cumsum(counts)
    src = np.arange(new_start[-1]) + np.repeat(start[order] - new_start[:-1], counts)
    return new_start.astype(start.dtype), inv[index[src]].astype(index.dtype)


def measure(size: tuple[int, int, int], tile: int, repeats: int) -> dict:
    from mps_core.neighbours import NeighbourSearch
    from mps_core.operators import laplacian, number_density, reference_values
    from mps_core.particles import Particles

    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in size], indexing="ij"),
                    -1).reshape(-1, 3).astype(float)
    p = Particles.from_positions(grid + 0.2 * rng.uniform(-1.0, 1.0, grid.shape))
    side = RE * LIST
    nl = NeighbourSearch(p.x.min(0) - 1.0, p.x.max(0) + 1.0, side, "direct").update(p)
    n = p.size
    order = tiled_order(p.x, side, tile)
    v = rng.normal(size=(n, 3))
    layouts = {"bucket": (p.x, v, nl.start, nl.index),
               "tiled": (np.ascontiguousarray(p.x[order]), np.ascontiguousarray(v[order]),
                         *permute_list(nl.start, nl.index, order))}
    n0, lam0 = reference_values(1.0, RE, 3)
    active = np.ones(n, dtype=np.bool_)
    out = np.zeros((n, 3))
    nd = np.zeros(n)
    results = {}
    for name, (x, f, start, index) in layouts.items():  # compile and check
        laplacian(x, f, start, index, RE, n0, lam0, active, out)
        results[name] = out.copy()
    assert np.array_equal(results["tiled"], results["bucket"][order])  # the same sums
    times = {name: {"laplacian": [], "number_density": []} for name in layouts}
    for _ in range(repeats):
        for name, (x, f, start, index) in layouts.items():
            t0 = time.perf_counter()
            laplacian(x, f, start, index, RE, n0, lam0, active, out)
            t1 = time.perf_counter()
            number_density(x, start, index, RE, nd)
            t2 = time.perf_counter()
            times[name]["laplacian"].append(t1 - t0)
            times[name]["number_density"].append(t2 - t1)
    entries = nl.index.size / n
    row = {"particles": n, "shape": list(size), "list_entries_per_particle": entries}
    for name, t in times.items():
        for phase, vals in t.items():
            ns = float(np.median(vals)) / n * 1e9
            row[f"{name}_{phase}_ns_per_particle"] = ns
            row[f"{name}_{phase}_ns_per_entry"] = ns / entries
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="120x40x30,80x80x51,320x80x51",
                   help="comma-separated nx x ny x nz lattices")
    p.add_argument("--tile", type=int, default=4, help="rows per tile side")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=Path,
                   default=ROOT / "benchmarks" / "results" / "mps_bucket_order.json")
    args = p.parse_args()
    import numba

    numba.set_num_threads(1)
    started = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    rows = []
    for text in args.sizes.split(","):
        size = tuple(int(k) for k in text.split("x"))
        rows.append(measure(size, args.tile, args.repeats))
        r = rows[-1]
        print(f"{r['particles']:>9,} particles: laplacian {r['bucket_laplacian_ns_per_entry']:.2f}"
              f" ns/entry in bucket order, {r['tiled_laplacian_ns_per_entry']:.2f} tiled; "
              f"number density {r['bucket_number_density_ns_per_entry']:.2f}, "
              f"{r['tiled_number_density_ns_per_entry']:.2f}", flush=True)
    out = {"tile": args.tile, "repeats": args.repeats, "threads": 1, "re_over_l0": RE,
           "list_radius_over_re": LIST, "rows": rows, "started": started,
           "machine": {"node": platform.node(), "cpus": os.cpu_count(),
                       "python": platform.python_version()},
           "load_average_1min_after": os.getloadavg()[0],
           "command": "python benchmarks/mps_bucket_order.py " + " ".join(sys.argv[1:])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(args.out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
