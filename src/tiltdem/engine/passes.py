"""The two passes of a time step. Each is a loop whose iterations write disjoint memory, so that it
can run on threads and still give the same bits as on one.

1. Pair pass, over the pairs of the Verlet list. Serial: ``forces.pair_forces`` adds every pair
   straight into force and torque, in list order. Threaded: ``pair_forces_chunked`` splits the list
   into one chunk per thread (``build_chunks``). A sphere whose pairs all lie in one chunk (almost
   all: the list is sorted by sphere, and spheres are numbered row by row) is that chunk's, which
   adds its pairs straight in, as the serial loop does. A border sphere, with pairs in two chunks,
   gets each pair's share in a slot (``slot[k]``, from ``build_adjacency``): force (3), lever arm a
   and n x F (3), so that the torque is a (n x F) as in the serial loop.
2. Sphere pass (``sphere_pass_serial``/``sphere_pass_threaded``, over the spheres): a threaded
   step first sums each border sphere's slots in ascending pair order (the serial loop's order);
   then every sphere gets its plates in ascending order (``cand_start``, from
   ``build_candidate_start``) and the floor, the leapfrog (``integrate.leapfrog_sphere``) and the
   removal check (``removal.removal_reason``).

Every sphere's sums are taken in the same order with the same operations (even the same fused
multiply-adds) on either path, so a run gives the same bits for any ``threads`` and any number of
chunks (tested). The reductions (largest displacement, first unstable sphere, any removal) are a
max, a min and a count, which do not depend on the order. Only the kinetic-energy trace, a float
sum, stays serial.

With the energy balance (``engine.energy``) both passes also store what its passes after the
leapfrog need (overlaps, slip losses, v(n-1/2)); without it they compile to their code without.

The sphere pass is one source built twice (``numerics.serial_and_threaded``): the serial build
starts no threading layer (``threads = 1``, the default), the threaded one runs on Numba's threads.
Both pair passes take the pairs two by two and compute two touching pairs' laws together, before
storing either (docs/performance.md: the CPU overlaps the two chains of dependent operations; 10 %
on the settled monolayer).
"""

from __future__ import annotations

from numba import njit, prange

from ..numerics import KERNEL, serial_and_threaded
from .forces import (
    CN,
    CT,
    EP_DELTA,
    EP_SLIP,
    KN,
    KT,
    MU,
    add_load,
    erase_pair,
    floor_law,
    law_of_pair,
    pair_gap,
    pair_state_and_load,
    plate_geometry,
    spring_energy,
    wall_law,
)
from .integrate import leapfrog_sphere
from .removal import KEPT, removal_reason
from .sleep import FALL_ASLEEP, WAKE, imbalance2
from .state import ES_SIZE, SLOT_SIZE

PARALLEL = dict(KERNEL, parallel=True)

# slot layout: force on the sphere (3), lever arm a, n x F (3); torque = a (n x F)
S_F, S_A, S_C = 0, 3, 4  # state.SLOT_SIZE = 7 numbers per slot
# per-sphere energy slots of a step (engine.energy), J: the sphere's wall contacts' elastic works,
# dashpots and slip, the shake's work on them, the constraint's work (imposed), Cundall's loss
# (engine.energy's sphere pass fills them); this pass writes ES_D_SLIDE, the floor's overlap
# ES_FLOOR_DELTA (-1: no contact) and ES_SEEN = 1 for a sphere it advanced
ES_W_EL_N, ES_D_N, ES_W_EL_T, ES_D_T, ES_D_SLIDE, ES_W_SHAKE, ES_W_EXTR, ES_D_CUNDALL, ES_FLOOR_DELTA, ES_SEEN = range(10)


@njit(**KERNEL)
def build_adjacency(n, pair_i, pair_j, n_pairs, adj_start, slot, adj_pair):
    """Sphere s's slots are adj_start[s]:adj_start[s+1], in ascending pair order; pair k writes to
    slot[k, 0] (its sphere i) and slot[k, 1] (its sphere j); adj_pair[a] is the pair of slot a."""
    for s in range(n + 1):
        adj_start[s] = 0
    for k in range(n_pairs):
        adj_start[pair_i[k] + 1] += 1
        adj_start[pair_j[k] + 1] += 1
    for s in range(n):
        adj_start[s + 1] += adj_start[s]
    fill = adj_start[:n].copy()
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        slot[k, 0] = fill[i]
        adj_pair[fill[i]] = k
        fill[i] += 1
        slot[k, 1] = fill[j]
        adj_pair[fill[j]] = k
        fill[j] += 1


@njit(**KERNEL)
def count_starts(keys, m, n_keys, start):
    """Where each key's run begins in keys[:m] sorted by key (0 <= key < n_keys; a negative key is
    left out): key v's entries are start[v]:start[v + 1] of that sorted list."""
    for v in range(n_keys + 1):
        start[v] = 0
    for a in range(m):
        if keys[a] >= 0:
            start[keys[a] + 1] += 1
    for v in range(n_keys):
        start[v + 1] += start[v]


@njit(**KERNEL)
def build_candidate_start(n, cand_s, n_cand, cand_start):
    """Sphere s's plate candidates are cand_start[s]:cand_start[s+1] (the list is sphere-major)."""
    count_starts(cand_s, n_cand, n, cand_start)


@njit(**KERNEL)
def build_chunks(n, pair_i, pair_j, n_pairs, n_chunks, chunk_start, chunk_of, owned_start, owned):
    """Split the first ``n_pairs`` pairs into ``n_chunks`` chunks of about equal length for the
    threaded pair pass: chunk c is pairs chunk_start[c]:chunk_start[c + 1] (even bounds, so that
    pairs 2h and 2h + 1 share a chunk). A sphere whose pairs all lie in chunk c is that chunk's
    (chunk_of[s] = c, listed in owned[owned_start[c]:owned_start[c + 1]]): the chunk zeroes its force
    and torque and adds its pairs straight in, in list order. The others (chunk_of[s] = -1: pairs in
    two or more chunks, a border sphere, or none) get their pairs' shares in their slots, which the
    sphere pass sums in list order. Either way every sphere's sums are the serial loop's."""
    n_half = (n_pairs + 1) // 2
    for c in range(n_chunks + 1):
        chunk_start[c] = min(2 * ((c * n_half) // n_chunks), n_pairs)
    for s in range(n):
        chunk_of[s] = -2  # no pair yet
    for c in range(n_chunks):
        for k in range(chunk_start[c], chunk_start[c + 1]):
            i = pair_i[k]
            j = pair_j[k]
            chunk_of[i] = c if chunk_of[i] == -2 or chunk_of[i] == c else -1
            chunk_of[j] = c if chunk_of[j] == -2 or chunk_of[j] == c else -1
    for s in range(n):
        if chunk_of[s] == -2:
            chunk_of[s] = -1
    count_starts(chunk_of, n, n_chunks, owned_start)
    fill = owned_start[:n_chunks].copy()
    for s in range(n):
        c = chunk_of[s]
        if c >= 0:
            owned[fill[c]] = s
            fill[c] += 1


@njit(inline="always", **KERNEL)
def scatter_pair(k, i, j, own_i, own_j, si, sj, pair_shear, pair_normal, pair_fn, pair_ft, force, torque, contrib,
                 nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz):
    """Pair k's new state into the pair arrays, and its share of force and torque into its spheres:
    straight into force and torque for a sphere its chunk owns (``own_i``, ``own_j``: the operations of
    ``forces.store_pair``), else into its slot (si for sphere i, sj for j; summed by the sphere pass)."""
    fx, fy, fz, cx, cy, cz = pair_state_and_load(k, pair_shear, pair_normal, pair_fn, pair_ft, nx, ny, nz, fn, fsx,
                                                 fsy, fsz, ftx, fty, ftz)
    # the force on j is F, on i -F; the torques: T_i = -a1 (n x F), T_j = a2 (n x F)
    if own_j:
        add_load(j, force, torque, fx, fy, fz, a2, cx, cy, cz)
    else:
        put_slot(sj, contrib, fx, fy, fz, a2, cx, cy, cz)
    if own_i:
        add_load(i, force, torque, -fx, -fy, -fz, -a1, cx, cy, cz)
    else:
        put_slot(si, contrib, -fx, -fy, -fz, -a1, cx, cy, cz)


@njit(inline="always", **KERNEL)
def put_slot(slot, contrib, fx, fy, fz, a, cx, cy, cz):
    """A border sphere's share of a pair into its slot: force (3), lever arm a and n x F (3)."""
    contrib[slot, S_F] = fx
    contrib[slot, S_F + 1] = fy
    contrib[slot, S_F + 2] = fz
    contrib[slot, S_A] = a
    contrib[slot, S_C] = cx
    contrib[slot, S_C + 1] = cy
    contrib[slot, S_C + 2] = cz


@njit(inline="always", **KERNEL)
def zero_slots(si, sj, contrib):
    """Slots that add nothing (+0.0 leaves every sum as it is)."""
    for q in range(SLOT_SIZE):
        contrib[si, q] = 0.0
        contrib[sj, q] = 0.0


@njit(**PARALLEL)
def pair_forces_chunked(spheres, pairs, n_pairs, coef, dt, scratch, n_chunks, e_pair=None, asleep=None):
    """``forces.sphere_pair_law`` for every pair, the chunks of ``build_chunks`` in parallel (one
    chunk per thread; the bits do not depend on ``n_chunks``). Each chunk first zeroes the force and
    torque of its own spheres, then goes through its pairs in list order, adding each pair's share
    straight into its own spheres and into the slots of the border ones (``scatter_pair``).
    ``e_pair``, ``asleep``: as in ``forces.pair_forces`` (a frozen pair adds nothing; its slots are
    zero). The pairs go two by two, pair 2h and 2h + 1, whose laws are computed together when both
    touch (as in ``forces.pair_forces``)."""
    pos, vel, omega, radius = spheres.pos, spheres.vel, spheres.omega, spheres.radius
    force, torque = spheres.force, spheres.torque
    pair_i, pair_j, pair_shear = pairs.i, pairs.j, pairs.shear
    pair_normal, pair_fn, pair_ft = pairs.normal, pairs.fn, pairs.ft
    slot, contrib = scratch.slot, scratch.contrib
    chunk_start, chunk_of, owned_start, owned = scratch.chunk_start, scratch.chunk_of, scratch.owned_start, scratch.owned
    kn = coef[0, KN]
    kt = coef[0, KT]
    cn = coef[0, CN]
    ct = coef[0, CT]
    mu = coef[0, MU]
    for c in prange(n_chunks):
        for a in range(owned_start[c], owned_start[c + 1]):
            s = owned[a]
            for q in range(3):
                force[s, q] = 0.0
                torque[s, q] = 0.0
        for h in range(chunk_start[c] // 2, (chunk_start[c + 1] + 1) // 2):
            # every index and geometry name is assigned on every path, and the one-at-a-time loop below
            # has its own (ii, jj, ex, ...): the threaded build miscomputed the second pair of a two when
            # these were assigned only under a condition and reused below (the serial build did not)
            k = 2 * h
            k2 = min(k + 1, n_pairs - 1)
            i = pair_i[k]
            j = pair_j[k]
            i2 = pair_i[k2]
            j2 = pair_j[k2]
            dx, dy, dz, rsum, r2 = pair_gap(i, j, pos, radius)
            dx2, dy2, dz2, rsum2, r22 = pair_gap(i2, j2, pos, radius)
            two = k2 > k and r2 <= rsum * rsum and r22 <= rsum2 * rsum2
            if asleep is not None:
                two = two and (asleep[i] == 0 or asleep[j] == 0) and (asleep[i2] == 0 or asleep[j2] == 0)
            if two:
                nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz, delta, slip = (
                    law_of_pair(k, i, j, dx, dy, dz, r2, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn, ct, mu,
                                dt))
                nx2, ny2, nz2, a12, a22, fn2, fsx2, fsy2, fsz2, ftx2, fty2, ftz2, delta2, slip2 = (
                    law_of_pair(k2, i2, j2, dx2, dy2, dz2, r22, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn,
                                ct, mu, dt))
                if e_pair is not None:
                    e_pair[k, EP_DELTA] = delta
                    e_pair[k, EP_SLIP] = slip
                    e_pair[k2, EP_DELTA] = delta2
                    e_pair[k2, EP_SLIP] = slip2
                scatter_pair(k, i, j, chunk_of[i] >= 0, chunk_of[j] >= 0, slot[k, 0], slot[k, 1], pair_shear,
                             pair_normal, pair_fn, pair_ft, force, torque, contrib, nx, ny, nz, a1, a2, fn, fsx, fsy,
                             fsz, ftx, fty, ftz)
                scatter_pair(k2, i2, j2, chunk_of[i2] >= 0, chunk_of[j2] >= 0, slot[k2, 0], slot[k2, 1], pair_shear,
                             pair_normal, pair_fn, pair_ft, force, torque, contrib, nx2, ny2, nz2, a12, a22, fn2, fsx2,
                             fsy2, fsz2, ftx2, fty2, ftz2)
                continue
            for kk in range(k, min(k + 2, n_pairs)):  # one at a time
                ii = pair_i[kk]
                jj = pair_j[kk]
                si = slot[kk, 0]
                sj = slot[kk, 1]
                if asleep is not None and asleep[ii] != 0 and asleep[jj] != 0:
                    zero_slots(si, sj, contrib)
                    continue
                ex, ey, ez, rs, q2 = pair_gap(ii, jj, pos, radius)
                if q2 > rs * rs:
                    if e_pair is not None:
                        e_pair[kk, EP_DELTA] = -1.0
                        e_pair[kk, EP_SLIP] = spring_energy(pair_shear[kk, 0], pair_shear[kk, 1], pair_shear[kk, 2],
                                                            kt)
                    erase_pair(kk, pair_shear, pair_normal, pair_fn, pair_ft)
                    zero_slots(si, sj, contrib)
                    continue
                nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz, delta, slip = (
                    law_of_pair(kk, ii, jj, ex, ey, ez, q2, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn, ct,
                                mu, dt))
                if e_pair is not None:
                    e_pair[kk, EP_DELTA] = delta
                    e_pair[kk, EP_SLIP] = slip
                scatter_pair(kk, ii, jj, chunk_of[ii] >= 0, chunk_of[jj] >= 0, si, sj, pair_shear, pair_normal, pair_fn,
                             pair_ft, force, torque, contrib, nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz)


def _sphere_pass(n, gather, spheres, walls, params, scratch, box_vel, floor_vel, step1, e_sphere=None, e_wall=None,
                 vbar=None, sleep=None, may_sleep=False):
    """Every sphere: its forces (force/torque hold the pairs' sums, but for ``gather`` the border spheres of
    the threaded pair pass, whose slots it sums; then plates, floor), the leapfrog and the removal check.

    Returns (bad, max_disp2, removed, integrated, changes): the first sphere whose speed is not
    finite or above ``vmax`` [m/s] (-1 if none), the largest squared displacement [m^2] since
    ``pos_at_build``, whether a sphere was removed (recorded with step number ``step1``), how many
    spheres were integrated, and how many should fall asleep or wake (``sleep.change``).

    With ``sleep`` (the ``Sleep`` bundle, ``engine.sleep``), a sleeping sphere is not integrated: its
    frozen forces are added to its awake contacts' and it is marked to wake (WAKE) when the
    imbalance |F + m g| exceeds ``wake_imbalance`` m |g| (or |T| that of m |g| R). With
    ``may_sleep`` too, an awake free sphere that stayed ``sleep_steps`` steps slower than
    ``sleep_speed`` (its spin times R too) with an imbalance under ``sleep_imbalance`` is marked to
    fall asleep (FALL_ASLEEP); every awake sphere records its walls' force in ``sleep.wall_force``.

    With ``e_sphere`` (the energy balance's ``EnergyBook``, ``engine.energy``), every sphere also records what the
    energy pass after it needs: the slip loss of its wall contacts [J], their overlaps (floor:
    ``e_sphere[s, ES_FLOOR_DELTA]``, plate p: ``e_wall[s, p]``; -1 without contact), that it was
    advanced (ES_SEEN) and its v(n-1/2), w(n-1/2) in ``vbar``. Only stores of values the step has
    anyway: no new use of any product the forces use, so the same fused multiply-adds and the same
    bits as without (tested). Without it the pass compiles to the code it had before."""
    pos, vel, omega, radius, mass, inertia = (spheres.pos, spheres.vel, spheres.omega, spheres.radius, spheres.mass,
                                              spheres.inertia)
    active, imposed, remove_above = spheres.active, spheres.imposed, spheres.remove_above
    removed_step, removed_reason = spheres.removed_step, spheres.removed_reason
    force, torque, pos_at_build = spheres.force, spheres.torque, spheres.pos_at_build
    floor_z, floor_shear, floor_fn, floor_ft = walls.floor_z[0], walls.floor_shear, walls.floor_fn, walls.floor_ft
    box_lo, box_hi, cand_p = walls.box_lo, walls.box_hi, walls.cand_p
    plate_shear, plate_normal, plate_fn, plate_ft = walls.plate_shear, walls.plate_normal, walls.plate_fn, walls.plate_ft
    adj_start, contrib, cand_start, chunk_of = scratch.adj_start, scratch.contrib, scratch.cand_start, scratch.chunk_of
    coef, gravity, dt, cundall, has_floor = params.coef, params.gravity, params.dt, params.cundall, params.has_floor
    kn, kt, cn, ct, mu = coef[1, KN], coef[1, KT], coef[1, CN], coef[1, CT], coef[1, MU]
    vmax2 = params.vmax * params.vmax
    use_box = params.kill_box_on
    kill_box = params.kill_box
    xmin, xmax, ymin, ymax = kill_box[0], kill_box[1], kill_box[2], kill_box[3]
    first_bad = n
    max_disp2 = 0.0
    n_removed = 0
    n_integrated = 0
    n_changes = 0
    g2 = gravity[0] * gravity[0] + gravity[1] * gravity[1] + gravity[2] * gravity[2]
    wake2 = params.wake_imbalance * params.wake_imbalance * g2
    still2 = params.sleep_imbalance * params.sleep_imbalance * g2
    speed2 = params.sleep_speed * params.sleep_speed
    sleep_steps = params.sleep_steps
    if sleep is not None:  # the arrays as locals: the threaded build loses writes through the bundle in the loop
        asleep = sleep.asleep
        still_steps = sleep.still_steps
        wall_force = sleep.wall_force
        wall_torque = sleep.wall_torque
        frozen_force = sleep.frozen_force
        frozen_torque = sleep.frozen_torque
        change = sleep.change
    for s in prange(n):
        border = gather and chunk_of[s] < 0  # its pairs' shares are in its slots (build_chunks)
        if border:
            for q in range(3):
                force[s, q] = 0.0
                torque[s, q] = 0.0
        if e_sphere is not None:
            for q in range(ES_SIZE):
                e_sphere[s, q] = 0.0
            e_sphere[s, ES_FLOOR_DELTA] = -1.0
            for p in range(e_wall.shape[1]):
                e_wall[s, p] = -1.0
        if not active[s]:
            continue
        if e_sphere is not None:
            e_sphere[s, ES_SEEN] = 1.0
        if border:
            for a in range(adj_start[s], adj_start[s + 1]):
                for q in range(3):
                    force[s, q] += contrib[a, S_F + q]
                for q in range(3):
                    torque[s, q] += contrib[a, S_A] * contrib[a, S_C + q]
        woke = False
        if sleep is not None and asleep[s] != 0:  # frozen: only the test whether it must wake
            for q in range(3):
                force[s, q] += frozen_force[s, q]
                torque[s, q] += frozen_torque[s, q]
            if not (imbalance2(force[s, 0], force[s, 1], force[s, 2], mass[s], gravity) > wake2 * mass[s] * mass[s] or (
                    torque[s, 0] ** 2 + torque[s, 1] ** 2 + torque[s, 2] ** 2
                    > wake2 * (mass[s] * radius[s]) ** 2)):
                continue
            # it wakes, and moves in this very step: its frozen contacts (walls, sleeping
            # neighbours) hold the forces of its last integrated step, which is what the law gives
            # bodies at rest but for that step's damping and motion (engine.sleep: < 1e-6 m g each)
            change[s] = WAKE
            n_changes += 1
            woke = True
        n_integrated += 1
        if sleep is not None:
            fw0 = force[s, 0]  # one name per statement: the threaded build mishandles tuple unpacking here
            fw1 = force[s, 1]
            fw2 = force[s, 2]
            tw0 = torque[s, 0]
            tw1 = torque[s, 1]
            tw2 = torque[s, 2]
        for c in range(cand_start[s], cand_start[s + 1]):  # plates (boxes): body 1, the sphere body 2
            if woke:  # already in its frozen force
                break
            p = cand_p[c]
            touching, nx, ny, nz, dist = plate_geometry(pos[s, 0], pos[s, 1], pos[s, 2], radius[s], box_lo[p, 0],
                                                        box_lo[p, 1], box_lo[p, 2], box_hi[p, 0], box_hi[p, 1], box_hi[p, 2])
            if not touching:  # the interaction, if there was one, is erased
                if plate_normal[s, p, 0] != 0.0 or plate_normal[s, p, 1] != 0.0 or plate_normal[s, p, 2] != 0.0:
                    if e_sphere is not None:
                        e_sphere[s, ES_D_SLIDE] += spring_energy(plate_shear[s, p, 0], plate_shear[s, p, 1],
                                                                 plate_shear[s, p, 2], kt)
                    plate_fn[s, p] = 0.0
                    for q in range(3):
                        plate_shear[s, p, q] = 0.0
                        plate_normal[s, p, q] = 0.0
                        plate_ft[s, p, q] = 0.0
                continue
            delta = radius[s] - dist
            fn, fsx, fsy, fsz, ftx, fty, ftz, fx, fy, fz, tx, ty, tz, slip = wall_law(
                nx, ny, nz, delta, radius[s] - 0.5 * delta, box_vel[p, 0], box_vel[p, 1], box_vel[p, 2],
                plate_normal[s, p, 0], plate_normal[s, p, 1], plate_normal[s, p, 2],
                plate_shear[s, p, 0], plate_shear[s, p, 1], plate_shear[s, p, 2], vel[s, 0], vel[s, 1], vel[s, 2],
                omega[s, 0], omega[s, 1], omega[s, 2], kn, kt, cn, ct, mu, dt)
            force[s, 0] += fx
            force[s, 1] += fy
            force[s, 2] += fz
            torque[s, 0] += tx
            torque[s, 1] += ty
            torque[s, 2] += tz
            plate_fn[s, p] = fn
            plate_shear[s, p, 0] = fsx
            plate_shear[s, p, 1] = fsy
            plate_shear[s, p, 2] = fsz
            plate_normal[s, p, 0] = nx
            plate_normal[s, p, 1] = ny
            plate_normal[s, p, 2] = nz
            plate_ft[s, p, 0] = ftx
            plate_ft[s, p, 1] = fty
            plate_ft[s, p, 2] = ftz
            if e_sphere is not None:
                e_wall[s, p] = delta
                e_sphere[s, ES_D_SLIDE] += slip
        if has_floor and not woke:  # the plane z = floor_z with normal +z, which never turns (previous normal = +z)
            h = pos[s, 2] - floor_z
            delta = radius[s] - h
            if delta < 0.0:  # not touching: the spring is erased
                if e_sphere is not None:
                    e_sphere[s, ES_D_SLIDE] += spring_energy(floor_shear[s, 0], floor_shear[s, 1], floor_shear[s, 2], kt)
                floor_fn[s] = 0.0
                for q in range(3):
                    floor_shear[s, q] = 0.0
                    floor_ft[s, q] = 0.0
            else:
                (floor_fn[s], floor_shear[s, 0], floor_shear[s, 1], floor_shear[s, 2], floor_ft[s, 0], floor_ft[s, 1],
                 floor_ft[s, 2], fx, fy, fz, tx, ty, tz, slip) = floor_law(
                    delta, h, floor_vel[0], floor_vel[1], floor_vel[2], floor_shear[s, 0], floor_shear[s, 1], floor_shear[s, 2],
                    vel[s, 0], vel[s, 1], vel[s, 2], omega[s, 0], omega[s, 1], omega[s, 2], kn, kt, cn, ct, mu, dt)
                force[s, 0] += fx
                force[s, 1] += fy
                force[s, 2] += fz
                torque[s, 0] += tx
                torque[s, 1] += ty
                torque[s, 2] += tz
                if e_sphere is not None:
                    e_sphere[s, ES_FLOOR_DELTA] = delta
                    e_sphere[s, ES_D_SLIDE] += slip
        if sleep is not None and not woke:  # the walls' share of this step's force, frozen if it falls asleep
            wall_force[s, 0] = force[s, 0] - fw0
            wall_force[s, 1] = force[s, 1] - fw1
            wall_force[s, 2] = force[s, 2] - fw2
            wall_torque[s, 0] = torque[s, 0] - tw0
            wall_torque[s, 1] = torque[s, 1] - tw1
            wall_torque[s, 2] = torque[s, 2] - tw2
        free = imposed[s] == 0
        inv_m = 1.0 / mass[s]
        inv_i = 1.0 / inertia[s]
        if e_sphere is not None:
            for q in range(3):
                vbar[s, q] = vel[s, q]
                vbar[s, 3 + q] = omega[s, q]
        for q in range(3):
            vel[s, q], omega[s, q], pos[s, q] = leapfrog_sphere(
                free, pos[s, q], vel[s, q], omega[s, q], force[s, q], torque[s, q], inv_m, inv_i, gravity[q], dt, cundall)
        v2 = vel[s, 0] * vel[s, 0] + vel[s, 1] * vel[s, 1] + vel[s, 2] * vel[s, 2]
        d2 = 0.0
        for q in range(3):
            dq = pos[s, q] - pos_at_build[s, q]
            d2 += dq * dq
        if not (v2 <= vmax2):  # also catches NaN
            first_bad = min(first_bad, s)
        max_disp2 = max(max_disp2, d2)
        reason = removal_reason(pos[s, 0], pos[s, 1], pos[s, 2], remove_above[s], imposed[s] != 0, use_box,
                                xmin, xmax, ymin, ymax)
        if reason != KEPT:
            active[s] = 0
            removed_step[s] = step1
            removed_reason[s] = reason
            n_removed += 1
        elif sleep is not None:
            w2r2 = (omega[s, 0] ** 2 + omega[s, 1] ** 2 + omega[s, 2] ** 2) * radius[s] * radius[s]
            m2 = mass[s] * mass[s]
            if (may_sleep and free and not woke and v2 < speed2 and w2r2 < speed2
                    and imbalance2(force[s, 0], force[s, 1], force[s, 2], mass[s], gravity) < still2 * m2
                    and torque[s, 0] ** 2 + torque[s, 1] ** 2 + torque[s, 2] ** 2 < still2 * m2 * radius[s] ** 2):
                still_steps[s] += 1
                if still_steps[s] >= sleep_steps:
                    change[s] = FALL_ASLEEP
                    n_changes += 1
            else:
                still_steps[s] = 0
    return (first_bad if first_bad < n else -1), max_disp2, n_removed > 0, n_integrated, n_changes


sphere_pass_serial, sphere_pass_threaded = serial_and_threaded(_sphere_pass)
