"""Contact detection and forces for one time step: sphere-sphere, sphere-floor, sphere-plate.

Geometry follows YADE's ScGeom functors (docs/physics.md, "Contact law"); the force comes from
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

Coefficient rows: ``coef[0]`` sphere-sphere, ``coef[1]`` sphere-wall; columns KN, KT, CN, CT, MU
(``contact.parameters.ContactLaw.coefficient_table``, where the layout is defined).

Here: the laws as scalar functions (``sphere_pair_law``, ``wall_law``, ``floor_law``: ``wall_law``
written out for the floor's fixed normal, ``plate_geometry``) and the serial pair loop
(``pair_forces``). The floor and plate contacts are applied sphere by sphere in the sphere pass of
``engine.passes``, as is the threaded pair loop.
"""

from __future__ import annotations

import math

from numba import njit

from ..contact.law import rotate_shear, viscoelastic_force_slip
from ..contact.parameters import CN, CT, KN, KT, MU  # noqa: F401 (re-exported)
from ..numerics import KERNEL

# per-pair energy scratch (engine.energy): written by the pair pass
EP_DELTA, EP_SLIP = 0, 1


@njit(inline="always", **KERNEL)
def spring_energy(fsx, fsy, fsz, kt):
    """Energy [J] of a tangential spring holding force fs [N]: |fs|^2 / (2 kt) (0 if kt = 0)."""
    if kt > 0.0:
        return (fsx * fsx + fsy * fsy + fsz * fsz) / (2.0 * kt)
    return 0.0


@njit(inline="always", **KERNEL)
def sphere_pair_law(dx, dy, dz, r2, ri, rj, vix, viy, viz, vjx, vjy, vjz, wix, wiy, wiz, wjx, wjy, wjz,
                    nox, noy, noz, fsx, fsy, fsz, kn, kt, cn, ct, mu, dt):
    """One sphere-sphere contact (scalars only): d = x_j - x_i with |d|^2 = r2 <= (ri + rj)^2, the
    velocities and spins of both, the previous normal and the stored spring.

    Returns (n (3), a1, a2, fn, new spring (3), total tangential force (3), delta, slip): the force on
    body j is fn n + ft, its opposite on i; the torques are -a1 (n x F) on i and a2 (n x F) on j;
    delta [m] the overlap, slip [J] the energy the Coulomb cap took (for the energy balance).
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
    fn, fsx, fsy, fsz, ftx, fty, ftz, slip = viscoelastic_force_slip(delta, nx, ny, nz, vx, vy, vz, fsx, fsy, fsz,
                                                                     kn, kt, cn, ct, mu, dt)
    return nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz, delta, slip


@njit(inline="always", **KERNEL)
def pair_gap(i, j, pos, radius):
    """Spheres i, j (scalars, arrays only read): d = x_j - x_i (3), R_i + R_j and |d|^2."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    return dx, dy, dz, radius[i] + radius[j], dx * dx + dy * dy + dz * dz


@njit(inline="always", **KERNEL)
def law_of_pair(k, i, j, dx, dy, dz, r2, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn, ct, mu, dt):
    """``sphere_pair_law`` for pair k of spheres i, j (gap from ``pair_gap``), reading their
    velocities, spins and radii and the pair's previous normal and spring (arrays only read)."""
    return sphere_pair_law(
        dx, dy, dz, r2, radius[i], radius[j], vel[i, 0], vel[i, 1], vel[i, 2], vel[j, 0], vel[j, 1], vel[j, 2],
        omega[i, 0], omega[i, 1], omega[i, 2], omega[j, 0], omega[j, 1], omega[j, 2],
        pair_normal[k, 0], pair_normal[k, 1], pair_normal[k, 2], pair_shear[k, 0], pair_shear[k, 1], pair_shear[k, 2],
        kn, kt, cn, ct, mu, dt)


@njit(inline="always", **KERNEL)
def pair_state_and_load(k, pair_shear, pair_normal, pair_fn, pair_ft, nx, ny, nz, fn, fsx, fsy, fsz, ftx, fty, ftz):
    """Pair k's new state into the pair arrays of ``Pairs``. Returns the force on its sphere j,
    F = fn n + ft [N] (3; sphere i gets -F), and n x F [N] (3): the torques are T_i = -c1 x F =
    -a1 (n x F) and T_j = c2 x F = a2 (n x F)."""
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
    return fx, fy, fz, ny * fz - nz * fy, nz * fx - nx * fz, nx * fy - ny * fx


@njit(inline="always", **KERNEL)
def add_load(s, force, torque, fx, fy, fz, a, cx, cy, cz):
    """Add a pair's share to sphere s: the force (fx, fy, fz) [N] and the torque a (cx, cy, cz)
    [N m], lever arm a [m] times n x F. Sphere i of a pair takes -F and -a1: x + (-f) and
    x + (-a1) c are the bits of x - f and x - a1 c, fused or not."""
    force[s, 0] += fx
    force[s, 1] += fy
    force[s, 2] += fz
    torque[s, 0] += a * cx
    torque[s, 1] += a * cy
    torque[s, 2] += a * cz


@njit(inline="always", **KERNEL)
def store_pair(k, i, j, pairs, force, torque, nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz):
    """Pair k's new state into ``pairs`` and its force and torques added to spheres i and j."""
    fx, fy, fz, cx, cy, cz = pair_state_and_load(k, pairs.shear, pairs.normal, pairs.fn, pairs.ft, nx, ny, nz, fn,
                                                 fsx, fsy, fsz, ftx, fty, ftz)
    add_load(j, force, torque, fx, fy, fz, a2, cx, cy, cz)
    add_load(i, force, torque, -fx, -fy, -fz, -a1, cx, cy, cz)


@njit(inline="always", **KERNEL)
def erase_pair(k, pair_shear, pair_normal, pair_fn, pair_ft):
    """Pair k is not touching: its interaction, if there was one, is erased (the pair arrays of
    ``Pairs``, not the bundle: the threaded pass uses it too)."""
    if pair_fn[k] != 0.0 or pair_normal[k, 0] != 0.0 or pair_normal[k, 1] != 0.0 or pair_normal[k, 2] != 0.0:
        for q in range(3):
            pair_shear[k, q] = 0.0
            pair_normal[k, q] = 0.0
            pair_ft[k, q] = 0.0
        pair_fn[k] = 0.0


@njit(**KERNEL)
def pair_forces(spheres, pairs, n_pairs, coef, dt, e_pair=None, asleep=None):
    """Add the sphere-sphere contact forces and torques of the first ``n_pairs`` pairs of ``pairs``
    to ``spheres.force``, ``spheres.torque`` (``engine.state`` bundles; ``coef`` its Params.coef).

    The list holds active spheres only (every removal triggers a rebuild). A fresh contact has a
    zero spring and a zero previous normal, which the rotation leaves zero. With ``e_pair`` (the
    energy balance, ``engine.energy``) every pair also writes its overlap (-1 without contact) and
    the energy its spring lost (Coulomb cap, or erased) to ``e_pair[k, EP_DELTA]``, ``[k, EP_SLIP]``.
    With ``asleep`` (``Sleep.asleep``, ``engine.sleep``) a pair of two sleeping spheres is skipped:
    it is frozen, its stored state and forces stay as they are.

    Two touching pairs in a row are computed together (their two laws are independent, so the CPU
    overlaps them; about 10 % faster on the settled monolayer) and then added in list order, so the
    sums, and the bits, are those of one pair at a time.
    """
    pos, vel, omega, radius, force, torque = (spheres.pos, spheres.vel, spheres.omega, spheres.radius, spheres.force,
                                              spheres.torque)
    pair_i, pair_j, pair_shear, pair_normal = pairs.i, pairs.j, pairs.shear, pairs.normal
    kn = coef[0, KN]
    kt = coef[0, KT]
    cn = coef[0, CN]
    ct = coef[0, CT]
    mu = coef[0, MU]
    k = 0
    while k < n_pairs:
        i = pair_i[k]
        j = pair_j[k]
        if asleep is not None and asleep[i] != 0 and asleep[j] != 0:
            k += 1
            continue
        dx, dy, dz, rsum, r2 = pair_gap(i, j, pos, radius)
        # the next pair: if both touch (and neither is frozen), the two laws are computed together
        k2 = k + 1
        two = False
        if k2 < n_pairs and r2 <= rsum * rsum:
            i2 = pair_i[k2]
            j2 = pair_j[k2]
            dx2, dy2, dz2, rsum2, r22 = pair_gap(i2, j2, pos, radius)
            two = r22 <= rsum2 * rsum2 and (asleep is None or asleep[i2] == 0 or asleep[j2] == 0)
        if two:
            nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz, delta, slip = (
                law_of_pair(k, i, j, dx, dy, dz, r2, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn, ct, mu, dt))
            nx2, ny2, nz2, a12, a22, fn2, fsx2, fsy2, fsz2, ftx2, fty2, ftz2, delta2, slip2 = (
                law_of_pair(k2, i2, j2, dx2, dy2, dz2, r22, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn, ct, mu, dt))
            if e_pair is not None:
                e_pair[k, EP_DELTA] = delta
                e_pair[k, EP_SLIP] = slip
                e_pair[k2, EP_DELTA] = delta2
                e_pair[k2, EP_SLIP] = slip2
            store_pair(k, i, j, pairs, force, torque, nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz)
            store_pair(k2, i2, j2, pairs, force, torque, nx2, ny2, nz2, a12, a22, fn2, fsx2, fsy2, fsz2, ftx2, fty2,
                       ftz2)
            k += 2
            continue
        if r2 > rsum * rsum:
            if e_pair is not None:
                e_pair[k, EP_DELTA] = -1.0
                e_pair[k, EP_SLIP] = spring_energy(pair_shear[k, 0], pair_shear[k, 1], pair_shear[k, 2], kt)
            erase_pair(k, pair_shear, pair_normal, pairs.fn, pairs.ft)
            k += 1
            continue
        nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz, delta, slip = (
            law_of_pair(k, i, j, dx, dy, dz, r2, vel, omega, radius, pair_normal, pair_shear, kn, kt, cn, ct, mu, dt))
        if e_pair is not None:
            e_pair[k, EP_DELTA] = delta
            e_pair[k, EP_SLIP] = slip
        store_pair(k, i, j, pairs, force, torque, nx, ny, nz, a1, a2, fn, fsx, fsy, fsz, ftx, fty, ftz)
        k += 1


@njit(inline="always", **KERNEL)
def wall_law(nx, ny, nz, delta, arm, wvx, wvy, wvz, nox, noy, noz, fsx, fsy, fsz,
             vx, vy, vz, wx, wy, wz, kn, kt, cn, ct, mu, dt):
    """A wall (body 1: velocity wv, no spin) touching a sphere (body 2: velocity v, spin w).

    Scalars only. n: normal from wall to sphere; arm: lever arm (branch c2 = -arm n); no: the previous
    normal (zero for a fresh contact); fs: the stored spring. Returns (fn, new spring (3), total
    tangential force (3), force on the sphere (3), torque on the sphere (3), slip): slip [J] is the
    energy the Coulomb cap took (for the energy balance).
    """
    # relative velocity: v_wall - (v + w x c2), with c2 = -arm n
    rvx = wvx - (vx - arm * (wy * nz - wz * ny))
    rvy = wvy - (vy - arm * (wz * nx - wx * nz))
    rvz = wvz - (vz - arm * (wx * ny - wy * nx))
    wsum_n = nox * wx + noy * wy + noz * wz
    fsx, fsy, fsz = rotate_shear(fsx, fsy, fsz, nox, noy, noz, nx, ny, nz, wsum_n, dt)
    fn, fsx, fsy, fsz, ftx, fty, ftz, slip = viscoelastic_force_slip(delta, nx, ny, nz, rvx, rvy, rvz, fsx, fsy, fsz,
                                                                     kn, kt, cn, ct, mu, dt)
    fx = fn * nx + ftx
    fy = fn * ny + fty
    fz = fn * nz + ftz
    # T = c2 x F = -arm (n x F)
    tx = -arm * (ny * fz - nz * fy)
    ty = -arm * (nz * fx - nx * fz)
    tz = -arm * (nx * fy - ny * fx)
    return fn, fsx, fsy, fsz, ftx, fty, ftz, fx, fy, fz, tx, ty, tz, slip


@njit(inline="always", **KERNEL)
def floor_law(delta, arm, wvx, wvy, wvz, fsx, fsy, fsz, vx, vy, vz, wx, wy, wz, kn, kt, cn, ct, mu, dt):
    """``wall_law`` for the floor, whose normal is +z and never turns (n = previous normal = +z),
    written out: the same operations less the products by the normal's zeros and ones, about a
    third of the work. (The spring's z component stays 0 in a run: it starts at 0 and neither the
    twist about z nor the tangential increments change it; it is carried all the same.)

    Returns what ``wall_law`` returns: (fn, spring (3), tangential force (3), force (3), torque (3), slip).
    """
    # relative velocity v_wall - (v + w x c2), c2 = -arm n: (wvx - (vx - arm wy), wvy - (vy + arm wx), wvz - vz)
    rvx = wvx - (vx - arm * wy)
    rvy = wvy - (vy + arm * wx)
    vn = wvz - vz  # its normal part; the tangential part is (rvx, rvy, 0)
    # the spring's rotation: no tilt (n = previous n), the twist (dt/2) wz about z
    s = 0.5 * dt * wz
    gx = fsx - fsy * s
    gy = fsy + fsx * s
    gz = fsz
    # the law (contact.law.viscoelastic_force_slip with n = +z)
    gx += kt * dt * rvx
    gy += kt * dt * rvy
    fn = kn * delta + cn * vn
    if fn < 0.0:
        fn = 0.0
    cap = mu * fn
    fs2 = gx * gx + gy * gy + gz * gz
    if fs2 > cap * cap:
        norm = math.sqrt(fs2)
        scale = cap / norm
        gx *= scale
        gy *= scale
        gz *= scale
        ftx = gx
        fty = gy
        slip = cap * (norm - cap) / kt if kt > 0.0 else 0.0
    else:
        ftx = gx + ct * rvx
        fty = gy + ct * rvy
        slip = 0.0
    ftz = gz
    fz = fn + ftz
    # force fn n + ft on the sphere; torque c2 x F = -arm (n x F) = (arm F_y, -arm F_x, 0)
    return fn, gx, gy, gz, ftx, fty, ftz, ftx, fty, fz, arm * fty, -arm * ftx, 0.0, slip


@njit(inline="always", **KERNEL)
def plate_geometry(x, y, z, r, lox, loy, loz, hix, hiy, hiz):
    """A sphere (centre x, y, z, radius r) and an axis-aligned box (corners lo, hi). Scalars only.

    Returns (touching, n (3), dist): p = the centre clamped to the box (face, edge and corner contacts
    alike), n = (x - p)/|x - p| from the box to the sphere, dist = |x - p|; the overlap is r - dist.
    A centre inside the box (deep penetration, should not happen) leaves through the nearest face.
    """
    dx = x - min(max(x, lox), hix)
    dy = y - min(max(y, loy), hiy)
    dz = z - min(max(z, loz), hiz)
    d2 = dx * dx + dy * dy + dz * dz
    if d2 > r * r:
        return False, 0.0, 0.0, 0.0, 0.0
    if d2 > 0.0:
        dist = math.sqrt(d2)
        return True, dx / dist, dy / dist, dz / dist, dist
    best, axis, sign = math.inf, 0, 1.0
    for k, lo_gap, hi_gap in ((0, x - lox, hix - x), (1, y - loy, hiy - y), (2, z - loz, hiz - z)):
        if lo_gap < best:
            best, axis, sign = lo_gap, k, -1.0
        if hi_gap < best:
            best, axis, sign = hi_gap, k, 1.0
    return True, (sign if axis == 0 else 0.0), (sign if axis == 1 else 0.0), (sign if axis == 2 else 0.0), -best
