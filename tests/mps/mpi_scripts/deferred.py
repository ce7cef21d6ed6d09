"""The 2-layer halo between decompositions (Decomposition.resort): after every particle
has moved by up to the margin, the ghosts of the last decomposition still complete every
owned particle's neighbourhood, and the resorted local rows (by bucket, x slab, gid) give
each owned particle its serial 'direct' neighbour sequence, trimmed scan and all; moves of
twice the margin break the first claim (the margin is not loose)."""

from __future__ import annotations

import numpy as np
from _common import all_true, fill, report, run_main, world
from halo import neighbours_complete

from mps_core.neighbours import BucketGrid, bucket_order, bucket_window, build_direct, grid_keys
from mps_core.parallel import Decomposition, buckets_of
from mps_core.particles import Particles


def moves(n: int, dim: int, length: float) -> np.ndarray:
    """A displacement of the given length in a random direction per gid (seeded)."""
    d = np.random.default_rng(11).normal(size=(n, dim))
    return length * d / np.linalg.norm(d, axis=1)[:, None]


def serial_lists(x, grid):
    """gid sequence of each particle's neighbours in a serial 'direct' run: particles sorted
    by :func:`bucket_order` (bucket, x slab, gid), the trimmed scan."""
    q = fill(x, np.arange(x.shape[0]))
    bucket = buckets_of(q.x, grid)
    order, counter = bucket_order(q.x, bucket, grid, q.gid)
    q.permute(order)
    nl = build_direct(q.x, grid, grid.side, bucket[order], counter, trim=True)
    return {int(q.gid[i]): q.gid[nl.index[nl.start[i]:nl.start[i + 1]]].tolist()
            for i in range(q.size)}


def run_case(comm, rank, size, dim, scale):
    rng = np.random.default_rng(1)
    hi = np.array([1.2, 0.7, 0.5][:dim])
    n = 4000
    x = rng.uniform(0.0, 1.0, (n, dim)) * hi
    radius = 0.1
    grid = BucketGrid.covering(np.zeros(dim) - 0.2, hi + 0.2, radius)
    p = Particles.from_positions(x[rank::size].copy())
    p.gid = np.arange(n)[rank::size].astype(np.int64)
    dec = Decomposition(grid, comm, method="rcb", layers=2)
    dec.rebuild(p, sort=True)
    margin = dec.margin(radius)
    step = moves(n, dim, scale * margin)
    moved = x + step
    p.x[:] = moved[p.gid]  # owners move theirs, the ghosts' refresh gives the same
    dec.resort(p)
    own = dec.owned
    out = {"margin": margin,
           "complete": all_true(comm, neighbours_complete_rows(p, own, moved, radius))}
    if scale < 1.0:
        serial = serial_lists(moved, grid)
        # the list over the window of this rank's buckets, as the driver builds it
        nl = build_direct(p.x, dec.window, radius, dec.window_bucket, dec.counter,
                          trim=dec.outside == 0)
        window, bucket, ids, _ = bucket_window(grid, p.x)
        out["window"] = all_true(comm, bool(
            np.array_equal(bucket, dec.bucket) and np.array_equal(ids, dec.window_bucket)
            and dec.counter.size == window.count + 1
            and np.array_equal(window.offset, dec.window.offset)
            and (size == 1 or window.count < grid.count)))
        same = all(p.gid[nl.index[nl.start[i]:nl.start[i + 1]]].tolist() ==
                   serial[int(p.gid[i])] for i in np.flatnonzero(own))
        slab = np.empty(p.size, dtype=np.int32)
        grid_keys(p.x, grid, slab)
        out["sorted"] = all_true(comm, bool(
            np.array_equal(np.lexsort((p.gid, slab, dec.bucket)), np.arange(p.size))
            and np.array_equal(dec.bucket, buckets_of(p.x, grid))))
        out["serial_order"] = all_true(comm, same)
    return out


def neighbours_complete_rows(p, own, x_global, radius):
    order = np.argsort(~own, kind="stable")  # owned rows first, as neighbours_complete reads
    q = Particles(**{f: getattr(p, f)[order] for f in ("x", "v", "p", "n", "kind", "body",
                                                        "gid")})
    return neighbours_complete(q, int(own.sum()), x_global, radius * (1.0 - 1e-9))


def main():
    comm, rank, size = world()
    result = {}
    for dim in (3, 2):
        for scale in (0.999, 2.0):
            result[f"{dim}d_{scale}"] = run_case(comm, rank, size, dim, scale)
    report(comm, result)


if __name__ == "__main__":
    run_main(main)
