"""The compiled time loop: many steps with no Python in between.

One step, in YADE's order: (rebuild the neighbour lists if some sphere moved more than skin/2),
reset forces, contact forces (pairs, then plates and floor), leapfrog, remove spheres (an extracted
sphere above its removal height, a sphere that left the removal box), move the container, record
the trace. The contact forces, leapfrog and removal are the two passes of ``engine.passes``
(serial, or threaded with ``Params.threaded``: the same bits). The loop stops early on a numerical
blow-up or when the pair list needs more room, and says why in its return value, so the caller can
grow the arrays and call again.

The state is the named bundles of ``engine.state`` (owned by ``engine.scene.Scene``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..numerics import KERNEL
from . import energy as EN
from .columns import TRACE_COLUMNS  # noqa: F401 (re-exported)
from .forces import pair_forces
from .neighbors import build_pair_list, build_plate_candidates, carry_history
from .passes import (
    build_adjacency,
    build_candidate_start,
    build_chunks,
    pair_forces_chunked,
    sphere_pass_serial,
    sphere_pass_threaded,
)
from .removal import EXTRACTED, KEPT, MIGRATED, REMOVED_BY_USER  # noqa: F401 (re-exported)
from .sleep import apply_changes, wake_all  # noqa: F401 (wake_all re-exported)
from .state import LAW_SPHERE, MAX_CHUNKS

# why run_steps returned
OK, UNSTABLE, PAIRS_FULL = 0, 1, 2


@njit(**KERNEL)
def container_velocity(t, params, out):
    """Container velocity [m/s] at time t into ``out`` (3)."""
    if params.shake_start <= t < params.shake_end:
        s = 1.0 if params.shake_period == 0.0 else math.sin(
            2.0 * math.pi * (t - params.shake_start) / params.shake_period)
        for k in range(3):
            out[k] = params.shake_amplitude[k] * s
    else:
        for k in range(3):
            out[k] = 0.0


@njit(**KERNEL)
def wall_velocities(t, params, box_moves, wall_v):
    """The walls' velocities [m/s] for the energy terms of the step at time t: row 0 the floor, row
    1 + p plate p; columns 0-2 for the normal parts, (v(t - dt) + v(t))/2, columns 3-5 for the
    tangential ones, (v(t) + v(t + dt))/2. A wall moves by dt v(t) after the step's forces, so the
    overlap at step n sees the wall where v(t - dt) put it and the tangential spring, incremented
    with v(t), where v(t) will put it: these are the mid-step velocities of either, which make the
    springs' works match their energies as the spheres' vb do."""
    dt = params.dt
    before = np.zeros(3)
    now = np.zeros(3)
    after = np.zeros(3)
    container_velocity(t - dt, params, before)
    container_velocity(t, params, now)
    container_velocity(t + dt, params, after)
    for r in range(wall_v.shape[0]):
        moves = params.floor_moves if r == 0 else (box_moves[r - 1] != 0)
        for q in range(3):
            wall_v[r, q] = 0.5 * (before[q] + now[q]) if moves else 0.0
            wall_v[r, 3 + q] = 0.5 * (now[q] + after[q]) if moves else 0.0


@njit(**KERNEL)
def kinetic_energy(vel, omega, mass, inertia, active):
    """Translational plus rotational kinetic energy [J] of the active spheres."""
    e = 0.0
    for i in range(vel.shape[0]):
        if active[i]:
            e += 0.5 * mass[i] * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
            e += 0.5 * inertia[i] * (omega[i, 0] ** 2 + omega[i, 1] ** 2 + omega[i, 2] ** 2)
    return e


@njit(**KERNEL)
def rebuild(spheres, pairs, walls, skin, counts, scratch):
    """Rebuild the pair and plate lists, carrying every pair's history (spring, normal and last
    forces). Returns (True, pairs) or, when the pairs do not fit, (False, pairs needed) with the
    lists left as they were."""
    pos = spheres.pos
    n_new = build_pair_list(pos, spheres.radius, spheres.active, skin, scratch.tmp_i, scratch.tmp_j)
    if n_new < 0:
        return False, -n_new
    carry_history(pairs, counts.n_pairs[0], scratch, n_new)
    for k in range(n_new):
        pairs.i[k] = scratch.tmp_i[k]
        pairs.j[k] = scratch.tmp_j[k]
        for q in range(3):
            pairs.shear[k, q] = scratch.tmp_shear[k, q]
            pairs.normal[k, q] = scratch.tmp_normal[k, q]
            pairs.ft[k, q] = scratch.tmp_ft[k, q]
        pairs.fn[k] = scratch.tmp_fn[k]
    counts.n_pairs[0] = n_new
    counts.n_cand[0] = build_plate_candidates(pos, spheres.radius, spheres.active, walls.box_lo, walls.box_hi, skin,
                                              walls.cand_s, walls.cand_p)
    for i in range(pos.shape[0]):
        for q in range(3):
            spheres.pos_at_build[i, q] = pos[i, q]
    for p in range(walls.box_disp.shape[0]):
        for q in range(3):
            walls.box_disp[p, q] = 0.0
    counts.rebuild[0] = 0
    counts.n_rebuilds[0] += 1
    return True, n_new


@njit(**KERNEL)
def run_steps(n_steps, params, counts, spheres, pairs, walls, scratch, book, trace, sleep, n_chunks):
    """Advance the scene by ``n_steps`` steps. Returns (steps done, why, detail): why is OK,
    UNSTABLE (detail: the first sphere too fast or not finite) or PAIRS_FULL (detail: the pairs the
    list needs; the step was not done).

    With ``params.threaded`` the passes run threaded (``engine.passes``: the same bits as the
    serial step, for any number of threads), the pair list cut into ``n_chunks`` chunks (one per
    thread). With ``params.track_energy`` the passes' energy builds also fill the energy balance
    (``engine.energy``); the trajectory is the same either way. With ``params.sleeping`` spheres at
    rest sleep (``engine.sleep``; not with the energy balance), except while the container moves, when all are awake."""
    dt = params.dt
    pos, vel, omega, active = spheres.pos, spheres.vel, spheres.omega, spheres.active
    force, torque = spheres.force, spheres.torque
    n = pos.shape[0]
    n_boxes = walls.box_lo.shape[0]
    vc = np.zeros(3)
    floor_vel = np.zeros(3)
    box_vel = np.zeros((max(n_boxes, 1), 3))
    wall_v = np.zeros((n_boxes + 1, 6))  # the walls' velocities for the energy terms (engine.energy)
    half_skin2 = (0.5 * params.skin) ** 2
    threaded = params.threaded
    track = params.track_energy
    sleeping = params.sleeping
    # the lists may have been rebuilt outside the loop (Scene.refresh_neighbours)
    build_candidate_start(n, walls.cand_s, counts.n_cand[0], scratch.cand_start)
    n_chunks = min(max(n_chunks, 1), MAX_CHUNKS)  # the threaded pair pass's chunks: the bits do not depend on it
    if threaded or sleeping:
        build_adjacency(n, pairs.i, pairs.j, counts.n_pairs[0], scratch.adj_start, scratch.slot, scratch.adj_pair)
    if threaded:
        build_chunks(n, pairs.i, pairs.j, counts.n_pairs[0], n_chunks, scratch.chunk_start, scratch.chunk_of,
                     scratch.owned_start, scratch.owned)
    for s in range(n_steps):
        step = counts.step[0]
        t = step * dt
        if counts.rebuild[0] != 0:
            ok, needed = rebuild(spheres, pairs, walls, params.skin, counts, scratch)
            if not ok:
                return s, PAIRS_FULL, needed
            build_candidate_start(n, walls.cand_s, counts.n_cand[0], scratch.cand_start)
            if threaded or sleeping:
                build_adjacency(n, pairs.i, pairs.j, counts.n_pairs[0], scratch.adj_start, scratch.slot,
                                scratch.adj_pair)
            if threaded:
                build_chunks(n, pairs.i, pairs.j, counts.n_pairs[0], n_chunks, scratch.chunk_start, scratch.chunk_of,
                             scratch.owned_start, scratch.owned)
        container_velocity(t, params, vc)
        for q in range(3):
            floor_vel[q] = vc[q] if params.floor_moves else 0.0
        for p in range(n_boxes):
            for q in range(3):
                box_vel[p, q] = vc[q] if walls.box_moves[p] else 0.0
        n_pairs = counts.n_pairs[0]
        if track:
            wall_velocities(t, params, walls.box_moves, wall_v)
        kn_sphere = params.coef[LAW_SPHERE, 0]
        changes = 0
        moving = False
        if sleeping:
            moving = params.shake_start <= t < params.shake_end  # the container moves: nobody sleeps
            if moving and counts.n_asleep[0] > 0:
                wake_all(sleep, counts)
        if not threaded:  # serial: the pairs add straight into force, torque
            for i in range(n):
                for q in range(3):
                    force[i, q] = 0.0
                    torque[i, q] = 0.0
            if sleeping:
                pair_forces(spheres, pairs, n_pairs, params.coef, dt, None, sleep.asleep)
                bad, max_disp2, removed, integrated, changes = sphere_pass_serial(
                    n, False, spheres, walls, params, scratch, box_vel, floor_vel, step + 1, None, None, None, sleep,
                    not moving)
            elif not track:
                pair_forces(spheres, pairs, n_pairs, params.coef, dt)
                bad, max_disp2, removed, integrated, _ = sphere_pass_serial(n, False, spheres, walls, params, scratch,
                                                                            box_vel, floor_vel, step + 1)
            else:
                pair_forces(spheres, pairs, n_pairs, params.coef, dt, book.e_pair)
                bad, max_disp2, removed, integrated, _ = sphere_pass_serial(n, False, spheres, walls, params, scratch,
                                                                            box_vel, floor_vel, step + 1, book.e_sphere,
                                                                            book.e_wall, book.vbar)
                EN.sphere_energy_serial(n, book, spheres, walls, params, wall_v)
                EN.pair_energy_serial(n_pairs, pairs, spheres.radius, book, kn_sphere, dt)
        else:  # threaded: each chunk of pairs into its own spheres, the border spheres' shares into slots
            if sleeping:
                pair_forces_chunked(spheres, pairs, n_pairs, params.coef, dt, scratch, n_chunks, None, sleep.asleep)
                bad, max_disp2, removed, integrated, changes = sphere_pass_threaded(
                    n, True, spheres, walls, params, scratch, box_vel, floor_vel, step + 1, None, None, None, sleep,
                    not moving)
            elif not track:
                pair_forces_chunked(spheres, pairs, n_pairs, params.coef, dt, scratch, n_chunks)
                bad, max_disp2, removed, integrated, _ = sphere_pass_threaded(n, True, spheres, walls, params,
                                                                              scratch, box_vel, floor_vel, step + 1)
            else:
                pair_forces_chunked(spheres, pairs, n_pairs, params.coef, dt, scratch, n_chunks, book.e_pair)
                bad, max_disp2, removed, integrated, _ = sphere_pass_threaded(n, True, spheres, walls, params,
                                                                              scratch, box_vel, floor_vel, step + 1,
                                                                              book.e_sphere, book.e_wall, book.vbar)
                EN.sphere_energy_threaded(n, book, spheres, walls, params, wall_v)
                EN.pair_energy_threaded(n_pairs, pairs, spheres.radius, book, kn_sphere, dt)
        counts.sphere_steps[0] += integrated
        if changes > 0:
            apply_changes(n, spheres, pairs, sleep, scratch, counts)
        if track:  # serial sums in a fixed order: the same bits on any number of threads
            EN.add_step_energy(book, n_pairs, n)
            if removed:
                EN.removal_energy(book.acc, step + 1, spheres, pairs, n_pairs, walls, params)
        if bad >= 0:
            counts.step[0] = step + 1
            return s + 1, UNSTABLE, bad
        walls.floor_z[0] += dt * floor_vel[2]
        max_box2 = 0.0
        for p in range(n_boxes):
            d2 = 0.0
            for q in range(3):
                walls.box_lo[p, q] += dt * box_vel[p, q]
                walls.box_hi[p, q] += dt * box_vel[p, q]
                walls.box_disp[p, q] += dt * box_vel[p, q]
                d2 += walls.box_disp[p, q] ** 2
            if d2 > max_box2:
                max_box2 = d2
        if removed or max_disp2 > half_skin2 or max_box2 > half_skin2:
            counts.rebuild[0] = 1
        counts.step[0] = step + 1
        every = params.trace_every
        if every > 0 and (step + 1) % every == 0:
            m = counts.trace_n[0]
            rows = trace.rows
            if m < rows.shape[0]:
                rows[m, 0] = (step + 1) * dt
                rows[m, 1] = kinetic_energy(vel, omega, spheres.mass, spheres.inertia, active)
                na = 0
                for i in range(n):
                    if active[i]:
                        na += 1
                rows[m, 2] = na
                if track:
                    k_t, k_r, e_n, e_t, e_g = EN.state_energy(spheres, pairs, counts.n_pairs[0], walls, params)
                    EN.energy_row(rows[m], 3, book.acc, k_t, k_r, e_n, e_t, e_g)
                counts.trace_n[0] = m + 1
    return n_steps, OK, 0
