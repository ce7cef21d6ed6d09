"""Cost model of the distributed E-MPS step for the seed's weak-scaling series (DESIGN.md
section 7), from costs measured on this machine.

The seed (FX10, one MPI rank per 16-core node, 4,194,304 particles per node, re = 2.0 l0)
ran 50,331,648 particles on 12 nodes in 0.138 s per step and 20,132,659,200 on 4,800 nodes
in 0.146 s (weak-scaling efficiency 0.945). This script predicts what our code would take
on the same series, term by term, per step and per rank of n particles, P ranks:

    compute        t_c n / (c e)                      t_c: kernel s per particle-step on
                                                      one core (measured); c cores per rank,
                                                      e their thread efficiency (measured
                                                      at 2 threads, assumed for c)
    decomposition  t_d n / k + t_r n                  t_d: one decomposition (migration,
                                                      halo tables, ghost exchange, sort),
                                                      every k steps; t_r: the resort of the
                                                      rank's rows at every list rebuild
                                                      (numpy and numba on one core per rank;
                                                      measured); k: steps between
                                                      decompositions (the halo's margin over
                                                      the fastest particle's step)
    halo           sum over the step's exchanges of   g ghosts of a cube of n particles with
                   m a + b_e f_e g (1/B + 1/B_p)      a halo w = L x list radius thick (L
                                                      bucket layers): g = (n^(1/3) + 2 w)^3
                                                      - n; m = 26 neighbour ranks (3D,
                                                      interior); b_e bytes per ghost of
                                                      exchange e, f_e the share of the
                                                      ghosts it sends (x, v: the moving
                                                      ones); a, B: latency and bandwidth of
                                                      the network; B_p: our pack/copy/unpack
                                                      rate (measured between 2 ranks here);
                                                      the decomposition's full exchange
                                                      every k steps
    collectives    k (2 a log2 P) + P r / B           k small Allreduces per step (dt,
                                                      displacement, loads); the checks'
                                                      allgather of P records of r bytes
    bucket grid    t_g (n + g) / q                    the per-bucket passes at every list
                                                      rebuild over the window of the rank's
                                                      buckets (the sort's counter, the slab
                                                      counter, the wall scan's: (n + g) / q
                                                      buckets, Decomposition.window); q
                                                      particles per bucket (measured t_g).
                                                      With an owner array a
                                                      decomposition added N / q buckets
                                                      every k steps
    partition      (t_t(P) + h(P)) / k                the RCB cut tree from the rank's n / q
                                                      occupied buckets: t_t its
                                                      local work at P ranks (measured on one
                                                      core), h its Allreduces: 5 per level
                                                      of log2 P levels, the deepest of the
                                                      nodes' extents, 2 weights x 3 axes x 8
                                                      B per bucket length (modelled); once
                                                      per k steps (a repartition at every
                                                      decomposition: the worst case)

Three scenarios: "owner array" (a 2-layer halo, decompositions every k steps, a resort at
every list rebuild over the window of the rank's buckets, and a global owner array with
the decomposition's passes over the whole grid: the design before the RCB cut tree), "as
built" (the RCB partition as a cut tree, no pass over the global grid, the tree's build
instead), and "threaded decomposition": the change the model still shows is needed at the
seed's sizes (the decomposition's and resort's passes run on one core of the rank, divided
by c e once threaded).

Measured inputs, two runs of ``benchmarks/mps_scaling.py`` (E-MPS, lists every step, 1 and
2 ranks): t_c, t_r and the packing rate from the 2-rank run of ``--scaling`` (default
``benchmarks/results/mps_cost_model_input_two_layers.json``, the driver's 2-layer halo; its
20 timed steps hold no decomposition, so its decomposition phase is the resorts); t_d from
the same run of ``--decomposition-series`` (default
``benchmarks/results/mps_cost_model_input_one_layer.json``: the same case with one halo
layer, a decomposition at every step), scaled for the second layer's doubled ghost
exchange. t_g (a pass over the buckets) and t_t (the cut tree's build) are measured by this
script when it runs.

Assumptions (stated, not measured): one rank per node as the seed; the network's a and B
(defaults: 2 us and 5 GB/s, the order of FX10's Tofu links; pass your cluster's); every
rank an interior cube (26 neighbours, the worst case); e = 0.9 on 16 cores (0.93 measured
at 2 threads here); the list rebuilt every step ('step', as the seed's tables); q = 10
particles per bucket (a domain mostly of water); k = 43 steps between decompositions (the
margin, half the list radius, 1.155 l0, over the 0.027 l0 per step of the fastest particle
of the developed 3D dam break: 0.105 l0 per 3.88 steps, measured); a share 0.62 of the
ghosts moving (measured in the 65 k dam break: 0.60-0.65).

How to run it (a minute; it reads the two input files)::

    python benchmarks/mps_cost_model.py --out benchmarks/results/mps_cost_model.json

What it writes: one JSON file (``--out``, default ``benchmarks/results/mps_cost_model.json``)
with the measured inputs, the assumptions and, per scenario, the seconds per step of every
term and the weak-scaling efficiency at each node count of the seed's series.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: an mps_scaling.py run of E-MPS, lists every step, with the driver's 2-layer halo
SCALING = ROOT / "benchmarks" / "results" / "mps_cost_model_input_two_layers.json"
#: the same series with one halo layer (a decomposition at every step): t_d
DECOMPOSITION_SERIES = ROOT / "benchmarks" / "results" / "mps_cost_model_input_one_layer.json"
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mps_cost_model.json"

#: the seed's weak-scaling series: nodes, particles (4,194,304 per node), s per step
SEED_NODES = (12, 48, 192, 768, 1536, 3072, 4800)
SEED_PER_NODE = 4_194_304
SEED_TIMES = {12: 0.138, 4800: 0.146}

#: the full ghost exchange of a decomposition, bytes per ghost (every field: x, v, p, n,
#: kind, body, gid, and the extras x_build, wall_gid, x_decomposition)
FULL_EXCHANGE_BYTES = 133
#: bytes per ghost of the refreshes of one E-MPS step and whether they send the moving
#: ghosts only: x, v after the predictor, after the collisions and after the corrector;
#: P after the pressure and twice for the dummies' wall pressure
REFRESH_BYTES = ((48, True), (48, True), (48, True), (8, False), (8, False), (8, False))
#: the halo's ghost exchange share of a one-layer decomposition (ghosts 2.16 of 9.47 ms
#: per step in the series of DECOMPOSITION_SERIES): doubled with two layers
GHOST_EXCHANGE_SHARE = 0.23


def grid_pass_cost(buckets: int = 4_000_000, repeats: int = 5) -> float:
    """Seconds per bucket of the O(nbuckets) work of one rebuild: bucket counts of the local
    particles (bincount to the global size), the cumulative counter, an owner lookup and
    the comparison of the counts with the last plan's (as HaloExchanger.update and
    sort_local do), on a rank holding 1 % of the buckets' particles."""
    rng = np.random.default_rng(0)
    local = np.sort(rng.integers(0, buckets // 100, size=buckets // 10))
    owner = np.zeros(buckets, dtype=np.int32)
    last = np.zeros(buckets, dtype=np.int64)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        counts = np.bincount(local, minlength=buckets).astype(np.int64)
        counter = np.zeros(buckets + 1, dtype=np.int64)
        np.cumsum(np.bincount(local, minlength=buckets), out=counter[1:])
        _ = np.array_equal(counts, last) and bool(np.all(owner[local] == 0))
        best = min(best, time.perf_counter() - t0)
    return best / buckets


def _two_ranks(scaling: dict) -> dict:
    return next(r for r in scaling["schemes"]["emps"]["strong"] if r["ranks"] == 2)


def measured(scaling: dict, series: dict, layers: int) -> dict:
    """Per-particle and per-halo costs from the E-MPS 'step' series of mps_scaling.json
    (compute, resort, packing) and of the one-layer series (a decomposition)."""
    two = _two_ranks(scaling)
    steps = two["steps"]
    owned = np.asarray(two["owned_per_rank"], dtype=float)
    compute = np.asarray(two["compute_s_per_rank"], dtype=float) / steps
    t_c = float(np.mean(compute / owned))
    t_r = float(two["phases_s"]["decomposition"] / steps / owned.max())
    one = _two_ranks(series)
    t_d1 = float(one["phases_s"]["decomposition"] / one["steps"] /
                 max(one["owned_per_rank"]))
    t_d = t_d1 * (1.0 + GHOST_EXCHANGE_SHARE * (layers - 1))
    halo = two.get("halo_cost") or {}
    pack = halo.get("bandwidth_B_per_s") or 5e8
    return {"t_c_s_per_particle_step": t_c, "t_r_s_per_particle_step": t_r,
            "t_d_s_per_decomposition_particle": t_d,
            "t_d_one_layer_s_per_decomposition_particle": t_d1,
            "pack_B_per_s": pack, "halo_measured": halo,
            "source": "schemes.emps.strong[ranks=2]",
            "threads_per_rank": scaling.get("threads_per_rank", 1)}


def ghosts(n: float, width: float) -> float:
    """Ghost particles around a cube of n particles (lattice spacing 1) with a halo of
    ``width`` spacings on every side."""
    side = n ** (1.0 / 3.0)
    return (side + 2.0 * width) ** 3 - n


def tree_cost(items: int, ranks: int, repeats: int = 2) -> float:
    """Seconds of one rank's local work for the RCB cut tree of ``ranks`` ranks from
    ``items`` occupied buckets with two weights (load and fluid count), on one core: the
    same passes per level as in a run, over the rank's items (the reductions are the
    identity here and are modelled apart)."""
    from mps_core.parallel.comm import SerialComm
    from mps_core.parallel.ownermap import rcb_tree

    rng = np.random.default_rng(1)
    side = int(round((items * ranks) ** (1.0 / 3.0)))
    xyz = rng.integers(0, side, (3, items))
    w, w2 = rng.integers(1, 40, items), rng.integers(0, 10, items)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        rcb_tree(xyz, w, (side, side, side), ranks, SerialComm(), w2)
        best = min(best, time.perf_counter() - t0)
    return best


def tree_reductions(n: int, ranks: int, args: argparse.Namespace) -> float:
    """Seconds of the cut tree's Allreduces: 5 per level (weights, extents, three stages
    of histograms), latency 2 a log2 P each, and the histograms' bytes: at level l, 2^l
    nodes of side L / 2^(l/3) (L the global grid's side in buckets), 3 candidate axes x
    2 weights x 8 bytes per bucket length, for each of the 3 stages, twice over the
    network (reduce and broadcast)."""
    levels = max(1, math.ceil(math.log2(max(ranks, 2))))
    side = (n * ranks / args.particles_per_bucket) ** (1.0 / 3.0)
    latency = 5 * levels * 2.0 * args.latency * math.log2(max(ranks, 2))
    volume = sum(2 ** lv * side / 2 ** (lv / 3.0) * 3 * 2 * 8 * 3 for lv in range(levels))
    return latency + 2.0 * volume / args.bandwidth


def predict(n: int, ranks: int, costs: dict, args: argparse.Namespace,
            scenario: str = "as_built") -> dict:
    """Seconds per step of each term for ranks of n particles (``scenario``:
    "owner_array", "as_built" or "threaded", see the module docstring)."""
    fixed = scenario == "threaded"
    g = ghosts(n, args.halo_layers * args.list_radius)
    cores = args.cores * args.thread_efficiency
    compute = costs["t_c_s_per_particle_step"] * n / cores
    k = args.decomposition_interval
    decomposition = (costs["t_d_s_per_decomposition_particle"] / k
                     + costs["t_r_s_per_particle_step"]) * n / (cores if fixed else 1.0)
    per_byte = 1.0 / args.bandwidth + (1.0 / costs["pack_B_per_s"]) / (cores if fixed else 1.0)
    halo = sum(26 * args.latency + b * (args.moving_share if moving else 1.0) * g * per_byte
               for b, moving in REFRESH_BYTES)
    halo += (26 * args.latency + FULL_EXCHANGE_BYTES * g * per_byte) / k
    collectives = (args.allreduces * 2.0 * args.latency * math.log2(max(ranks, 2))
                   + ranks * args.record_bytes / args.bandwidth)
    q = args.particles_per_bucket
    # every rebuild: the window of the rank's buckets; with an owner array a
    # decomposition also passed over the global grid
    owner_array = scenario == "owner_array"
    buckets = (n + g) / q + (n * ranks / q / k if owner_array else 0.0)
    grid = costs["t_g_s_per_bucket"] * buckets
    tree = 0.0 if owner_array else (costs["t_t_s_per_tree"][str(ranks)]
                                    + tree_reductions(n, ranks, args)) / k
    total = compute + decomposition + halo + collectives + grid + tree
    return {"ranks": ranks, "particles": n * ranks, "ghosts_per_rank": g,
            "compute_s": compute, "decomposition_s": decomposition, "halo_s": halo,
            "collectives_s": collectives, "global_grid_s": grid, "partition_s": tree,
            "total_s": total}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scaling", type=Path, default=SCALING)
    p.add_argument("--cores", type=int, default=16, help="cores per rank (FX10 node: 16)")
    p.add_argument("--thread-efficiency", type=float, default=0.9)
    p.add_argument("--latency", type=float, default=2e-6, help="network latency a, s")
    p.add_argument("--bandwidth", type=float, default=5e9, help="network bandwidth B, B/s")
    p.add_argument("--list-radius", type=float, default=2.2,
                   help="list radius in l0 (seed re = 2.0 l0, skin 0.1): a bucket side")
    p.add_argument("--halo-layers", type=int, default=2, help="bucket layers of the halo")
    p.add_argument("--decomposition-interval", type=float, default=43.0,
                   help="steps between decompositions (see the assumptions)")
    p.add_argument("--moving-share", type=float, default=0.62,
                   help="share of the ghosts that move (x, v refreshes send those)")
    p.add_argument("--decomposition-series", type=Path, default=DECOMPOSITION_SERIES)
    p.add_argument("--allreduces", type=int, default=4)
    p.add_argument("--record-bytes", type=int, default=200,
                   help="bytes per rank of the checks' allgather")
    p.add_argument("--particles-per-bucket", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args(argv)
    for path in (args.scaling, args.decomposition_series):
        if not path.exists():
            print(f"mps_cost_model: {path} not found: run benchmarks/mps_scaling.py "
                  "first", file=sys.stderr)
            return 2
    scaling = json.loads(args.scaling.read_text())
    costs = measured(scaling, json.loads(args.decomposition_series.read_text()),
                     args.halo_layers)
    costs["t_g_s_per_bucket"] = grid_pass_cost()
    items = int(SEED_PER_NODE / args.particles_per_bucket)
    costs["t_t_s_per_tree"] = {str(r): tree_cost(items, r) for r in SEED_NODES}
    costs["t_t_items"] = items
    scenarios = {}
    for name in ("owner_array", "as_built", "threaded"):
        rows = [predict(SEED_PER_NODE, r, costs, args, name) for r in SEED_NODES]
        for row in rows:
            row["efficiency"] = rows[0]["total_s"] / row["total_s"]
            row["seed_s"] = SEED_TIMES.get(row["ranks"])
        scenarios[name] = rows
    result = {"benchmark": "mps_cost_model", "started": datetime.now(UTC).isoformat(
        timespec="seconds"), "command": " ".join(["python", "benchmarks/mps_cost_model.py",
                                                  *(argv if argv is not None else
                                                    sys.argv[1:])]),
              "assumptions": {k: v for k, v in vars(args).items()
                              if k not in ("out", "scaling", "decomposition_series")},
              "exchange_bytes_per_ghost": {"full": FULL_EXCHANGE_BYTES,
                                           "refreshes": REFRESH_BYTES},
              "measured": costs, "scaling_started": scaling.get("started"),
              "scenarios": scenarios}
    from tsunami_io.atomic import write_json_atomic

    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, result)
    for name, rows in scenarios.items():
        print(f"{name}\nnodes  particles        compute  decomp   halo     collect  grid"
              "     tree     total   eff", file=sys.stderr)
        for r in rows:
            print(f"{r['ranks']:5d}  {r['particles']:15,d}  {r['compute_s']:.3f}    "
                  f"{r['decomposition_s']:.3f}    {r['halo_s']:.4f}   "
                  f"{r['collectives_s']:.4f}   {r['global_grid_s']:.3f}    "
                  f"{r['partition_s']:.4f}   {r['total_s']:.3f}   {r['efficiency']:.2f}",
                  file=sys.stderr)
    print(f"mps_cost_model: -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
