"""The ensemble's step on the device: R replicas of one scene size, one thread block per replica.

``advance_source`` is the kernel's Python source; ``advance_kernel()`` compiles it with Numba's CUDA
target on first use (importing this module compiles nothing and needs no GPU). The physics is the
CPU engine's own functions, compiled for the device from the same source: ``forces.sphere_pair_law``,
``forces.plate_geometry``, ``forces.wall_law``, ``forces.floor_law``, ``integrate.leapfrog_sphere``,
``removal.removal_reason`` (Numba compiles a ``@njit`` function called from a CUDA kernel as a device
function). What is written here is only the organisation of a step, the CPU step's
(``engine.loop.run_steps`` with the threaded passes' slots, ``engine.passes``):

1. every pair of the replica's Verlet list (threads strided over the pairs): its law, its new state,
   and its share of force and torque into its two slots (``Scratch.slot``, ``adj_start``), as the
   threaded CPU pass does for border spheres;
2. ``syncthreads``; every sphere (threads strided over the spheres): the sum of its slots in
   ascending pair order (the serial CPU loop's order), its plates in candidate order, the floor, the
   leapfrog, the removal check; the reductions (first unstable sphere, largest displacement since the
   list build, removals, integrated spheres) by integer and float atomics min/max/add, whose result
   does not depend on the order;
3. ``syncthreads``; thread 0 records a trace row when one is due (serial, in sphere order) and stops
   the replica when its lists must be rebuilt (a removal, or a sphere moved more than skin/2), when a
   sphere is unstable, or when its steps are done. The host rebuilds the lists and continues it.

So each sum is taken in one fixed order whatever the block size: the same bits run to run. What the
device does not do (``batch.device_eligible``): moving walls (the shake), sleeping spheres, the
energy balance. Those chunks run on the CPU.

Array layout: the first index is the replica. Per-replica scalars come in ``fpar`` (float64,
columns F_*) and ``ipar`` (int64, columns I_*), gravity as (R, 3), the contact coefficients as
(R, 2, 5) (``Params.coef`` per replica).
"""

from __future__ import annotations

from functools import lru_cache

from numba import cuda, float64, int64

from ..contact.parameters import CN, CT, KN, KT, MU
from ..engine.forces import floor_law, plate_geometry, sphere_pair_law, wall_law
from ..engine.integrate import leapfrog_sphere
from ..engine.removal import KEPT, removal_reason

# fpar columns
F_DT, F_CUNDALL, F_VMAX2, F_HALF_SKIN2, F_XMIN, F_XMAX, F_YMIN, F_YMAX, F_FLOOR_Z = range(9)
N_FPAR = 9
# ipar columns: the steps asked for, the replica's step count at the start, the pairs in use, the
# floor exists, the removal box is in use, a trace row every so many steps (0: none)
I_STEPS, I_STEP0, I_NPAIRS, I_HAS_FLOOR, I_KILL_BOX_ON, I_TRACE_EVERY = range(6)
N_IPAR = 6
# out columns: steps done, why (STOP_*), detail (the unstable sphere), trace rows written, spheres integrated
O_DONE, O_WHY, O_DETAIL, O_TRACE_N, O_INTEGRATED = range(5)
N_OUT = 5
STOP_DONE, STOP_UNSTABLE, STOP_REBUILD = 0, 1, 2
# slot layout (engine.passes): force (3), lever arm, n x F (3)
S_F, S_A, S_C = 0, 3, 4


def advance_source(fpar, ipar, coef, gravity, pos, vel, omega, force, torque, pos_at_build, radius, mass, inertia,
                   remove_above, active, imposed, removed_step, removed_reason, pair_i, pair_j, pair_shear,
                   pair_normal, pair_fn, pair_ft, slot, adj_start, contrib, floor_shear, floor_fn, floor_ft, box_lo,
                   box_hi, plate_shear, plate_normal, plate_fn, plate_ft, cand_start, cand_p, trace_rows, out):
    """Advance replica ``blockIdx.x`` by up to ``ipar[r, I_STEPS]`` steps (the module docstring)."""
    r = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    n = pos.shape[1]
    flag = cuda.shared.array(5, int64)  # first unstable sphere, removals, stop, steps done, integrated
    disp = cuda.shared.array(1, float64)  # largest squared displacement since the list build [m^2]
    dt = fpar[r, F_DT]
    lam = fpar[r, F_CUNDALL]
    kn_s, kt_s, cn_s, ct_s, mu_s = coef[r, 0, KN], coef[r, 0, KT], coef[r, 0, CN], coef[r, 0, CT], coef[r, 0, MU]
    kn, kt, cn, ct, mu = coef[r, 1, KN], coef[r, 1, KT], coef[r, 1, CN], coef[r, 1, CT], coef[r, 1, MU]
    n_pairs = ipar[r, I_NPAIRS]
    steps = ipar[r, I_STEPS]
    every = ipar[r, I_TRACE_EVERY]
    use_box = ipar[r, I_KILL_BOX_ON] != 0
    has_floor = ipar[r, I_HAS_FLOOR] != 0
    if tid == 0:
        flag[2] = 0
        flag[3] = 0
        flag[4] = 0
        out[r, O_WHY] = STOP_DONE
        out[r, O_DETAIL] = 0
        out[r, O_TRACE_N] = 0
    cuda.syncthreads()
    for it in range(steps):
        if tid == 0:
            flag[0] = n
            flag[1] = 0
            disp[0] = 0.0
        cuda.syncthreads()
        step1 = ipar[r, I_STEP0] + it + 1
        # 1. pairs: the law, the new state, both shares into their slots
        for k in range(tid, n_pairs, nt):
            i = pair_i[r, k]
            j = pair_j[r, k]
            si = slot[r, k, 0]
            sj = slot[r, k, 1]
            dx = pos[r, j, 0] - pos[r, i, 0]
            dy = pos[r, j, 1] - pos[r, i, 1]
            dz = pos[r, j, 2] - pos[r, i, 2]
            rsum = radius[r, i] + radius[r, j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 > rsum * rsum:  # not touching: the interaction, if there was one, is erased; nothing added
                for q in range(3):
                    pair_shear[r, k, q] = 0.0
                    pair_normal[r, k, q] = 0.0
                    pair_ft[r, k, q] = 0.0
                pair_fn[r, k] = 0.0
                for q in range(7):
                    contrib[r, si, q] = 0.0
                    contrib[r, sj, q] = 0.0
                continue
            nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz, delta, slip = sphere_pair_law(
                dx, dy, dz, r2, radius[r, i], radius[r, j], vel[r, i, 0], vel[r, i, 1], vel[r, i, 2],
                vel[r, j, 0], vel[r, j, 1], vel[r, j, 2], omega[r, i, 0], omega[r, i, 1], omega[r, i, 2],
                omega[r, j, 0], omega[r, j, 1], omega[r, j, 2], pair_normal[r, k, 0], pair_normal[r, k, 1],
                pair_normal[r, k, 2], pair_shear[r, k, 0], pair_shear[r, k, 1], pair_shear[r, k, 2],
                kn_s, kt_s, cn_s, ct_s, mu_s, dt)
            pair_shear[r, k, 0] = fsx
            pair_shear[r, k, 1] = fsy
            pair_shear[r, k, 2] = fsz
            pair_normal[r, k, 0] = nx
            pair_normal[r, k, 1] = ny
            pair_normal[r, k, 2] = nz
            pair_fn[r, k] = fn
            pair_ft[r, k, 0] = ftx
            pair_ft[r, k, 1] = fty
            pair_ft[r, k, 2] = ftz
            fx = fn * nx + ftx
            fy = fn * ny + fty
            fz = fn * nz + ftz
            cx = ny * fz - nz * fy
            cy = nz * fx - nx * fz
            cz = nx * fy - ny * fx
            # the force on j is F, on i -F; the torques: T_i = -a1 (n x F), T_j = a2 (n x F)
            contrib[r, sj, S_F] = fx
            contrib[r, sj, S_F + 1] = fy
            contrib[r, sj, S_F + 2] = fz
            contrib[r, sj, S_A] = a2
            contrib[r, si, S_F] = -fx
            contrib[r, si, S_F + 1] = -fy
            contrib[r, si, S_F + 2] = -fz
            contrib[r, si, S_A] = -a1
            contrib[r, sj, S_C] = cx
            contrib[r, sj, S_C + 1] = cy
            contrib[r, sj, S_C + 2] = cz
            contrib[r, si, S_C] = cx
            contrib[r, si, S_C + 1] = cy
            contrib[r, si, S_C + 2] = cz
        cuda.syncthreads()
        # 2. spheres: slots, plates, floor, leapfrog, removal
        integrated = 0
        for s in range(tid, n, nt):
            for q in range(3):
                force[r, s, q] = 0.0
                torque[r, s, q] = 0.0
            if active[r, s] == 0:
                continue
            integrated += 1
            for a in range(adj_start[r, s], adj_start[r, s + 1]):
                for q in range(3):
                    force[r, s, q] += contrib[r, a, S_F + q]
                for q in range(3):
                    torque[r, s, q] += contrib[r, a, S_A] * contrib[r, a, S_C + q]
            x, y, z, rad = pos[r, s, 0], pos[r, s, 1], pos[r, s, 2], radius[r, s]
            for c in range(cand_start[r, s], cand_start[r, s + 1]):  # plates: body 1, the sphere body 2
                p = cand_p[r, c]
                touching, nx, ny, nz, dist = plate_geometry(x, y, z, rad, box_lo[r, p, 0], box_lo[r, p, 1],
                                                            box_lo[r, p, 2], box_hi[r, p, 0], box_hi[r, p, 1],
                                                            box_hi[r, p, 2])
                if not touching:
                    if (plate_normal[r, s, p, 0] != 0.0 or plate_normal[r, s, p, 1] != 0.0
                            or plate_normal[r, s, p, 2] != 0.0):
                        plate_fn[r, s, p] = 0.0
                        for q in range(3):
                            plate_shear[r, s, p, q] = 0.0
                            plate_normal[r, s, p, q] = 0.0
                            plate_ft[r, s, p, q] = 0.0
                    continue
                delta = rad - dist
                fn, fsx, fsy, fsz, ftx, fty, ftz, fx, fy, fz, tx, ty, tz, slip = wall_law(
                    nx, ny, nz, delta, rad - 0.5 * delta, 0.0, 0.0, 0.0,
                    plate_normal[r, s, p, 0], plate_normal[r, s, p, 1], plate_normal[r, s, p, 2],
                    plate_shear[r, s, p, 0], plate_shear[r, s, p, 1], plate_shear[r, s, p, 2],
                    vel[r, s, 0], vel[r, s, 1], vel[r, s, 2], omega[r, s, 0], omega[r, s, 1], omega[r, s, 2],
                    kn, kt, cn, ct, mu, dt)
                force[r, s, 0] += fx
                force[r, s, 1] += fy
                force[r, s, 2] += fz
                torque[r, s, 0] += tx
                torque[r, s, 1] += ty
                torque[r, s, 2] += tz
                plate_fn[r, s, p] = fn
                plate_shear[r, s, p, 0] = fsx
                plate_shear[r, s, p, 1] = fsy
                plate_shear[r, s, p, 2] = fsz
                plate_normal[r, s, p, 0] = nx
                plate_normal[r, s, p, 1] = ny
                plate_normal[r, s, p, 2] = nz
                plate_ft[r, s, p, 0] = ftx
                plate_ft[r, s, p, 1] = fty
                plate_ft[r, s, p, 2] = ftz
            if has_floor:  # the plane z = floor_z, normal +z
                h = z - fpar[r, F_FLOOR_Z]
                delta = rad - h
                if delta < 0.0:
                    floor_fn[r, s] = 0.0
                    for q in range(3):
                        floor_shear[r, s, q] = 0.0
                        floor_ft[r, s, q] = 0.0
                else:
                    fn, fsx, fsy, fsz, ftx, fty, ftz, fx, fy, fz, tx, ty, tz, slip = floor_law(
                        delta, h, 0.0, 0.0, 0.0, floor_shear[r, s, 0], floor_shear[r, s, 1], floor_shear[r, s, 2],
                        vel[r, s, 0], vel[r, s, 1], vel[r, s, 2], omega[r, s, 0], omega[r, s, 1], omega[r, s, 2],
                        kn, kt, cn, ct, mu, dt)
                    floor_fn[r, s] = fn
                    floor_shear[r, s, 0] = fsx
                    floor_shear[r, s, 1] = fsy
                    floor_shear[r, s, 2] = fsz
                    floor_ft[r, s, 0] = ftx
                    floor_ft[r, s, 1] = fty
                    floor_ft[r, s, 2] = ftz
                    force[r, s, 0] += fx
                    force[r, s, 1] += fy
                    force[r, s, 2] += fz
                    torque[r, s, 0] += tx
                    torque[r, s, 1] += ty
                    torque[r, s, 2] += tz
            free = imposed[r, s] == 0
            inv_m = 1.0 / mass[r, s]
            inv_i = 1.0 / inertia[r, s]
            for q in range(3):
                vel[r, s, q], omega[r, s, q], pos[r, s, q] = leapfrog_sphere(
                    free, pos[r, s, q], vel[r, s, q], omega[r, s, q], force[r, s, q], torque[r, s, q], inv_m, inv_i,
                    gravity[r, q], dt, lam)
            v2 = vel[r, s, 0] * vel[r, s, 0] + vel[r, s, 1] * vel[r, s, 1] + vel[r, s, 2] * vel[r, s, 2]
            d2 = 0.0
            for q in range(3):
                dq = pos[r, s, q] - pos_at_build[r, s, q]
                d2 += dq * dq
            if not (v2 <= fpar[r, F_VMAX2]):  # also catches NaN
                cuda.atomic.min(flag, 0, s)
            cuda.atomic.max(disp, 0, d2)
            reason = removal_reason(pos[r, s, 0], pos[r, s, 1], pos[r, s, 2], remove_above[r, s], not free,
                                    use_box, fpar[r, F_XMIN], fpar[r, F_XMAX], fpar[r, F_YMIN], fpar[r, F_YMAX])
            if reason != KEPT:
                active[r, s] = 0
                removed_step[r, s] = step1
                removed_reason[r, s] = reason
                cuda.atomic.add(flag, 1, 1)
        if integrated > 0:
            cuda.atomic.add(flag, 4, integrated)
        cuda.syncthreads()
        # 3. thread 0: whether to stop, the trace row (not on an unstable step: the CPU loop returns first)
        if tid == 0:
            flag[3] = it + 1
            if flag[0] < n:
                out[r, O_WHY] = STOP_UNSTABLE
                out[r, O_DETAIL] = flag[0]
                flag[2] = 1
            else:
                if every > 0 and step1 % every == 0:
                    m = out[r, O_TRACE_N]
                    if m < trace_rows.shape[1]:
                        e = 0.0
                        na = 0
                        for s in range(n):
                            if active[r, s]:
                                e += 0.5 * mass[r, s] * (vel[r, s, 0] ** 2 + vel[r, s, 1] ** 2 + vel[r, s, 2] ** 2)
                                e += 0.5 * inertia[r, s] * (omega[r, s, 0] ** 2 + omega[r, s, 1] ** 2
                                                            + omega[r, s, 2] ** 2)
                                na += 1
                        trace_rows[r, m, 0] = step1 * dt
                        trace_rows[r, m, 1] = e
                        trace_rows[r, m, 2] = na
                        out[r, O_TRACE_N] = m + 1
                if flag[1] > 0 or disp[0] > fpar[r, F_HALF_SKIN2]:
                    out[r, O_WHY] = STOP_REBUILD if it + 1 < steps else STOP_DONE
                    out[r, O_DETAIL] = 1  # the lists must be rebuilt before the next step
                    flag[2] = 1
        cuda.syncthreads()
        if flag[2] != 0:
            break
    if tid == 0:
        out[r, O_DONE] = flag[3]
        out[r, O_INTEGRATED] = flag[4]


_COMPILED = {}


@lru_cache(maxsize=1)
def device_fingerprint() -> str:
    """The GPU step of this tiltdem: 12 hex digits of the sha256 of this kernel's and the batch's
    sources and of the CPU engine's fingerprint (whose functions it compiles). Written in the
    summary of every GPU run (``engine_gpu``); the CPU engine's fingerprint leaves this folder out
    (``numerics.DEVICE_PACKAGES``)."""
    import hashlib
    from pathlib import Path

    from ..numerics import engine_fingerprint

    here = Path(__file__).resolve().parent
    digest = hashlib.sha256(engine_fingerprint().encode())
    for name in ("kernel.py", "batch.py"):
        digest.update((here / name).read_bytes())
    return digest.hexdigest()[:12]


def advance_kernel():
    """The compiled kernel (``numba.cuda.jit`` of ``advance_source``), compiled on the first call."""
    if "advance" not in _COMPILED:
        _COMPILED["advance"] = cuda.jit(advance_source)
    return _COMPILED["advance"]

