"""The compiled time loop: many steps with no Python in between.

One step, in YADE's order: (rebuild the neighbour lists if some sphere moved more than skin/2),
reset forces, contact forces (pairs, then plates and floor), leapfrog, remove spheres (an extracted
sphere above its removal height, a sphere that left the removal box), move the container, record
the trace. The contact forces, leapfrog and removal are the two passes of ``engine.passes``
(serial, or threaded with ``counters[C_SPLIT]``: the same bits). The loop stops early on a
numerical blow-up or when the pair list needs more room; the counters say where it stopped, so the
caller can grow the arrays and call again.

Array layout (all owned by ``engine.scene.Scene``):

* ``counters`` (int64): see the ``C_*`` indices below.
* ``fparams`` (float64): dt [s], skin [m], Cundall lambda, vmax [m/s].
* ``motion`` (float64): container velocity amplitude (3) [m/s], period [s] (0 = constant velocity),
  start [s], end [s], floor moves with the container (0/1).
* ``kill_box`` (float64): xmin, xmax, ymin, ymax [m], enabled (0/1).
* ``trace`` (float64, (capacity, 3 + energy.N_COLUMNS)): time [s], kinetic energy [J], active
  spheres, then the energy balance's terms (``energy.COLUMNS``; NaN unless the scene tracks energy).
* ``energy`` (float64): the energy balance's accumulators (``engine.energy``, the ``E_*`` indices),
  filled when ``counters[C_ENERGY]`` is set; ``e_pair``, ``e_sphere``, ``e_wall``, ``vbar``: its scratch.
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
from .passes import build_adjacency, build_candidate_start, pair_forces_split, sphere_pass_serial, sphere_pass_threaded
from .removal import EXTRACTED, KEPT, MIGRATED, REMOVED_BY_USER  # noqa: F401 (re-exported)

# counters
(C_STEP, C_NPAIRS, C_NCAND, C_REBUILD, C_NREBUILDS, C_STATUS, C_BAD, C_TRACE_N, C_TRACE_EVERY, C_HAS_FLOOR, C_SPLIT,
 C_ENERGY) = range(12)
N_COUNTERS = 12
# trace columns (engine.columns): t, E_kinetic, N_active, then the energy terms
N_TRACE = len(TRACE_COLUMNS)
# fparams
F_DT, F_SKIN, F_CUNDALL, F_VMAX = range(4)
N_FPARAMS = 4
# status codes
OK, UNSTABLE, PAIRS_FULL = 0, 1, 2


@njit(**KERNEL)
def container_velocity(t, motion, out):
    """Container velocity [m/s] at time t into ``out`` (3)."""
    if motion[4] <= t < motion[5]:
        s = 1.0 if motion[3] == 0.0 else math.sin(2.0 * math.pi * (t - motion[4]) / motion[3])
        for k in range(3):
            out[k] = motion[k] * s
    else:
        for k in range(3):
            out[k] = 0.0


@njit(**KERNEL)
def wall_velocities(t, dt, motion, box_moves, wall_v):
    """The walls' velocities [m/s] for the energy terms of the step at time t: row 0 the floor, row
    1 + p plate p; columns 0-2 for the normal parts, (v(t - dt) + v(t))/2, columns 3-5 for the
    tangential ones, (v(t) + v(t + dt))/2. A wall moves by dt v(t) after the step's forces, so the
    overlap at step n sees the wall where v(t - dt) put it and the tangential spring, incremented
    with v(t), where v(t) will put it: these are the mid-step velocities of either, which make the
    springs' works match their energies as the spheres' vb do."""
    before = np.zeros(3)
    now = np.zeros(3)
    after = np.zeros(3)
    container_velocity(t - dt, motion, before)
    container_velocity(t, motion, now)
    container_velocity(t + dt, motion, after)
    for r in range(wall_v.shape[0]):
        moves = (motion[6] != 0.0) if r == 0 else (box_moves[r - 1] != 0)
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
def rebuild(pos, radius, active, pos_at_build, skin,
            pair_i, pair_j, pair_shear, pair_normal, pair_fn, pair_ft, tmp_i, tmp_j, tmp_shear, tmp_normal,
            box_lo, box_hi, cand_s, cand_p, counters):
    """Rebuild the pair and plate lists, carrying tangential history. Returns False if pairs overflow."""
    n_new = build_pair_list(pos, radius, active, skin, tmp_i, tmp_j)
    if n_new < 0:  # the lists are left as they were
        return False, -n_new
    n_old = counters[C_NPAIRS]
    carry_history(pair_i, pair_j, pair_shear, pair_normal, n_old, tmp_i, tmp_j, tmp_shear, tmp_normal, n_new)
    for k in range(n_new):
        pair_i[k] = tmp_i[k]
        pair_j[k] = tmp_j[k]
        for q in range(3):
            pair_shear[k, q] = tmp_shear[k, q]
            pair_normal[k, q] = tmp_normal[k, q]
            pair_ft[k, q] = 0.0
        pair_fn[k] = 0.0
    counters[C_NPAIRS] = n_new
    counters[C_NCAND] = build_plate_candidates(pos, radius, active, box_lo, box_hi, skin, cand_s, cand_p)
    for i in range(pos.shape[0]):
        for q in range(3):
            pos_at_build[i, q] = pos[i, q]
    counters[C_REBUILD] = 0
    counters[C_NREBUILDS] += 1
    return True, n_new


@njit(**KERNEL)
def run_steps(n_steps, counters, fparams, coef, gravity, motion, kill_box,
              pos, vel, omega, radius, mass, inertia, active, imposed, remove_above,
              removed_step, removed_reason, force, torque, pos_at_build,
              pair_i, pair_j, pair_shear, pair_normal, pair_fn, pair_ft,
              tmp_i, tmp_j, tmp_shear, tmp_normal,
              floor_z, floor_shear, floor_fn, floor_ft,
              box_lo, box_hi, box_moves, box_disp, plate_shear, plate_normal, plate_fn, plate_ft,
              cand_s, cand_p, trace, adj_start, slot, cand_start, contrib, energy, e_pair, e_sphere, e_wall, vbar):
    """Advance the scene by ``n_steps`` steps. Returns the number of steps done.

    With ``counters[C_SPLIT]`` set, the passes run threaded (``engine.passes``: the same bits as the
    serial step, for any number of threads). With ``counters[C_ENERGY]`` set, the passes' energy
    builds also fill the energy balance (``engine.energy``); the trajectory is the same either way."""
    dt = fparams[F_DT]
    skin = fparams[F_SKIN]
    cundall = fparams[F_CUNDALL]
    vmax = fparams[F_VMAX]
    n = pos.shape[0]
    n_boxes = box_lo.shape[0]
    vc = np.zeros(3)
    floor_vel = np.zeros(3)
    box_vel = np.zeros((max(n_boxes, 1), 3))
    wall_v = np.zeros((n_boxes + 1, 6))  # the walls' velocities for the energy terms (engine.energy)
    half_skin2 = (0.5 * skin) ** 2
    counters[C_STATUS] = OK
    split = counters[C_SPLIT] != 0
    track = counters[C_ENERGY] != 0
    has_floor = counters[C_HAS_FLOOR] != 0
    # the lists may have been rebuilt outside the loop (Scene.refresh_neighbours)
    build_candidate_start(n, cand_s, counters[C_NCAND], cand_start)
    if split:
        build_adjacency(n, pair_i, pair_j, counters[C_NPAIRS], adj_start, slot)
    for s in range(n_steps):
        step = counters[C_STEP]
        t = step * dt
        if counters[C_REBUILD] != 0:
            ok, needed = rebuild(pos, radius, active, pos_at_build, skin,
                                 pair_i, pair_j, pair_shear, pair_normal, pair_fn, pair_ft,
                                 tmp_i, tmp_j, tmp_shear, tmp_normal, box_lo, box_hi, cand_s, cand_p, counters)
            if not ok:
                counters[C_STATUS] = PAIRS_FULL
                counters[C_BAD] = needed
                return s
            for p in range(n_boxes):
                for q in range(3):
                    box_disp[p, q] = 0.0
            build_candidate_start(n, cand_s, counters[C_NCAND], cand_start)
            if split:
                build_adjacency(n, pair_i, pair_j, counters[C_NPAIRS], adj_start, slot)
        container_velocity(t, motion, vc)
        for q in range(3):
            floor_vel[q] = vc[q] if motion[6] != 0.0 else 0.0
        for p in range(n_boxes):
            for q in range(3):
                box_vel[p, q] = vc[q] if box_moves[p] else 0.0
        # the sphere pass's arguments after (n, gather), the same for both builds
        sphere_args = (adj_start, contrib, cand_start, cand_p, box_lo, box_hi, box_vel, plate_shear, plate_normal,
                       plate_fn, plate_ft, has_floor, floor_z[0], floor_vel, floor_shear, floor_fn, floor_ft, pos, vel,
                       omega, radius, mass, inertia, active, imposed, force, torque, gravity, coef, dt, cundall, vmax,
                       pos_at_build, remove_above, kill_box, removed_step, removed_reason, step + 1)
        n_pairs = counters[C_NPAIRS]
        # the energy pass's arguments (engine.energy), the same for both builds
        if track:
            wall_velocities(t, dt, motion, box_moves, wall_v)
        energy_args = (n, e_sphere, e_wall, vbar, vel, omega, radius, mass, inertia, imposed, force, torque, gravity,
                       coef, dt, cundall, wall_v, floor_fn, floor_shear, floor_ft, plate_normal, plate_fn, plate_shear,
                       plate_ft)
        if not split:  # serial: the pairs add straight into force, torque
            for i in range(n):
                for q in range(3):
                    force[i, q] = 0.0
                    torque[i, q] = 0.0
            if not track:
                pair_forces(pos, vel, omega, radius, force, torque,
                            pair_i, pair_j, n_pairs, pair_shear, pair_normal, pair_fn, pair_ft, coef, dt)
                bad, max_disp2, removed = sphere_pass_serial(n, False, *sphere_args)
            else:
                pair_forces(pos, vel, omega, radius, force, torque,
                            pair_i, pair_j, n_pairs, pair_shear, pair_normal, pair_fn, pair_ft, coef, dt, e_pair)
                bad, max_disp2, removed = sphere_pass_serial(n, False, *sphere_args, e_sphere, e_wall, vbar)
                EN.sphere_energy_serial(*energy_args)
                EN.pair_energy_serial(n_pairs, pair_i, pair_j, pair_normal, pair_fn, pair_shear, pair_ft, radius, vbar,
                                      coef[0, 0], dt, e_pair)
        else:  # threaded: pairs into their spheres' slots, then every sphere sums its own
            if not track:
                pair_forces_split(pos, vel, omega, radius, pair_i, pair_j, n_pairs, pair_shear, pair_normal,
                                  pair_fn, pair_ft, coef, dt, slot, contrib)
                bad, max_disp2, removed = sphere_pass_threaded(n, True, *sphere_args)
            else:
                pair_forces_split(pos, vel, omega, radius, pair_i, pair_j, n_pairs, pair_shear, pair_normal,
                                  pair_fn, pair_ft, coef, dt, slot, contrib, e_pair)
                bad, max_disp2, removed = sphere_pass_threaded(n, True, *sphere_args, e_sphere, e_wall, vbar)
                EN.sphere_energy_threaded(*energy_args)
                EN.pair_energy_threaded(n_pairs, pair_i, pair_j, pair_normal, pair_fn, pair_shear, pair_ft, radius,
                                        vbar, coef[0, 0], dt, e_pair)
        if track:  # serial sums in a fixed order: the same bits on any number of threads
            EN.add_step_energy(energy, e_pair, n_pairs, e_sphere, n)
            if removed:
                EN.removal_energy(energy, step + 1, pos, vel, omega, radius, mass, inertia, active, removed_step,
                                  gravity, dt, coef, pair_i, pair_j, n_pairs, pair_shear, has_floor, floor_z[0],
                                  floor_shear, box_lo, box_hi, plate_shear)
        if bad >= 0:
            counters[C_STATUS] = UNSTABLE
            counters[C_BAD] = bad
            counters[C_STEP] = step + 1
            return s + 1
        floor_z[0] += dt * floor_vel[2]
        max_box2 = 0.0
        for p in range(n_boxes):
            d2 = 0.0
            for q in range(3):
                box_lo[p, q] += dt * box_vel[p, q]
                box_hi[p, q] += dt * box_vel[p, q]
                box_disp[p, q] += dt * box_vel[p, q]
                d2 += box_disp[p, q] ** 2
            if d2 > max_box2:
                max_box2 = d2
        if removed or max_disp2 > half_skin2 or max_box2 > half_skin2:
            counters[C_REBUILD] = 1
        counters[C_STEP] = step + 1
        every = counters[C_TRACE_EVERY]
        if every > 0 and (step + 1) % every == 0:
            m = counters[C_TRACE_N]
            if m < trace.shape[0]:
                trace[m, 0] = (step + 1) * dt
                trace[m, 1] = kinetic_energy(vel, omega, mass, inertia, active)
                na = 0
                for i in range(n):
                    if active[i]:
                        na += 1
                trace[m, 2] = na
                if track:
                    k_t, k_r, e_n, e_t, e_g = EN.state_energy(
                        pos, vel, omega, radius, mass, inertia, active, gravity, dt, coef, pair_i, pair_j,
                        counters[C_NPAIRS], pair_shear, has_floor, floor_z[0], floor_shear, box_lo, box_hi, plate_shear)
                    EN.energy_row(trace[m], 3, energy, k_t, k_r, e_n, e_t, e_g)
                counters[C_TRACE_N] = m + 1
    return n_steps
