"""Contract of the distributed MPS driver (:class:`mps_core.parallel.driver.ParallelSimulation`)
on the 3D dam break (6,740 particles): N ranks give the serial run by gid, to round-off
(to the bit once the numba cache is warm; see ``_close``).

The serial reference is :class:`~mps_core.simulation.Simulation` in its default 'direct'
mode, which sorts each bucket by (x slab, gid) as the parallel driver sorts its rows, so
every neighbour list comes out in the same order (its 'indirect' mode, the seed's linked
list, keeps the array order and agrees to round-off: checked here too, with the tolerance).
The 2-rank run (spawned with ``mpiexec -n 2``)
starts from a skewed partition (two z slabs) that the falling column crosses, migrates
particles, rebalances above its threshold, gathers snapshots to rank 0 and writes a
checkpoint; checkpoints move between 1 and 2 ranks both ways. SI-MPS: the distributed
PPE against scipy's CG, to the solver tolerance."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from test_parallel_mpi import SCRIPTS, run_mpi

sys.path.insert(0, str(SCRIPTS))
from _dambreak import (  # noqa: E402
    CHECKPOINT_STEP,
    SIMPS_STEPS,
    SNAPSHOT_STEPS,
    STEPS,
    by_gid,
    case,
)

from mps_core.checkpoint import read_checkpoint, write_checkpoint  # noqa: E402
from mps_core.io import read_index, read_snapshot  # noqa: E402
from mps_core.parallel import SerialComm  # noqa: E402
from mps_core.parallel.driver import ParallelSimulation  # noqa: E402
from mps_core.particles import Particles  # noqa: E402
from mps_core.simulation import InstabilityError, Simulation  # noqa: E402

FIELDS_COMPARED = ("x", "v", "p", "n", "kind", "body", "gid")


def serial(variant: str, **kw) -> Simulation:
    parts, params = case(variant, **kw)
    return Simulation(parts, params)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("parallel_driver")


@pytest.fixture(scope="module")
def reference(workdir) -> dict:
    """The serial references: final state by gid, snapshots' states, the checkpoint at
    CHECKPOINT_STEP (written where the 2-rank script reads it), the instability."""
    out: dict = {}
    for variant in STEPS:
        sim = serial(variant)
        for k in range(1, STEPS[variant] + 1):
            sim.step()
            if k == CHECKPOINT_STEP[variant]:
                write_checkpoint(workdir / f"ckpt_{variant}_1rank.h5", sim.state_dict())
            if variant == "step" and k in SNAPSHOT_STEPS:
                out[f"snap_{k}"] = (sim.time, by_gid(sim.particles))
        out[variant] = by_gid(sim.particles)
        out[f"{variant}_rebuilds"] = sim.rebuilds
    sim = serial("too_slow_c")
    with pytest.raises(InstabilityError) as exc:
        for _ in range(200):
            sim.step()
    out["too_slow_c"] = str(exc.value)
    sim = serial("simps")
    out["simps_iterations"] = []
    for _ in range(SIMPS_STEPS):
        sim.step()
        out["simps_iterations"].append(sim.scheme.stats["iterations"])
    out["simps"] = by_gid(sim.particles)
    out["simps_rtol"] = sim.params.solver_rtol
    return out


@pytest.fixture(scope="module")
def two_ranks(workdir, reference) -> dict:
    """The 2-rank runs (after the serial checkpoints exist)."""
    return run_mpi("dambreak", 2, str(workdir))


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal for integer fields; floats to round-off: 1e-9 of the field's largest value
    (measured: equal to the bit with a warm numba cache, up to 4e-16 m and 1e-12 of P
    apart on a first run that compiles the kernels)."""
    if not np.issubdtype(a.dtype, np.floating):
        return np.array_equal(a, b)
    scale = max(float(np.max(np.abs(a))), 1e-30)
    return a.shape == b.shape and float(np.max(np.abs(a - b))) <= 1e-9 * scale


def assert_same_by_gid(a: dict, b: dict, what: str) -> None:
    for f in FIELDS_COMPARED:
        assert _close(a[f], b[f]), f"{what}: {f} differs by " \
            f"{np.max(np.abs(a[f].astype(float) - b[f].astype(float)))}"


def load_npz(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# one rank ----------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["step", "auto_smoothed", "thrown_relative"])
def test_one_rank_parallel_driver_equals_simulation_to_round_off(variant):
    parts, params = case(variant)
    sim = ParallelSimulation(parts, params, comm=SerialComm())
    steps = STEPS[variant] if variant != "step" else 100
    for _ in range(steps):
        sim.step()
    ref = serial(variant)
    for _ in range(steps):
        ref.step()
    assert_same_by_gid(by_gid(ref.particles), by_gid(sim.gather()), variant)
    assert (sim.time, sim.rebuilds, sim.collisions) == (ref.time, ref.rebuilds,
                                                         ref.collisions)
    assert sim.summary()["counts"] == ref.summary()["counts"]


def test_indirect_mode_simulation_agrees_with_the_parallel_order_to_round_off(reference):
    # the linked list threads each bucket in array order (gid order here), not by x slab,
    # so sums run in another order
    parts, params = case("step", neighbour_mode="indirect")
    indirect = Simulation(parts, params)
    for _ in range(STEPS["step"]):
        indirect.step()
    a, b = by_gid(indirect.particles), reference["step"]
    assert np.max(np.abs(a["x"] - b["x"])) < 1e-12  # m (l0 = 0.0125 m)
    assert np.max(np.abs(a["v"] - b["v"])) < 1e-9  # m/s (|u| ~ 0.4 m/s)
    assert np.max(np.abs(a["p"] - b["p"])) < 1e-6 * np.max(b["p"])
    assert not all(np.array_equal(a[f], b[f]) for f in ("x", "v", "p"))  # another order


# two ranks ---------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["step", "auto_smoothed", "thrown", "thrown_relative"])
def test_two_ranks_give_the_serial_particles_by_gid_to_round_off(variant, workdir, reference,
                                                                two_ranks):
    final = load_npz(workdir / f"final_{variant}_2ranks.npz")
    assert_same_by_gid(reference[variant], final, variant)
    stats = two_ranks[variant]
    assert stats["steps"] == STEPS[variant]
    assert stats["owned_each_step"] == [reference[variant]["gid"].size]  # count conserved
    assert all(n > 0 for n in stats["owned"]) and all(g > 0 for g in stats["ghosts"])


def test_collisions_that_move_a_ghost_before_a_rebuild_give_the_serial_particles(
        workdir, reference, two_ranks):
    """The collision variant on an RCB partition: its surge crosses the cut, and in some
    steps a collision moves a particle that another rank holds as a ghost just before a
    list rebuild (the serial particles to round-off, which the 2-rank run missed by 4e-9 m
    and 6.5 Pa from step 149 on while such a rebuild kept the stale ghost)."""
    final = load_npz(workdir / "final_auto_smoothed_rcb_2ranks.npz")
    assert_same_by_gid(reference["auto_smoothed"], final, "auto_smoothed on RCB")
    stats = two_ranks["auto_smoothed_rcb"]
    assert stats["collisions"] > 0 and stats["rebuilds"] == reference["auto_smoothed_rebuilds"]


def test_two_ranks_decide_the_relative_rebuild_test_as_the_serial_run(reference, two_ranks,
                                                                     workdir):
    """The relative test's cells hold every rank's particles after the exchange: the 2-rank
    run rebuilds at the serial run's steps (as many times), fewer than with the absolute
    test (the thrown column moves as a whole; measured 10 against 19 in 300 steps), and a
    1-rank checkpoint continues on 2 ranks to the serial particles."""
    stats = two_ranks["thrown_relative"]
    assert stats["rebuilds"] == reference["thrown_relative_rebuilds"]
    assert stats["rebuilds"] < 0.8 * two_ranks["thrown"]["rebuilds"]
    assert two_ranks["restart_thrown_relative"]["steps"] == STEPS["thrown_relative"]
    final = load_npz(workdir / "final_thrown_relative_from_1rank.npz")
    assert_same_by_gid(reference["thrown_relative"], final, "thrown_relative")


def test_two_rank_run_migrates_particles_and_rebalances_on_the_way(two_ranks):
    stats = two_ranks["step"]
    # the column falls through the slab boundary: particles migrate, the load drifts past
    # the threshold, the run repartitions (RCB) and moves thousands of particles
    assert stats["migrated_before_rebalance"] > 0
    assert stats["rebalances"] >= 1 and 1 < stats["rebalanced_at"] < STEPS["step"]
    assert stats["migrated"] > 1000
    assert stats["imbalance"] < stats["threshold"]


def test_two_layer_halo_decomposes_only_once_a_particle_has_moved_half_the_list_radius(
        two_ranks):
    # the thrown column moves 3.8 cm in 300 steps, the margin is half the list radius
    # (2.31 l0 / 2 = 1.4 cm): a few decompositions (measured: 4 in 19 rebuilds, 465
    # particles migrating at them); at the other rebuilds the ranks sort their rows
    stats = two_ranks["thrown"]
    assert 2 <= stats["decompositions"] < stats["rebuilds"] / 2
    assert stats["migrated"] > 0
    # every ghost dummy's wall is held too: the ranks copy the dummies' P themselves, one
    # refresh of P in the gradient phase instead of two (the results are the serial's)
    assert stats["dummy_copy_local"]
    # the 1-layer run decomposes at every rebuild
    assert two_ranks["step"]["decompositions"] == two_ranks["step"]["rebuilds"]


def test_fused_step_refreshes_the_ghosts_once_and_lists_still_see_them_current():
    """With ``fuse_viscosity`` the next predictor reads no neighbour (the carried Laplacian),
    so the step leaves out its closing refresh of the ghosts' u and r: a step without a
    list rebuild refreshes x and v once (after the predictor), the seed's step twice; and a
    list built at the start of a step (every step: ``rebuild = "step"``) first makes up for
    the refresh, so every resort sees each ghost at its owner's x and v. Leaving that out
    fails the first claim at once; the contract runs did not notice it (a stale ghost is
    dt |u'| from its owner, and their lists came out the same)."""
    result = run_mpi("stale_ghosts", 2, "step+fused", "thrown+fused", "thrown")
    every, fused, split = result["step+fused"], result["thrown+fused"], result["thrown"]
    for run in (every, fused, split):
        assert run["current"] is True
    assert every["resorts"] == every["after_deferral"] >= 100  # made up for before each
    assert fused["quiet_steps"] >= 100 and fused["refreshes_per_quiet_step"] == [1]
    assert split["refreshes_per_quiet_step"] == [2] and split["after_deferral"] == 0
    assert fused["resorts"] > 0 and not split["fuse_viscosity"]


def test_instability_stops_every_rank_with_the_serial_message(reference, two_ranks):
    messages = two_ranks["too_slow_c"]["messages"]
    assert messages == [reference["too_slow_c"]] * 2
    assert "step" in messages[0] and "gid" in messages[0] and "sound speed" in messages[0]


# output ------------------------------------------------------------------------------
def test_snapshots_of_a_two_rank_run_hold_every_particle_sorted_by_gid(workdir, reference,
                                                                       two_ranks):
    entries = read_index(workdir / "snap" / "particles.xdmf")
    assert [e.step for e in entries] == list(SNAPSHOT_STEPS)  # one data set per output
    for e in entries:
        t, ref = reference[f"snap_{e.step}"]
        snap = read_snapshot(workdir / "snap" / e.file)
        assert e.time == t and snap["attrs"]["n_particles"] == ref["gid"].size
        assert np.array_equal(snap["gid"], ref["gid"])  # sorted by gid, none missing
        assert _close(snap["position"][:, :3], ref["x"])
        assert _close(snap["velocity"], ref["v"])
        assert _close(snap["pressure"], ref["p"])


@pytest.mark.parametrize("variant", ["step", "auto_smoothed"])
def test_two_rank_checkpoint_continues_on_one_rank_to_round_off(variant, workdir, reference,
                                                              two_ranks):
    state = read_checkpoint(workdir / f"ckpt_{variant}_2ranks.h5")
    assert state["step"] == CHECKPOINT_STEP[variant] and state["parallel"]["ranks"] == 2
    sim = serial(variant)
    sim.load_state_dict(state)
    while sim.step_count < STEPS[variant]:
        sim.step()
    assert_same_by_gid(reference[variant], by_gid(sim.particles), variant)


@pytest.mark.parametrize("variant", ["step", "auto_smoothed"])
def test_one_rank_checkpoint_continues_on_two_ranks_to_round_off(variant, workdir, reference,
                                                               two_ranks):
    assert two_ranks[f"restart_{variant}"]["steps"] == STEPS[variant]
    final = load_npz(workdir / f"final_{variant}_from_1rank.npz")
    assert_same_by_gid(reference[variant], final, variant)


# SI-MPS: the distributed PPE -----------------------------------------------------------
def test_two_rank_simps_solves_the_serial_pressure_equation_to_solver_tolerance(
        workdir, reference, two_ranks):
    # scipy's CG serially; the distributed CG (halo refresh before each product,
    # Allreduce dots) on 2 ranks: the same iterations, P to the solver tolerance (measured
    # 9e-12 Pa of 2.7 kPa after 100 steps)
    final = load_npz(workdir / "final_simps_2ranks.npz")
    ref = reference["simps"]
    assert np.array_equal(final["gid"], ref["gid"])
    assert np.max(np.abs(final["p"] - ref["p"])) <= reference["simps_rtol"] * ref["p"].max()
    assert np.max(np.abs(final["x"] - ref["x"])) < 1e-12
    assert np.max(np.abs(final["v"] - ref["v"])) < 1e-9
    its = np.array(two_ranks["simps"]["iterations"])
    assert np.all(np.abs(its - np.array(reference["simps_iterations"])) <= 1)
    assert all(g > 0 for g in two_ranks["simps"]["ghosts"])


def test_one_rank_distributed_pcg_matches_scipy_cg():
    # the single-reduction recurrence has scipy's iterates in exact arithmetic
    parts, params = case("simps")
    sim = ParallelSimulation(parts, params, comm=SerialComm())
    ref = serial("simps")
    for _ in range(10):
        sim.step()
        ref.step()
        assert abs(sim.scheme.stats["iterations"] - ref.scheme.stats["iterations"]) <= 1
        assert sim.scheme.stats["converged"]
    a, b = by_gid(ref.particles), by_gid(sim.gather())
    assert np.max(np.abs(a["p"] - b["p"])) <= params.solver_rtol * a["p"].max()


def test_distributed_pcg_synchronises_twice_per_iteration(monkeypatch):
    # one ghost refresh before the product and one Allreduce of (r·u, w·u, r·r): the
    # solve's reductions are the unknown count, ||b||, |x0| and the first triple besides
    from mps_core.parallel.halo import GhostValues

    parts, params = case("simps")
    sim = ParallelSimulation(parts, params, comm=SerialComm())
    sim.step()  # compiled, and x0 (the last P) nonzero from here on
    exchanges = []
    real_exchange = GhostValues.exchange
    monkeypatch.setattr(GhostValues, "exchange",
                        lambda self, send, recv: exchanges.append(1) or
                        real_exchange(self, send, recv))
    sums = []
    real_sum = sim.scheme._sum
    monkeypatch.setattr(sim.scheme, "_sum", lambda *v: sums.append(len(v)) or real_sum(*v))
    for _ in range(3):
        exchanges.clear()
        sums.clear()
        sim.step()
        its = sim.scheme.stats["iterations"]
        assert its > 5 and sim.scheme.stats["converged"]
        assert len(sums) == its + 4 and sums[-its:] == [3] * its
        assert len(exchanges) == its + 2  # A x0 and A u0 before the first iteration


class _TwoRankSums(SerialComm):
    """One rank of two: Allreduce adds the other rank's values (given)."""

    def __init__(self, other):
        super().__init__()
        self.other = np.asarray(other, dtype=float)

    def Allreduce(self, sendbuf, recvbuf, op=None):
        recvbuf[...] = sendbuf + self.other


def test_pair_load_is_row_length_times_the_passes_of_the_kind_plus_the_base():
    from mps_core.parallel.driver import ENTRY_BUILD, ENTRY_PASSES, ROW_BASE, PairLoad
    from mps_core.particles import DUMMY, FLUID, WALL

    kind = np.array([FLUID, WALL, DUMMY, FLUID], dtype=np.int8)
    start = np.array([0, 50, 80, 120, 130])
    owned = np.array([True, True, True, False])
    model = PairLoad(SerialComm())
    model.record(kind, start, owned, build_share=1.0)
    rows = np.array([50, 30, 40])
    expect = rows * (ENTRY_PASSES[[FLUID, WALL, DUMMY]] + ENTRY_BUILD) + ROW_BASE
    assert np.array_equal(model.load, expect)
    model.record(kind, start, owned, build_share=0.0)  # lists kept over many steps
    assert np.array_equal(model.load, rows * ENTRY_PASSES[[FLUID, WALL, DUMMY]] + ROW_BASE)
    parts = Particles.from_positions(np.zeros((3, 3)), kind=kind[:3])
    assert np.array_equal(model(parts), model.load * PairLoad.UNIT)
    assert np.array_equal(PairLoad.secondary(parts), [1, 0, 0])


def test_pair_load_scale_follows_the_measured_seconds_per_model_unit():
    from mps_core.parallel.driver import PairLoad

    model = PairLoad(SerialComm())
    model.load = np.full(10, 100)
    model.calibrate(0.5)  # one rank: its own mean, scale stays 1
    assert model.scale == pytest.approx(1.0)
    # this rank: 1000 units in 0.3 s; the other: 1000 units in 0.1 s -> 1.5x the mean cost
    model = PairLoad(_TwoRankSums([0.1, 1000.0, 0.0]))
    model.load = np.full(10, 100)
    model.calibrate(0.3)
    assert model.scale == pytest.approx(1.5)
    model.calibrate(0.3)  # smoothed: a repeat of the same measurement keeps it
    assert model.scale == pytest.approx(1.5)
    model = PairLoad(_TwoRankSums([0.0, 0.0, 1.0]))  # the other rank has no measure yet
    model.load = np.full(10, 100)
    model.calibrate(0.3)
    assert model.scale == 1.0 and model.calibrations == 0


def test_a_compiling_or_stalled_step_does_not_swamp_a_calibration_window():
    """A window's seconds cap each step at SPIKE times the median: a rebuild step (twice
    a step) counts in full, a step that compiled the kernels (seconds) counts as three
    median steps; the CI run where the first window held the first step's compile time
    measured a rank slowed fourfold at 1.08x the other."""
    from mps_core.parallel.driver import PairLoad

    steps = [0.01] * 16 + [0.02] * 4 + [4.0]
    assert PairLoad.window_seconds(steps) == pytest.approx(0.16 + 0.08 + 0.03)
    assert PairLoad.window_seconds([0.01] * 20) == pytest.approx(0.2)
    assert PairLoad.window_seconds([]) == 0.0
    slow = [4 * t for t in steps[:-1]] + [4.0]  # fourfold, and the same compile
    # the ratio of the ranks is their speed ratio; uncapped, it would be 5.0 / 4.27
    assert PairLoad.window_seconds(slow) / PairLoad.window_seconds(steps) == \
        pytest.approx(4.0)


def test_a_slow_ranks_delay_is_booked_as_collectives_not_as_the_waiting_ranks_kernels():
    ranks = run_mpi("waits", 2)["ranks"]
    waiting, slow = ranks
    assert waiting["collision"]  # the slowed pass is the collision phase's
    # rank 0 waits out rank 1's sleep at the reductions inside its kernel phases' windows
    assert waiting["collectives_s"] >= 0.8 * waiting["delay_s"]
    # its kernel phases hold its own work only (a few ms per step of 6,740 particles)
    assert waiting["kernel_s"] < slow["kernel_s"] - 0.8 * slow["delay_s"] + 0.05
    assert slow["kernel_s"] >= slow["delay_s"]  # the sleep is in rank 1's kernel phases


def test_a_rank_that_stays_slower_gets_less_work_before_particles_move_the_halo_margin():
    """The seed's trigger on measured loads: rank 1's viscosity, number-density and
    gradient passes take four times their time; the pair-load calibration sees it, the
    load check decomposes out of turn, and the repartition gives rank 0 the larger share,
    1/s_r of the load for rank r (without the check the run keeps its first partition,
    3380 against 3360 particles: they do not move the halo's margin in these 90 steps)."""
    result = run_mpi("slow_rank", 2)
    start, end = result["start"], result["end"]
    assert end["decompositions"] > start["decompositions"] and end["rebalances"] >= 1
    fast, slow = end["owned"]
    scale_fast, scale_slow = result["scales"]
    assert scale_slow > 1.2 * scale_fast, result["scales"]
    # measured 2.4-2.6 in three runs, 3.1-3.5 with cold numba caches, 2.1-2.5 with two
    # busy processes on the two cores (steps capped at 3 median steps in a window; 1.08
    # in a CI run before the cap, whose first window held the compile time)
    assert fast > 1.1 * slow, end["owned"]
    assert sum(end["owned"]) == sum(start["owned"])


class _ShrinkingResidual(SerialComm):
    """One rank of two whose partner's PCG sums are b·b = |x0| = 1 and, at the k-th
    iteration's reduction, (r·u, w·u, r·r) = (2^-k, 1, 1): a solve that goes on."""

    def __init__(self):
        super().__init__()
        self.triples = 0

    def Allreduce(self, sendbuf, recvbuf, op=None):
        if sendbuf.size == 3:
            other = np.array([0.5 ** self.triples, 1.0, 1.0])
            self.triples += 1
        else:
            other = 1.0
        recvbuf[...] = sendbuf + other


def test_a_rank_without_unknowns_takes_part_in_the_other_ranks_pcg():
    # this rank holds no unknown; the other's sums (b·b, |x0|, then r·u, w·u, r·r) keep
    # the solve going
    from mps_core.parallel.halo import GhostValues
    from mps_core.parallel.ppe import DistributedSIMPS

    _, params = case("simps", solver_maxiter=3)
    comm = _ShrinkingResidual()
    scheme = DistributedSIMPS(params, comm)
    none = np.zeros(0, dtype=np.int64)
    calls = []

    def ghost_values(needed):
        calls.append(int(needed.sum()))
        return GhostValues(comm, none, np.zeros(1, np.int64), none, np.zeros(1, np.int64))

    scheme.ghost_values = ghost_values
    parts = Particles.from_positions(np.zeros((4, 3)))
    rows, empty = np.zeros(0, dtype=np.int64), np.zeros(0)
    sol, iterations, converged = scheme._cg(parts, rows, np.zeros(0, bool), None, None,
                                            empty, empty)
    assert sol.size == 0 and iterations == 3 and not converged and calls == [0]
    assert comm.triples == 4  # the first triple and one per iteration
