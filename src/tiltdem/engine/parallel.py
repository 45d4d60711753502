"""Threaded sphere-sphere forces whose result does not depend on the number of threads.

Two passes instead of the serial kernel's one:

1. ``pair_forces_split`` (parallel over pairs): each pair's force on body 2 (the force on body 1 is
   its opposite) and both torques go to per-pair buffers ``pf``, ``pti``, ``ptj``; the springs are
   updated as in ``forces.pair_forces``. No two threads write the same element.
2. ``gather_pair_forces`` (parallel over spheres): each sphere adds the contributions of its pairs in
   ascending pair order, through the adjacency ``adj_start``/``adj_k`` built after every
   neighbour-list rebuild (``build_adjacency``).

Every sphere's sum is taken in one fixed order, so the forces, and the whole trajectory, are
bit-identical for 1, 2 or any number of threads. They are not bit-identical to the serial kernel
(``forces.pair_forces``, used when ``threads = 1``): there the per-pair torque is fused into the sum
(FMA contraction), here it is rounded first. Both are the same physics; the collapse being chaotic,
runs with and without threads follow different (equally valid) trajectories.
"""

from __future__ import annotations

from numba import njit, prange

from ..numerics import KERNEL
from .forces import CN, CT, KN, KT, MU, sphere_pair_law

PARALLEL = dict(KERNEL, parallel=True)


@njit(**KERNEL)
def build_adjacency(n, pair_i, pair_j, n_pairs, adj_start, adj_k):
    """For every sphere, the indices k of its pairs in ascending order: adj_k[adj_start[s]:adj_start[s+1]]."""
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
        adj_k[fill[i]] = k
        fill[i] += 1
        adj_k[fill[j]] = k
        fill[j] += 1


@njit(**PARALLEL)
def pair_forces_split(pos, vel, omega, radius, pair_i, pair_j, n_pairs, pair_shear, pair_normal, pair_fn, pair_ft,
                      coef, dt, pf, pti, ptj):
    """``forces.sphere_pair_law`` for every pair, into per-pair force and torque buffers."""
    kn = coef[0, KN]
    kt = coef[0, KT]
    cn = coef[0, CN]
    ct = coef[0, CT]
    mu = coef[0, MU]
    for k in prange(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        rsum = radius[i] + radius[j]
        r2 = dx * dx + dy * dy + dz * dz
        if r2 > rsum * rsum:
            if pair_fn[k] != 0.0 or pair_normal[k, 0] != 0.0 or pair_normal[k, 1] != 0.0 or pair_normal[k, 2] != 0.0:
                for q in range(3):
                    pair_shear[k, q] = 0.0
                    pair_normal[k, q] = 0.0
                    pair_ft[k, q] = 0.0
                pair_fn[k] = 0.0
            for q in range(3):
                pf[k, q] = 0.0
                pti[k, q] = 0.0
                ptj[k, q] = 0.0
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
        pf[k, 0] = fx
        pf[k, 1] = fy
        pf[k, 2] = fz
        cx = ny * fz - nz * fy
        cy = nz * fx - nx * fz
        cz = nx * fy - ny * fx
        pti[k, 0] = -a1 * cx
        pti[k, 1] = -a1 * cy
        pti[k, 2] = -a1 * cz
        ptj[k, 0] = a2 * cx
        ptj[k, 1] = a2 * cy
        ptj[k, 2] = a2 * cz


@njit(**PARALLEL)
def gather_pair_forces(n, pair_i, adj_start, adj_k, pf, pti, ptj, force, torque):
    """Add to every sphere the forces and torques of its pairs, in ascending pair order."""
    for s in prange(n):
        for a in range(adj_start[s], adj_start[s + 1]):
            k = adj_k[a]
            if pair_i[k] == s:
                for q in range(3):
                    force[s, q] -= pf[k, q]
                    torque[s, q] += pti[k, q]
            else:
                for q in range(3):
                    force[s, q] += pf[k, q]
                    torque[s, q] += ptj[k, q]
