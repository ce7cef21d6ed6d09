"""MPI layer under ``mpiexec`` (spawned from pytest so that ``make test`` covers it): halo
exchange, migration and rebalancing on 2 and 3 ranks, checked by global id; and the same
code path on one rank without MPI (:class:`SerialComm`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from mps_core.neighbours import BucketGrid
from mps_core.parallel import (
    Decomposition,
    HaloExchanger,
    SerialComm,
    allreduce_max,
    allreduce_sum,
    buckets_of,
    migrate,
    partition,
    rebalance,
)
from mps_core.particles import Particles

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = Path(__file__).resolve().parent / "mpi_scripts"
MPIEXEC = Path(sys.executable).parent / "mpiexec"
TIMEOUT_S = 120
RANKS = [2, 3]


@cache
def run_mpi(script: str, nprocs: int, *args: str) -> dict:
    """Run ``mpi_scripts/<script>.py [args]`` on ``nprocs`` ranks; the JSON result of
    rank 0."""
    assert MPIEXEC.exists(), f"no mpiexec next to {sys.executable} (the mpich wheel)"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cmd = [str(MPIEXEC), "-n", str(nprocs), sys.executable, str(SCRIPTS / f"{script}.py"),
           *args]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert proc.returncode == 0, f"rc {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert len(lines) == 1, proc.stdout + proc.stderr
    return json.loads(lines[0][len("RESULT "):])


def check(result: dict, claim: str, cases=None) -> None:
    """``claim`` holds in every case of the result (that has it)."""
    failed = [name for name, case in result.items()
              if (cases is None or name in cases) and claim in case and case[claim] is not True]
    seen = [name for name, case in result.items() if claim in case]
    assert seen, f"no case reports {claim!r}"
    assert not failed, f"{claim} fails in {failed}"


# halo --------------------------------------------------------------------------------
@pytest.mark.parametrize("nprocs", RANKS)
def test_halo_ghosts_are_exactly_the_particles_of_neighbouring_foreign_buckets(nprocs):
    result = run_mpi("halo", nprocs)
    # rcb, sfc (Morton), slabs, a random owner per bucket, a rank without particles and
    # a rank without buckets, in 3D and 2D
    assert len(result) == 12
    check(result, "ghost_set_is_the_halo_buckets")
    check(result, "local_bucket_array_right")


@pytest.mark.parametrize("nprocs", RANKS)
def test_halo_ghosts_hold_their_owner_gid_position_and_every_field(nprocs):
    result = run_mpi("halo", nprocs)
    check(result, "ghosts_hold_owner_fields")
    check(result, "owned_unchanged")


@pytest.mark.parametrize("nprocs", RANKS)
def test_halo_completes_the_neighbourhood_of_every_owned_particle(nprocs):
    check(run_mpi("halo", nprocs), "neighbourhoods_complete")


@pytest.mark.parametrize("nprocs", RANKS)
def test_sorted_local_layout_gives_every_owned_particle_its_serial_neighbour_order(nprocs):
    # ghosts interleaved by bucket: one counter; the bucket-sorted scan then lists each
    # owned particle's neighbours in the order of a serial run sorted by (bucket, gid)
    result = run_mpi("halo", nprocs)
    check(result, "sorted_by_bucket_then_gid")
    check(result, "neighbour_lists_in_serial_order")
    check(result, "sorted_layout_refresh_and_drop")


@pytest.mark.parametrize("nprocs", RANKS)
def test_exchange_fields_refreshes_only_the_named_fields(nprocs):
    check(run_mpi("halo", nprocs), "exchange_fields_refreshes_only_named")


@pytest.mark.parametrize("nprocs", RANKS)
def test_subset_refresh_sends_only_the_rows_chosen_alike_by_owner_and_holder(nprocs):
    check(run_mpi("halo", nprocs), "subset_refresh_sends_the_chosen_rows")


@pytest.mark.parametrize("nprocs", RANKS)
def test_ghost_rows_requested_by_their_holder_get_their_owners_values(nprocs):
    check(run_mpi("halo", nprocs), "requested_rows_get_their_owners_values")


@pytest.mark.parametrize("nprocs", RANKS)
def test_halo_tables_rebuild_only_when_owner_or_occupancy_changes(nprocs):
    result = run_mpi("halo", nprocs)
    check(result, "no_rebuild_without_change")
    check(result, "occupancy_change_on_one_rank_rebuilds_all")


@pytest.mark.parametrize("nprocs", RANKS)
def test_two_layer_halo_serves_every_move_within_its_margin_and_no_more(nprocs):
    result = run_mpi("deferred", nprocs)
    for dim in ("3d", "2d"):
        inside, beyond = result[f"{dim}_0.999"], result[f"{dim}_2.0"]
        assert inside["margin"] == pytest.approx(0.05)  # (2 x side 0.1 - radius 0.1) / 2
        # every particle moved by the margin: the old ghosts complete each owned
        # particle's neighbourhood, and the resorted rows list them in serial order, from
        # a counter over the window of the rank's buckets (smaller than the grid)
        assert inside["complete"] and inside["sorted"] and inside["serial_order"]
        assert inside["window"]
        # by twice the margin: some owned particle misses a neighbour (the margin is tight)
        assert beyond["complete"] is False


def test_rank_without_particles_still_receives_its_ghosts():
    result = run_mpi("halo", 2)
    for dim in ("3d", "2d"):
        case = result[f"{dim}_rank_without_particles"]
        assert case["owned_particles"][1] == 0 and case["ghosts"][1] > 0
        idle = result[f"{dim}_rank_without_buckets"]
        assert idle["owned_particles"][1] == 0 and idle["ghosts"] == [0, 0]


# migration ---------------------------------------------------------------------------
@pytest.mark.parametrize("nprocs", RANKS)
def test_migration_conserves_particles_and_puts_each_on_the_owner_of_its_bucket(nprocs):
    result = run_mpi("migrate", nprocs)
    assert len(result) == 6
    for claim in ("count_conserved", "gids_conserved", "every_particle_on_its_owner"):
        check(result, claim)
    moved = result["3d_rcb_random_displacements"]["migrated"]
    assert all(m > 0 for m in moved)  # every rank sent particles away
    assert result["3d_rcb_random_displacements"]["out_of_grid"] > 0


@pytest.mark.parametrize("nprocs", RANKS)
def test_migration_carries_every_field_and_extra_and_sorts_by_bucket_then_gid(nprocs):
    result = run_mpi("migrate", nprocs)
    check(result, "fields_carried")
    check(result, "sorted_by_bucket_then_gid")


@pytest.mark.parametrize("nprocs", RANKS)
def test_migration_scatters_particles_held_by_rank_0_to_every_owner(nprocs):
    result = run_mpi("migrate", nprocs)
    for dim in ("3d", "2d"):
        case = result[f"{dim}_scatter_from_rank_0"]
        assert all(n > 0 for n in case["held"]) and len(case["held"]) == nprocs
        assert case["gids_conserved"] and case["fields_carried"]


# balancing ---------------------------------------------------------------------------
@pytest.mark.parametrize("nprocs", RANKS)
def test_rebalance_brings_a_skewed_start_within_the_threshold_or_granularity_bound(nprocs):
    result = run_mpi("rebalance", nprocs)
    skewed = {k: v for k, v in result.items() if k.endswith("skewed_start")}
    assert len(skewed) == 4
    for name, case in skewed.items():
        assert case["imbalance_before"] > 0.5, name  # one rank far over the mean
        assert case["repartitioned"] and case["moved"] > 0, name
        assert case["imbalance_after"] <= case["bound"] + 1e-12, name
        assert case["measured_after"] == pytest.approx(case["imbalance_after"]), name
        assert case["conserved"] and case["every_particle_on_its_owner"], name


@pytest.mark.parametrize("nprocs", RANKS)
def test_a_cut_tree_from_each_ranks_particles_equals_the_serial_rcb_of_the_summed_weights(
        nprocs):
    # the repartition builds RCB from histograms reduced over ranks, no array over the grid
    result = run_mpi("rebalance", nprocs)
    skewed = {k: v for k, v in result.items() if k.endswith("rcb_skewed_start")}
    assert len(skewed) == 2
    for name, case in skewed.items():
        assert case["same_as_serial"] and case["owner_map"] == "CutTree", name


@pytest.mark.parametrize("nprocs", RANKS)
def test_split_keys_from_each_ranks_particles_equal_the_serial_sfc_of_the_summed_weights(
        nprocs):
    result = run_mpi("rebalance", nprocs)
    skewed = {k: v for k, v in result.items() if k.endswith("sfc_skewed_start")}
    assert len(skewed) == 2
    for name, case in skewed.items():
        assert case["same_as_serial"] and case["owner_map"] == "SplitCurve", name


@pytest.mark.parametrize("nprocs", RANKS)
def test_rebalance_leaves_a_balanced_partition_alone(nprocs):
    check(run_mpi("rebalance", nprocs), "balanced_left_alone")


@pytest.mark.parametrize("nprocs", RANKS)
def test_decomposition_cycle_keeps_ghosts_right_while_load_is_rebalanced(nprocs):
    result = run_mpi("rebalance", nprocs)
    check(result, "ghosts_and_owners_right")
    for dim in ("3d", "2d"):
        case = result[f"{dim}_decomposition_cycle"]
        assert case["rebalances"] >= 2  # the drift piled up load, rebuilds rebalanced it


# one rank, no MPI: the same code path ----------------------------------------------
def _serial_set(n=500, dim=3, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1.0, (n, dim))
    p = Particles.from_positions(x)
    rng.shuffle(p.gid)
    p.extra["x_build"] = p.x.copy()
    return p, BucketGrid.covering(np.zeros(dim), np.ones(dim), 0.15)


def test_one_rank_migration_only_sorts_by_bucket_then_gid():
    comm = SerialComm()
    p, grid = _serial_set()
    before = {int(g): row.tolist() for g, row in zip(p.gid, p.x, strict=True)}
    owner = np.zeros(grid.count, dtype=np.int32)
    bucket = migrate(p, buckets_of(p.x, grid), owner, comm)
    assert p.size == 500 and np.array_equal(bucket, buckets_of(p.x, grid))
    assert np.all(np.lexsort((p.gid, bucket)) == np.arange(500))
    assert all(before[int(g)] == row.tolist() for g, row in zip(p.gid, p.x, strict=True))
    assert np.array_equal(p.extra["x_build"], p.x)


def test_one_rank_halo_exchange_runs_and_adds_no_ghosts():
    comm = SerialComm()
    p, grid = _serial_set(dim=2)
    owner = partition(np.ones(grid.count), grid.shape, 1)
    bucket = migrate(p, buckets_of(p.x, grid), owner, comm)
    ex = HaloExchanger(grid.shape, comm)
    assert ex.update(owner, bucket) and not ex.update(owner, bucket)
    ex.exchange(p)
    ex.exchange_fields(p, ("x", "v", "p", "x_build"))
    assert ex.n_ghost == 0 and p.size == ex.n_owned == 500


def test_one_rank_decomposition_owns_everything_and_never_rebalances():
    comm = SerialComm()
    p, grid = _serial_set()
    dec = Decomposition(grid, comm)
    dec.rebuild(p)
    dec.rebuild(p)
    assert dec.n_owned == 500 and dec.n_ghost == 0 and dec.rebalances == 0
    bucket, bal = rebalance(p, dec.bucket, dec.owner, grid.shape, comm=comm, force=True)
    assert bal.imbalance_before == 0.0 and bal.moved == 0


def test_decomposition_takes_particles_added_after_drop_ghosts():
    comm = SerialComm()
    p, grid = _serial_set()
    dec = Decomposition(grid, comm)
    dec.rebuild(p)
    dec.drop_ghosts(p)
    p.permute(np.arange(p.size)[::-1][:450])  # outflow removed 50, order scrambled
    dec.rebuild(p, sort=True)
    assert dec.n_owned == 450 and np.all(np.diff(dec.bucket) >= 0)
    # the counter is over the window of the local rows' buckets, their ids in it follow
    assert np.array_equal(np.diff(dec.counter),
                          np.bincount(dec.window_bucket, minlength=dec.window.count))
    assert np.all(np.diff(dec.window_bucket) >= 0)


def test_one_rank_reductions_return_the_local_values():
    comm = SerialComm()
    a = np.arange(6.0).reshape(2, 3)
    assert np.array_equal(allreduce_sum(a, comm), a)
    assert np.array_equal(allreduce_max(a, comm), a)


def test_halo_plan_refuses_unsorted_or_foreign_particles():
    comm = SerialComm()
    p, grid = _serial_set()
    owner = np.zeros(grid.count, dtype=np.int32)
    bucket = buckets_of(p.x, grid)
    ex = HaloExchanger(grid.shape, comm)
    with pytest.raises(ValueError, match="sorted"):
        ex.update(owner, bucket[np.argsort(-bucket)])
    with pytest.raises(ValueError, match="does not own"):
        ex.update(np.ones(grid.count, dtype=np.int32), np.sort(bucket))


def test_bucket_gid_order_is_the_lexsort_for_any_gids():
    from mps_core.parallel.migrate import bucket_gid_order

    rng = np.random.default_rng(5)
    bucket = rng.integers(0, 50, 2000)
    gid = rng.permutation(2000).astype(np.int64)
    expected = np.lexsort((gid, bucket))
    assert np.array_equal(bucket_gid_order(bucket, gid), expected)
    huge = gid + 2**61  # a packed (bucket, gid) key would overflow
    assert np.array_equal(bucket_gid_order(bucket, huge), expected)
    done = expected
    assert np.array_equal(bucket_gid_order(bucket[done], gid[done]), np.arange(2000))


# the relative rebuild test ---------------------------------------------------------------
@pytest.mark.parametrize("nprocs", RANKS)
def test_relative_rebuild_bound_over_ranks_equals_the_serial_bound_to_the_bit(nprocs):
    # each rank bins its owned rows and merges the ranges other ranks send for its cells:
    # slabs, a random owner (every window overlaps every other) and a rank owning nothing
    result = run_mpi("skin", nprocs)
    assert len(result) == 6
    check(result, "same_as_serial")
    check(result, "absolute_passes")
