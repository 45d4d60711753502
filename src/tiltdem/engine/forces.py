"""Contact detection and forces for one time step: sphere-sphere, sphere-floor, sphere-plate.

Geometry follows YADE's ScGeom functors (contact-law.md, section 3); the force comes from
``contact.law``. The normal points from body 1 to body 2 and the force returned by the law acts on
body 2. Walls (floor, plates) are always body 1, the sphere body 2.

* Sphere-sphere: n = (x_j - x_i)/|x_j - x_i|, delta = R_i + R_j - |x_j - x_i|, contact point
  x_i + (R_i - delta/2) n.
* Floor: the plane z = floor_z with normal +z (the plane's frame: gravity is tilted, the floor is
  not); contact point = the sphere centre projected on the plane, lever arm R - delta.
* Plate: an axis-aligned box; p = the sphere centre clamped to the box, which gives face, edge and
  corner contacts alike; n = (x - p)/|x - p|, delta = R - |x - p|, contact point x - (R - delta/2) n.

A contact exists while delta >= 0; the first step with delta < 0 erases its spring (YADE resets the
interaction), so a new contact starts with zero shear.

Coefficient rows: ``coef[0]`` sphere-sphere, ``coef[1]`` sphere-wall; columns KN, KT, CN, CT, MU.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..contact.law import rotate_shear, viscoelastic_force
from ..numerics import KERNEL

KN, KT, CN, CT, MU = 0, 1, 2, 3, 4


@njit(inline="always", **KERNEL)
def sphere_pair_law(dx, dy, dz, r2, ri, rj, vix, viy, viz, vjx, vjy, vjz, wix, wiy, wiz, wjx, wjy, wjz,
                    nox, noy, noz, fsx, fsy, fsz, kn, kt, cn, ct, mu, dt):
    """One sphere-sphere contact (scalars only): d = x_j - x_i with |d|^2 = r2 <= (ri + rj)^2, the
    velocities and spins of both, the previous normal and the stored spring.

    Returns (n (3), a1, a2, fn, new spring (3), total tangential force (3)): the force on body j is
    fn n + ft, its opposite on i; the torques are -a1 (n x F) on i and a2 (n x F) on j.
    """
    dist = math.sqrt(r2)
    inv = 1.0 / dist
    nx = dx * inv
    ny = dy * inv
    nz = dz * inv
    delta = ri + rj - dist
    a1 = ri - 0.5 * delta  # branch c1 = a1 n
    a2 = -(rj - 0.5 * delta)  # branch c2 = a2 n
    # relative velocity of i w.r.t. j at the contact point: (v_i + w_i x c1) - (v_j + w_j x c2)
    vx = (vix + a1 * (wiy * nz - wiz * ny)) - (vjx + a2 * (wjy * nz - wjz * ny))
    vy = (viy + a1 * (wiz * nx - wix * nz)) - (vjy + a2 * (wjz * nx - wjx * nz))
    vz = (viz + a1 * (wix * ny - wiy * nx)) - (vjz + a2 * (wjx * ny - wjy * nx))
    wsum_n = nox * (wix + wjx) + noy * (wiy + wjy) + noz * (wiz + wjz)
    fsx, fsy, fsz = rotate_shear(fsx, fsy, fsz, nox, noy, noz, nx, ny, nz, wsum_n, dt)
    fn, fsx, fsy, fsz, ftx, fty, ftz = viscoelastic_force(delta, nx, ny, nz, vx, vy, vz, fsx, fsy, fsz,
                                                          kn, kt, cn, ct, mu, dt)
    return nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz


@njit(**KERNEL)
def pair_forces(pos, vel, omega, radius, force, torque,
                pair_i, pair_j, n_pairs, pair_shear, pair_normal, pair_fn, pair_ft, coef, dt):
    """Add the sphere-sphere contact forces and torques of the pair list to force, torque.

    The list holds active spheres only (every removal triggers a rebuild). A fresh contact has a
    zero spring and a zero previous normal, which the rotation leaves zero.
    """
    kn = coef[0, KN]
    kt = coef[0, KT]
    cn = coef[0, CN]
    ct = coef[0, CT]
    mu = coef[0, MU]
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        rsum = radius[i] + radius[j]
        r2 = dx * dx + dy * dy + dz * dz
        if r2 > rsum * rsum:
            # no contact (delta < 0): the interaction, if there was one, is erased
            if pair_fn[k] != 0.0 or pair_normal[k, 0] != 0.0 or pair_normal[k, 1] != 0.0 or pair_normal[k, 2] != 0.0:
                for q in range(3):
                    pair_shear[k, q] = 0.0
                    pair_normal[k, q] = 0.0
                    pair_ft[k, q] = 0.0
                pair_fn[k] = 0.0
            continue
        nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz = sphere_pair_law(
            dx, dy, dz, r2, radius[i], radius[j], vel[i, 0], vel[i, 1], vel[i, 2], vel[j, 0], vel[j, 1], vel[j, 2],
            omega[i, 0], omega[i, 1], omega[i, 2], omega[j, 0], omega[j, 1], omega[j, 2],
            pair_normal[k, 0], pair_normal[k, 1], pair_normal[k, 2], pair_shear[k, 0], pair_shear[k, 1], pair_shear[k, 2],
            kn, kt, cn, ct, mu, dt)
        pair_shear[k, 0] = fsx
        pair_shear[k, 1] = fsy
        pair_shear[k, 2] = fsz
        pair_normal[k, 0] = nx
        pair_normal[k, 1] = ny
        pair_normal[k, 2] = nz
        pair_fn[k] = fn
        pair_ft[k, 0] = ftx
        pair_ft[k, 1] = fty
        pair_ft[k, 2] = ftz
        fx = fn * nx + ftx
        fy = fn * ny + fty
        fz = fn * nz + ftz
        force[j, 0] += fx
        force[j, 1] += fy
        force[j, 2] += fz
        force[i, 0] -= fx
        force[i, 1] -= fy
        force[i, 2] -= fz
        # T_i = -c1 x F = -a1 (n x F);  T_j = c2 x F = a2 (n x F)
        cx = ny * fz - nz * fy
        cy = nz * fx - nx * fz
        cz = nx * fy - ny * fx
        torque[i, 0] -= a1 * cx
        torque[i, 1] -= a1 * cy
        torque[i, 2] -= a1 * cz
        torque[j, 0] += a2 * cx
        torque[j, 1] += a2 * cy
        torque[j, 2] += a2 * cz


@njit(inline="always", **KERNEL)
def wall_law(nx, ny, nz, delta, arm, wvx, wvy, wvz, nox, noy, noz, fsx, fsy, fsz,
             vx, vy, vz, wx, wy, wz, kn, kt, cn, ct, mu, dt):
    """A wall (body 1: velocity wv, no spin) touching a sphere (body 2: velocity v, spin w).

    Scalars only. n: normal from wall to sphere; arm: lever arm (branch c2 = -arm n); no: the previous
    normal (zero for a fresh contact); fs: the stored spring. Returns (fn, new spring (3), total
    tangential force (3), force on the sphere (3), torque on the sphere (3)).
    """
    # relative velocity: v_wall - (v + w x c2), with c2 = -arm n
    rvx = wvx - (vx - arm * (wy * nz - wz * ny))
    rvy = wvy - (vy - arm * (wz * nx - wx * nz))
    rvz = wvz - (vz - arm * (wx * ny - wy * nx))
    wsum_n = nox * wx + noy * wy + noz * wz
    fsx, fsy, fsz = rotate_shear(fsx, fsy, fsz, nox, noy, noz, nx, ny, nz, wsum_n, dt)
    fn, fsx, fsy, fsz, ftx, fty, ftz = viscoelastic_force(delta, nx, ny, nz, rvx, rvy, rvz, fsx, fsy, fsz,
                                                          kn, kt, cn, ct, mu, dt)
    fx = fn * nx + ftx
    fy = fn * ny + fty
    fz = fn * nz + ftz
    # T = c2 x F = -arm (n x F)
    tx = -arm * (ny * fz - nz * fy)
    ty = -arm * (nz * fx - nx * fz)
    tz = -arm * (nx * fy - ny * fx)
    return fn, fsx, fsy, fsz, ftx, fty, ftz, fx, fy, fz, tx, ty, tz


@njit(**KERNEL)
def floor_forces(pos, vel, omega, radius, active, force, torque, floor_z, floor_vel,
                 floor_shear, floor_fn, floor_ft, coef, dt):
    """Add the floor's (plane z = floor_z, moving with floor_vel) contact forces on every active sphere.

    The floor normal never turns, so the previous normal is always +z; a fresh contact's spring is
    already zero (erased at separation), and turning a zero spring leaves it zero.
    """
    kn, kt, cn, ct, mu = coef[1, KN], coef[1, KT], coef[1, CN], coef[1, CT], coef[1, MU]
    for i in range(pos.shape[0]):
        if not active[i]:
            continue
        h = pos[i, 2] - floor_z
        delta = radius[i] - h
        if delta < 0.0:
            floor_fn[i] = 0.0
            for q in range(3):
                floor_shear[i, q] = 0.0
                floor_ft[i, q] = 0.0
            continue
        (floor_fn[i], floor_shear[i, 0], floor_shear[i, 1], floor_shear[i, 2], floor_ft[i, 0], floor_ft[i, 1],
         floor_ft[i, 2], fx, fy, fz, tx, ty, tz) = wall_law(
            0.0, 0.0, 1.0, delta, h, floor_vel[0], floor_vel[1], floor_vel[2], 0.0, 0.0, 1.0,
            floor_shear[i, 0], floor_shear[i, 1], floor_shear[i, 2], vel[i, 0], vel[i, 1], vel[i, 2],
            omega[i, 0], omega[i, 1], omega[i, 2], kn, kt, cn, ct, mu, dt)
        force[i, 0] += fx
        force[i, 1] += fy
        force[i, 2] += fz
        torque[i, 0] += tx
        torque[i, 1] += ty
        torque[i, 2] += tz


@njit(**KERNEL)
def plate_forces(pos, vel, omega, radius, force, torque, box_lo, box_hi, box_vel,
                 cand_s, cand_p, n_cand, plate_shear, plate_normal, plate_fn, plate_ft, coef, dt):
    """Add the contact forces of the plates (axis-aligned boxes) on the candidate spheres.

    Candidates are active spheres only (every removal triggers a rebuild)."""
    kn, kt, cn, ct, mu = coef[1, KN], coef[1, KT], coef[1, CN], coef[1, CT], coef[1, MU]
    for c in range(n_cand):
        i = cand_s[c]
        p = cand_p[c]
        px = min(max(pos[i, 0], box_lo[p, 0]), box_hi[p, 0])
        py = min(max(pos[i, 1], box_lo[p, 1]), box_hi[p, 1])
        pz = min(max(pos[i, 2], box_lo[p, 2]), box_hi[p, 2])
        dx = pos[i, 0] - px
        dy = pos[i, 1] - py
        dz = pos[i, 2] - pz
        d2 = dx * dx + dy * dy + dz * dz
        r = radius[i]
        if d2 > r * r:
            if plate_normal[i, p, 0] != 0.0 or plate_normal[i, p, 1] != 0.0 or plate_normal[i, p, 2] != 0.0:
                plate_fn[i, p] = 0.0
                for q in range(3):
                    plate_shear[i, p, q] = 0.0
                    plate_normal[i, p, q] = 0.0
                    plate_ft[i, p, q] = 0.0
            continue
        if d2 > 0.0:
            dist = math.sqrt(d2)
            nx = dx / dist
            ny = dy / dist
            nz = dz / dist
        else:
            # centre inside the box (deep penetration, should not happen): out through the nearest face
            best = np.inf
            axis = 0
            sign = 1.0
            for k in range(3):
                lo_gap = pos[i, k] - box_lo[p, k]
                hi_gap = box_hi[p, k] - pos[i, k]
                if lo_gap < best:
                    best, axis, sign = lo_gap, k, -1.0
                if hi_gap < best:
                    best, axis, sign = hi_gap, k, 1.0
            nx = sign if axis == 0 else 0.0
            ny = sign if axis == 1 else 0.0
            nz = sign if axis == 2 else 0.0
            dist = -best
        delta = r - dist
        fn, fsx, fsy, fsz, ftx, fty, ftz, fx, fy, fz, tx, ty, tz = wall_law(
            nx, ny, nz, delta, r - 0.5 * delta, box_vel[p, 0], box_vel[p, 1], box_vel[p, 2],
            plate_normal[i, p, 0], plate_normal[i, p, 1], plate_normal[i, p, 2],
            plate_shear[i, p, 0], plate_shear[i, p, 1], plate_shear[i, p, 2], vel[i, 0], vel[i, 1], vel[i, 2],
            omega[i, 0], omega[i, 1], omega[i, 2], kn, kt, cn, ct, mu, dt)
        force[i, 0] += fx
        force[i, 1] += fy
        force[i, 2] += fz
        torque[i, 0] += tx
        torque[i, 1] += ty
        torque[i, 2] += tz
        plate_fn[i, p] = fn
        plate_shear[i, p, 0] = fsx
        plate_shear[i, p, 1] = fsy
        plate_shear[i, p, 2] = fsz
        plate_normal[i, p, 0] = nx
        plate_normal[i, p, 1] = ny
        plate_normal[i, p, 2] = nz
        plate_ft[i, p, 0] = ftx
        plate_ft[i, p, 1] = fty
        plate_ft[i, p, 2] = ftz
