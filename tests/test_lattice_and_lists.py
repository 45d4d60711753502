"""The lattice, the coordination count, and the neighbour lists (history across rebuilds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import MASS, RADIUS, needs_jit

from tiltdem import Scene
from tiltdem.config import RunConfig
from tiltdem.engine import loop as L
from tiltdem.geometry.lattice import edge_offset, fence_for, hexagonal_lattice, n_spheres
from tiltdem.measure.contacts import scene_fields
from tiltdem.protocol.experiment import build_scene

D = 2 * RADIUS


@pytest.mark.parametrize("scale,n0", [(1, 90), (2, 372), (3, 846), (4, 1512), (5, 2370)])
@pytest.mark.unit
def test_sphere_counts(scale, n0):
    assert n_spheres(scale) == n0
    assert hexagonal_lattice(scale, D).shape == (n0, 3)


@pytest.mark.unit
def test_fence_touches_the_lattice():
    lat = hexagonal_lattice(2, D)
    fence = fence_for(lat, 2, D, 0.17 * D, 0.1 * D)
    a = edge_offset(D, 0.17 * D)
    assert a == pytest.approx(0.3756 * D, abs=1e-4 * D)
    assert lat[:, 0].min() - fence.x_min == pytest.approx(a, abs=1e-12)
    assert fence.x_max - lat[:, 0].max() == pytest.approx(a, abs=1e-12)
    assert lat[:, 1].min() - fence.y_min == pytest.approx(a, abs=1e-12)
    assert fence.y_max - lat[:, 1].max() == pytest.approx(a, abs=1e-12)
    assert fence.inside(lat).all()


@pytest.mark.unit
def test_perfect_hexagonal_patch_has_z6_in_the_bulk(law):
    # squeeze the lattice by 1e-9 d so that every neighbour pair overlaps (delta > 0 counts)
    lat = hexagonal_lattice(2, D, gap=-1e-9 * D)
    sc = Scene(dt=1e-5, gravity=(0, 0, 0), contact=law)
    sc.add_spheres(lat, radius=RADIUS, mass=MASS)
    z, e, _ = scene_fields(sc)
    x, y = lat[:, 0], lat[:, 1]
    bulk = (y > y.min() + 0.1 * D) & (y < y.max() - 0.1 * D) & (x > x.min() + 0.6 * D) & (x < x.max() - 0.6 * D)
    assert bulk.sum() > 200
    assert (z[bulk] == 6).all()
    # against a direct O(N^2) count of the same rule
    d = np.linalg.norm(lat[:, None, :] - lat[None, :, :], axis=2)
    direct = ((d < D) & (d > 0)).sum(axis=1)
    np.testing.assert_array_equal(z, direct)
    assert e[bulk] == pytest.approx(6 * 0.25 * law.sphere.kn * (1e-9 * D) ** 2, rel=1e-4)


def loaded_contact(law, skin):
    """Two spheres in contact, one dragged tangentially at 1 mm/s: the spring grows kt dt v a step."""
    sc = Scene(dt=1e-5, gravity=(0, 0, 0), contact=law, skin=skin)
    sc.add_spheres([[0, 0, 0], [D - 1e-6, 0, 0]], radius=RADIUS, mass=MASS)
    sc.impose_velocity([0], (0, 0, 0))
    sc.impose_velocity([1], (0, 1e-3, 0))
    return sc


@pytest.mark.unit
def test_tangential_history_survives_rebuild(law):
    a, b = loaded_contact(law, 0.2 * RADIUS), loaded_contact(law, 0.2 * RADIUS)
    a.run(steps=200)
    b.run(steps=200)
    before = a.contacts().ft.copy()
    assert np.linalg.norm(before) > 0
    n0 = a.neighbour_rebuilds
    a.rebuild_neighbours()
    a.run(steps=100)
    b.run(steps=100)
    assert a.neighbour_rebuilds == n0 + 1
    np.testing.assert_array_equal(a.pairs.shear[:1], b.pairs.shear[:1])  # bit for bit
    np.testing.assert_array_equal(a.contacts().ft, b.contacts().ft)


def test_trajectory_independent_of_rebuild_schedule():
    # a small skin rebuilds often, a large one rarely: the same touching pairs in the same order
    # give bit-identical trajectories
    runs = []
    for skin in (0.005, 0.5):
        cfg = RunConfig.build(scale=1, skin=skin)
        sc, _ = build_scene(cfg)
        sc.set_container_motion((0.1, 0, 0), period=1.0, start=0.0, end=1.0)
        sc.run(time=0.3)
        runs.append(sc)
    small, large = runs
    assert small.neighbour_rebuilds > 5 * large.neighbour_rebuilds
    np.testing.assert_array_equal(small.pos, large.pos)
    np.testing.assert_array_equal(small.omega, large.omega)


@pytest.mark.unit
def test_pair_list_grows_when_full(law):
    # a dense random cluster overflows the initial capacity: the scene grows it and goes on
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 3 * D, size=(60, 3))
    sc = Scene(dt=1e-5, gravity=(0, 0, 0), contact=law, skin=2 * D)
    sc.add_spheres(pos, radius=RADIUS, mass=MASS)
    sc.run(steps=1)
    n_pairs = sc.n_pairs
    expected = sum(1 for i in range(60) for j in range(i + 1, 60)
                   if np.linalg.norm(pos[i] - pos[j]) < D + 2 * D)
    assert n_pairs == expected


@pytest.mark.unit
def test_removed_spheres_leave_the_lists(law):
    sc = Scene(dt=1e-5, gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0, 0, 0], [D - 1e-6, 0, 0], [2 * D - 2e-6, 0, 0]], radius=RADIUS, mass=MASS)
    sc.run(steps=10)
    sc.remove([1])
    sc.run(steps=10)
    assert list(sc.ids) == [0, 2]
    assert len(sc.contacts()) == 0
    assert sc.removed_reason[1] == L.REMOVED_BY_USER
    assert math.isfinite(sc.kinetic_energy())


@pytest.mark.unit
def test_deep_penetration_pushes_out_through_the_nearest_face(law):
    sc = Scene(dt=1e-6, gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0.0, 0.0, 0.0095]], radius=RADIUS, mass=MASS)  # centre inside, near the top face
    sc.add_plate((-0.05, -0.05, -0.05), (0.05, 0.05, 0.01))
    sc.run(steps=1)
    c = sc.contacts()
    assert sc.vel[0, 2] > 0 and abs(sc.vel[0, 0]) < 1e-12 and abs(sc.vel[0, 1]) < 1e-12
    assert len(c) == 1 and c.overlap[0] == pytest.approx(RADIUS + 0.0005, abs=1e-6)
    np.testing.assert_array_equal(c.normal[0], [0.0, 0.0, 1.0])


@pytest.mark.unit
@needs_jit("uncompiled, prange runs as range and the threaded build is the serial code (17 s in Python)")
def test_threaded_step_gives_the_same_bits_as_the_serial_one():
    """The threaded passes (engine.passes) sum every sphere's forces in the serial loop's order with
    the same operations: the serial step and the threaded one on 1 and 2 threads must agree bit for
    bit, through rebuilds, a removal from Python, an extraction (removed by the sphere pass itself:
    a threaded pass once lost that write) and the sliding that follows, springs and all."""
    from tiltdem.protocol.experiment import build_scene

    cfg = RunConfig.build(scale=1, theta=30.0)
    runs = {}
    for name, threads, split in (("serial", 1, False), ("split1", 1, True), ("split2", 2, True)):
        scene, _ = build_scene(cfg)
        scene.set_threads(threads, threaded_passes=split)
        scene.run(steps=1000)
        scene.remove([5])
        scene.impose_velocity([40], (0.0, 0.0, 0.5), remove_above=1.2 * RADIUS)  # an extraction (gone in 200 steps)
        scene.run(steps=500)
        assert scene.removed_reason[40] == L.EXTRACTED and scene.removed_step[40] > 1000  # the pass removed it
        runs[name] = (scene.pos.copy(), scene.vel.copy(), scene.omega.copy(), scene.force.copy(),
                      scene.active.copy(), scene.removed_step.copy(), scene.removed_reason.copy(),
                      scene.pairs.shear[: scene.n_pairs].copy(), scene.walls.floor_shear.copy(),
                      scene.walls.plate_shear.copy())
        assert scene.kinetic_energy() > 1e-6  # still moving: a real test of the dynamics
    for other in ("split1", "split2"):
        for a, b in zip(runs["serial"], runs[other]):
            np.testing.assert_array_equal(a, b)


@pytest.mark.unit
def test_threaded_step_names_the_same_unstable_sphere():
    """The first unstable sphere is a min-reduction over the threads: the same sphere as serially."""
    from tiltdem.errors import NumericalInstability
    from tiltdem.protocol.experiment import build_scene

    for threads, split in ((1, False), (2, True)):
        scene, _ = build_scene(RunConfig.build(scale=1))
        scene.set_threads(threads, threaded_passes=split)
        scene.vel[40:80, 0] = 60.0  # above vmax = 50 m/s
        with pytest.raises(NumericalInstability) as err:
            scene.run(steps=5)
        assert (err.value.sphere, err.value.step) == (40, 1)


@pytest.mark.unit
def test_state_leaves_out_the_scratch_and_resizes_it_on_load():
    """Checkpoints hold the scene, not the passes' scratch (rebuilt by the loop); a loaded state with
    a larger pair capacity gets scratch of that capacity and continues bit for bit, threaded too (a
    state saved serially, loaded on two threads). A state with an unknown or a missing array, or an
    array of the wrong shape, is refused with its name."""
    from tiltdem.engine import state as S
    from tiltdem.protocol.experiment import build_scene

    cfg = RunConfig.build(scale=1)
    a, _ = build_scene(cfg)
    a.run(steps=200)
    a._grow_pairs(5000)
    state = a.state()
    assert set(state) == {f"{b}.{f}" for b, fields in S.SAVED.items() for f in fields} | {"skin_default"}
    assert not any(k.startswith("scratch.") or k == "params.threaded" for k in state)
    b, _ = build_scene(cfg)
    with pytest.raises(ValueError, match="pf"):
        b.load_state({**state, "pf": np.zeros(3)})
    with pytest.raises(ValueError, match="spheres.vel"):
        b.load_state({k: v for k, v in state.items() if k != "spheres.vel"})
    with pytest.raises(ValueError, match="spheres.pos"):
        b.load_state({**state, "spheres.pos": state["spheres.pos"][:-1]})
    b.load_state(state)
    assert b.scratch.slot.shape[0] == b.pairs.i.shape[0] == a.pairs.i.shape[0]
    assert b.scratch.contrib.shape[0] == 2 * b.scratch.slot.shape[0] and b.book.e_pair.shape[0] == b.pairs.i.shape[0]
    for scene in (a, b):
        scene.set_threads(2)
        scene.remove([3])
        scene.run(steps=300)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.pairs.shear, b.pairs.shear)


@pytest.mark.unit
def test_contacts_after_a_removal_keep_the_last_steps_forces(law):
    """A removal flags a rebuild; Scene.contacts rebuilds the lists for the current positions, and
    must still report the forces of the last step (they were zeroed by the rebuild until the next
    step: the remaining pair showed 0 N). Exact: the same numbers, carried over."""
    from tiltdem import Scene

    sc = Scene(dt=1e-6, gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0, 0, 0], [0.039, 0, 0], [0.078, 0, 0]], radius=0.02, mass=2.93e-3)  # 1 mm overlaps
    sc.run(steps=1)
    before = sc.contacts()
    assert len(before) == 2 and (before.fn > 1.0).all()
    sc.remove(2)
    after = sc.contacts()
    assert len(after) == 1 and (after.id1[0], after.id2[0]) == (0, 1)
    assert after.fn[0] == before.fn[0] and (after.ft[0] == before.ft[0]).all()


@pytest.mark.unit
def test_a_pair_list_overflow_keeps_the_callbacks_on_their_grid(law):
    """A 5 x 5 grid of spheres 1.5 d apart contracts onto itself; the pair list, allocated for 16
    pairs, overflows part way through a chunk. Scene.run grows it and finishes that chunk, so the
    callback still comes every `chunk` steps (before, the rest of the run was off the grid and the
    experiment's frames and trace flushes, which fire on it, stopped)."""
    from tiltdem import Scene

    d = 0.04
    grid = np.array([[1.5 * d * i, 1.5 * d * j, 0.0] for i in range(5) for j in range(5)])
    centre = grid.mean(axis=0)
    sc = Scene(dt=1e-5, gravity=(0, 0, 0), contact=law)
    sc.add_spheres(grid, radius=d / 2, mass=2.93e-3, velocities=-(grid - centre) * 10.0)  # 0.85 m/s at the corners
    from tiltdem.engine import state as S

    sc.pairs = S.new_pairs(16)  # shrink the list (engine internals, for this test only): 16 rows
    sc._new_scratch()
    seen = []
    sc.run(steps=6000, chunk=100, callback=lambda s: seen.append(s.step) and False)
    assert sc.pairs.i.shape[0] > 16, "the list never overflowed: no test"
    assert seen == list(range(100, 6001, 100))


@pytest.mark.unit
def test_scene_trace_every_records_without_enable_trace(law):
    """Scene(trace_every=k) records a trace row every k steps (it recorded nothing unless
    enable_trace was called too): time, kinetic energy (conserved in free flight), active count."""
    from tiltdem import Scene

    sc = Scene(dt=1e-5, gravity=(0, 0, 0), contact=law, trace_every=10)
    sc.add_spheres([[0, 0, 0], [0.1, 0, 0]], radius=0.02, mass=2.93e-3, velocities=[[1.0, 0, 0], [0, 0, 0]])
    sc.run(steps=100)
    rows = sc.trace_rows()
    assert rows.shape[0] == 10
    np.testing.assert_allclose(rows[:, 0], np.arange(1, 11) * 10 * 1e-5, rtol=1e-12)
    np.testing.assert_allclose(rows[:, 1], 0.5 * 2.93e-3 * 1.0, rtol=1e-12)
    assert (rows[:, 2] == 2).all()


@pytest.mark.parametrize("bad, name", [(dict(dt=-1.0), "dt"), (dict(dt=float("nan")), "dt"), (dict(cundall=1.0), "cundall"),
                                       (dict(gravity=(0.0, 9.8)), "gravity"), (dict(vmax=0.0), "vmax"),
                                       (dict(threads=0), "threads"), (dict(skin=-0.1), "skin")])
@pytest.mark.unit
def test_scene_refuses_bad_arguments_by_name(law, bad, name):
    """Scene is the checked public wrapper of the kernels: a bad argument is refused with its name
    (Scene(dt=-1) ran before, and blew up or stood still)."""
    args = dict(dt=1e-5, gravity=(0.0, 0.0, -9.8), contact=law) | bad
    with pytest.raises(ValueError, match=f"^{name} = "):
        Scene(**args)
    sc = Scene(dt=1e-5, gravity=(0.0, 0.0, -9.8), contact=law)
    with pytest.raises(ValueError, match="^dt = "):
        sc.dt = 0.0
    assert sc.dt == 1e-5


@pytest.mark.unit
def test_scene_refuses_a_bad_container_motion(law):
    sc = Scene(dt=1e-5, gravity=(0.0, 0.0, -9.8), contact=law)
    with pytest.raises(ValueError, match="^period = "):
        sc.set_container_motion((0.1, 0.0, 0.0), period=-1.0)
    with pytest.raises(ValueError, match="^end = "):
        sc.set_container_motion((0.1, 0.0, 0.0), period=1.0, start=2.0, end=1.0)
    with pytest.raises(ValueError, match="^amplitude = "):
        sc.set_container_motion((0.1, float("inf"), 0.0))
    with pytest.raises(ValueError, match="^removal box = "):
        sc.set_removal_box(1.0, 0.0, 0.0, 1.0)
