"""The compiled step's contact forces against the slow NumPy reference (tests/reference.py).

Random small configurations: spheres with random overlaps, velocities and spins, existing and fresh
contacts (random springs on both sides of the Coulomb cone, previous normals tilted from the
current ones), the floor and two plates (face, edge and corner contacts). Tolerance: 1e-12
relative to the largest force, i.e. round-off of the different operation order.
"""

from __future__ import annotations

import numpy as np
import pytest
import reference
from conftest import RADIUS

from tiltdem.engine import passes
from tiltdem.engine import state as S
from tiltdem.engine.forces import pair_forces
from tiltdem.engine.state import Params

pytestmark = pytest.mark.unit


def random_config(rng, n=7):
    D = 2 * RADIUS
    pos = np.zeros((n, 3))
    pos[0] = (0.0, 0.0, RADIUS)
    for k in range(1, n):  # each new sphere overlaps a random earlier one by up to 0.5 % of d
        base = pos[rng.integers(k)]
        d = rng.normal(size=3)
        d[2] = 0.0
        d /= np.linalg.norm(d)
        pos[k] = base + d * D * (1 - rng.uniform(-0.002, 0.005))
    pos[:, 2] = RADIUS - rng.uniform(-2e-4, 2e-4, size=n)  # some touch the floor, some not
    vel = rng.normal(size=(n, 3)) * 0.05
    omega = rng.normal(size=(n, 3)) * 5.0
    radius = np.full(n, RADIUS)
    return pos, vel, omega, radius


def step_forces(kernel, pos, vel, omega, radius, pi, pj, shear, normal, floor_vel, floor_shear, boxes, plate_shear,
                plate_normal, coef, dt, n_chunks=2):
    """The contact forces and torques [N, N m] of one step, through the engine's passes as the loop
    calls them (``kernel``: "serial" or "threaded", whose pair list is cut into ``n_chunks``); the
    springs are updated in place."""
    n, n_pairs, n_boxes = pos.shape[0], pi.shape[0], len(boxes)
    box_lo, box_hi, box_vel = (np.array([b[q] for b in boxes]) for q in range(3))
    spheres = S.new_spheres(n)._replace(pos=pos, vel=vel, omega=omega, radius=radius, mass=np.ones(n),
                                        inertia=np.ones(n), active=np.ones(n, dtype=np.int8))
    pairs = S.new_pairs(n_pairs)._replace(i=pi, j=pj, shear=shear, normal=normal)
    walls = S.new_walls(n, box_lo, box_hi, np.zeros(n_boxes, dtype=np.int8), 0.0)._replace(
        floor_shear=floor_shear, plate_shear=plate_shear, plate_normal=plate_normal,
        cand_s=np.repeat(np.arange(n), n_boxes), cand_p=np.tile(np.arange(n_boxes), n))  # every (sphere, plate)
    params = Params(dt=dt, skin=0.0, cundall=0.0, vmax=1e9, gravity=np.zeros(3), coef=coef, has_floor=True,
                    floor_moves=True, shake_amplitude=np.zeros(3), shake_period=0.0, shake_start=0.0, shake_end=0.0,
                    kill_box=np.zeros(4), kill_box_on=False, threaded=kernel != "serial", track_energy=False,
                    trace_every=0, sleeping=False, sleep_speed=0.0, sleep_steps=0, sleep_imbalance=0.0,
                    wake_imbalance=0.0)
    scratch = S.new_scratch(n, n_pairs)
    passes.build_candidate_start(n, walls.cand_s, n * n_boxes, scratch.cand_start)
    if kernel == "serial":
        pair_forces(spheres, pairs, n_pairs, coef, dt)
        sphere_pass = passes.sphere_pass_serial
    else:
        passes.build_adjacency(n, pi, pj, n_pairs, scratch.adj_start, scratch.slot, scratch.adj_pair)
        passes.build_chunks(n, pi, pj, n_pairs, n_chunks, scratch.chunk_start, scratch.chunk_of, scratch.owned_start,
                            scratch.owned)
        passes.pair_forces_chunked(spheres, pairs, n_pairs, coef, dt, scratch, n_chunks)
        sphere_pass = passes.sphere_pass_threaded
    moved = spheres._replace(pos=pos.copy(), vel=vel.copy(), omega=omega.copy(), pos_at_build=pos.copy())
    sphere_pass(n, kernel != "serial", moved, walls, params, scratch, box_vel, floor_vel, 1)
    return spheres.force, spheres.torque


@pytest.mark.parametrize("kernel", ["serial", "threaded"])
@pytest.mark.parametrize("seed", range(6))
def test_forces_match_reference(law, seed, kernel):
    rng = np.random.default_rng(seed)
    pos, vel, omega, radius = random_config(rng)
    n = pos.shape[0]
    coef = law.coefficient_table()
    dt = 4e-5
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    pair_state = {}
    shear = np.zeros((len(pairs), 3))
    normal = np.zeros((len(pairs), 3))
    for k, (i, j) in enumerate(pairs):
        d = pos[j] - pos[i]
        if np.linalg.norm(d) <= 2 * RADIUS and rng.random() < 0.7:  # an existing contact
            n_old = d / np.linalg.norm(d) + rng.normal(size=3) * 1e-3
            n_old /= np.linalg.norm(n_old)
            fs = rng.normal(size=3) * 10 ** rng.uniform(-5, -1)
            pair_state[(i, j)] = (fs, n_old)
            shear[k], normal[k] = fs, n_old
    # plates: one whose face the leftmost sphere leans on, one whose corner touches sphere 1
    xmin = pos[:, 0].min()
    boxes = [(np.array([xmin - RADIUS - 0.01, -1.0, 0.0]), np.array([xmin - RADIUS + 1e-4, 1.0, 0.17 * 2 * RADIUS]),
              np.array([0.02, 0.0, 0.0])),
             (pos[1] + np.array([0.6, 0.6, 0.5]) * RADIUS, pos[1] + np.array([3.0, 3.0, 3.0]) * RADIUS, np.zeros(3))]
    for lo, hi, _ in boxes:  # no centre inside a plate (the kernel's deep-penetration fallback)
        assert not np.any(np.all((pos >= lo) & (pos <= hi), axis=1))
    n_boxes = len(boxes)
    plate_state = {}
    plate_shear = np.zeros((n, n_boxes, 3))
    plate_normal = np.zeros((n, n_boxes, 3))
    for i in range(n):
        for p, (lo, hi, _) in enumerate(boxes):
            c = np.clip(pos[i], lo, hi)
            d = pos[i] - c
            if 0 < np.linalg.norm(d) <= RADIUS and rng.random() < 0.5:
                n_old = d / np.linalg.norm(d) + rng.normal(size=3) * 1e-3
                n_old /= np.linalg.norm(n_old)
                fs = rng.normal(size=3) * 1e-3
                plate_state[(i, p)] = (fs, n_old)
                plate_shear[i, p], plate_normal[i, p] = fs, n_old
    floor_state = {}
    floor_shear = np.zeros((n, 3))
    for i in range(n):
        if rng.random() < 0.5:
            floor_state[i] = floor_shear[i] = rng.normal(size=3) * 1e-3
    floor_vel = np.array([0.03, -0.01, 0.0])

    F_ref, T_ref, new_pairs, new_floor, new_plates = reference.forces(
        pos, vel, omega, radius, pairs, pair_state, 0.0, floor_vel, floor_state, boxes, plate_state, coef, dt)
    assert len(new_pairs) >= 4 and len(new_floor) >= 2 and len(new_plates) >= 1  # the cases are exercised

    pi = np.array([p[0] for p in pairs], dtype=np.int64)
    pj = np.array([p[1] for p in pairs], dtype=np.int64)
    force, torque = step_forces(kernel, pos, vel, omega, radius, pi, pj, shear, normal, floor_vel, floor_shear, boxes,
                                plate_shear, plate_normal, coef, dt)

    scale_f = np.abs(F_ref).max()
    scale_t = np.abs(T_ref).max()
    np.testing.assert_allclose(force, F_ref, rtol=0, atol=1e-12 * scale_f)
    np.testing.assert_allclose(torque, T_ref, rtol=0, atol=1e-12 * scale_t)
    for k, key in enumerate(pairs):
        if key in new_pairs:
            np.testing.assert_allclose(shear[k], new_pairs[key][0], rtol=0, atol=1e-12 * scale_f)
        else:
            assert not shear[k].any()  # separated: the spring is erased
    for i, fs in new_floor.items():
        np.testing.assert_allclose(floor_shear[i], fs, rtol=0, atol=1e-12 * scale_f)
    for (i, p), (fs, _) in new_plates.items():
        np.testing.assert_allclose(plate_shear[i, p], fs, rtol=0, atol=1e-12 * scale_f)


@pytest.mark.parametrize("frozen", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_pairs_taken_two_by_two_give_the_bits_of_one_at_a_time(law, seed, frozen):
    """Both pair passes compute two touching pairs' laws together (forces.pair_forces,
    passes.pair_forces_chunked); every stored value and sum must be those of one pair at a time, to
    the bit: the whole list at once against one call per pair (a call that sees a single pair never
    pairs up). With springs and tilted previous normals on the touching pairs, stale contacts on
    separated ones (to be erased), the energy terms, and (``frozen``) a few sleeping spheres."""
    rng = np.random.default_rng(100 + seed)
    pos, vel, omega, radius = random_config(rng, n=9)
    n = pos.shape[0]
    coef = law.coefficient_table()
    dt = 4e-5
    pi, pj = (np.array(ix, dtype=np.int64) for ix in np.triu_indices(n, 1))
    n_pairs = pi.shape[0]
    d = pos[pj] - pos[pi]
    touching = np.linalg.norm(d, axis=1) <= 2 * RADIUS
    assert np.any(touching[:-1] & touching[1:]) and np.any(~touching)  # pairs pair up, and some are apart
    shear = rng.normal(size=(n_pairs, 3)) * 10 ** rng.uniform(-5, -1, size=(n_pairs, 1))  # both sides of the cap
    normal = d / np.linalg.norm(d, axis=1)[:, None] + rng.normal(size=(n_pairs, 3)) * 1e-3
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    fn = np.where(touching, 0.0, 1.0)  # a separated pair with a stale contact is erased
    asleep = np.zeros(n, dtype=np.int8)
    if frozen:
        asleep[rng.choice(n, size=4, replace=False)] = 1
        assert np.any(asleep[pi] & asleep[pj])

    def spheres():
        return S.new_spheres(n)._replace(pos=pos, vel=vel, omega=omega, radius=radius, mass=np.ones(n),
                                         inertia=np.ones(n), active=np.ones(n, dtype=np.int8))

    def pairs():
        return S.new_pairs(n_pairs)._replace(i=pi, j=pj, shear=shear.copy(), normal=normal.copy(), fn=fn.copy())

    sleepers = asleep if frozen else None
    whole, whole_pairs, whole_e = spheres(), pairs(), np.zeros((n_pairs, S.EP_SIZE))
    pair_forces(whole, whole_pairs, n_pairs, coef, dt, None if frozen else whole_e, sleepers)
    single, single_pairs, single_e = spheres(), pairs(), np.zeros((n_pairs, S.EP_SIZE))
    for k in range(n_pairs):
        pair_forces(single, S.Pairs(*(a[k:k + 1] for a in single_pairs)), 1, coef, dt,
                    None if frozen else single_e[k:k + 1], sleepers)
    assert np.array_equal(whole.force, single.force) and np.array_equal(whole.torque, single.torque)
    assert np.array_equal(whole_e, single_e)
    for a, b in zip(whole_pairs, single_pairs):
        assert np.array_equal(a, b)
    if not frozen:
        assert not whole_pairs.shear[~touching].any() and not whole_pairs.fn[~touching].any()  # erased
    # the threaded pass, its list cut into 3 chunks: the same pair state and energy terms to the bit;
    # the spheres its chunks own hold the serial sums to the bit, and the border spheres' slots summed
    # in the sphere pass's order give them (to 1e-15: NumPy's products and sums do not fuse the
    # multiply-adds the kernel fuses; test_threaded_step_gives_the_serial_bits_for_any_chunks checks
    # the sphere pass's own sums to the bit)
    split_spheres, split_pairs, split_e = spheres(), pairs(), np.zeros((n_pairs, S.EP_SIZE))
    split_spheres.force[:] = np.nan  # a chunk must zero its own spheres before it adds to them
    split_spheres.torque[:] = np.nan
    scratch = S.new_scratch(n, n_pairs)
    passes.build_adjacency(n, pi, pj, n_pairs, scratch.adj_start, scratch.slot, scratch.adj_pair)
    passes.build_chunks(n, pi, pj, n_pairs, 3, scratch.chunk_start, scratch.chunk_of, scratch.owned_start, scratch.owned)
    owned = scratch.chunk_of >= 0
    assert owned.any() and not owned.all()  # both kinds of sphere are exercised
    passes.pair_forces_chunked(split_spheres, split_pairs, n_pairs, coef, dt, scratch, 3,
                               None if frozen else split_e, sleepers)
    for a, b in zip(whole_pairs, split_pairs):
        assert np.array_equal(a, b)
    assert np.array_equal(whole_e, split_e)
    assert np.array_equal(split_spheres.force[owned], whole.force[owned])
    assert np.array_equal(split_spheres.torque[owned], whole.torque[owned])
    force = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    for s in np.flatnonzero(~owned):
        for a in range(scratch.adj_start[s], scratch.adj_start[s + 1]):
            force[s] += scratch.contrib[a, 0:3]
            torque[s] += scratch.contrib[a, 3] * scratch.contrib[a, 4:7]
    np.testing.assert_allclose(force[~owned], whole.force[~owned], rtol=0, atol=1e-15 * np.abs(whole.force).max())
    np.testing.assert_allclose(torque[~owned], whole.torque[~owned], rtol=0, atol=1e-15 * np.abs(whole.torque).max())
    if frozen:  # a pair of two sleepers adds nothing and keeps its state
        both = np.flatnonzero(asleep[pi] & asleep[pj])
        assert not scratch.contrib[scratch.slot[both].ravel()].any()
        assert np.array_equal(split_pairs.shear[both], shear[both])


@pytest.mark.parametrize("n_chunks", [1, 2, 3, 7, 64])
def test_threaded_step_gives_the_serial_bits_for_any_chunks(law, n_chunks):
    """The threaded passes (the pair list cut into ``n_chunks``, passes.build_chunks) give the serial
    step's forces, torques and springs to the bit, whatever the cut: its own spheres' sums are taken
    in the chunks, its border spheres' in the sphere pass, both in list order. On 153 pairs of 18
    spheres the cuts give from every sphere owned (1 chunk) to every sphere on a border (64)."""
    rng = np.random.default_rng(7)
    pos, vel, omega, radius = random_config(rng, n=18)
    n = pos.shape[0]
    coef = law.coefficient_table()
    pi, pj = (np.array(ix, dtype=np.int64) for ix in np.triu_indices(n, 1))
    d = pos[pj] - pos[pi]
    shear = rng.normal(size=(pi.shape[0], 3)) * 10 ** rng.uniform(-5, -1, size=(pi.shape[0], 1))
    normal = d / np.linalg.norm(d, axis=1)[:, None]
    xmin = pos[:, 0].min()
    boxes = [(np.array([xmin - RADIUS - 0.01, -1.0, 0.0]), np.array([xmin - RADIUS + 1e-4, 1.0, 0.17 * 2 * RADIUS]),
              np.array([0.02, 0.0, 0.0]))]
    floor_shear = rng.normal(size=(n, 3)) * 1e-3
    plate_shear = rng.normal(size=(n, 1, 3)) * 1e-3
    out = {}
    for kernel in ("serial", "threaded"):
        springs = [shear.copy(), normal.copy(), floor_shear.copy(), plate_shear.copy(), np.zeros((n, 1, 3))]
        force, torque = step_forces(kernel, pos, vel, omega, radius, pi, pj, springs[0], springs[1],
                                    np.array([0.03, -0.01, 0.0]), springs[2], boxes, springs[3], springs[4], coef, 4e-5,
                                    n_chunks)
        out[kernel] = (force.copy(), torque.copy(), *springs)
    assert np.abs(out["serial"][0]).max() > 0
    for a, b in zip(out["serial"], out["threaded"]):
        assert np.array_equal(a, b)
