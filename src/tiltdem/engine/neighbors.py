"""Neighbour search: a Verlet pair list built from a cell list, linear in the number of spheres.

A pair (i, j), i < j, enters the list when the gap between the two spheres is below ``skin``. The
list stays valid while no sphere has moved more than skin/2 since it was built (the run loop checks
this every step), so every touching pair is always in it.

The tangential spring of a contact lives with its pair. On a rebuild the new list is produced in
lexicographic (i, j) order, like the old one, and the springs (and previous normals) are carried
over by a merge of the two sorted lists: tangential history survives any number of rebuilds, and
the order in which forces are summed does not depend on when rebuilds happen.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..numerics import KERNEL


@njit(**KERNEL)
def _cell_grid(pos, active, cell_size, max_cells):
    """Bounding box of the active spheres and a grid of cubic cells of at least ``cell_size``."""
    n = pos.shape[0]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(n):
        if active[i]:
            for k in range(3):
                v = pos[i, k]
                if v < lo[k]:
                    lo[k] = v
                if v > hi[k]:
                    hi[k] = v
    dims = np.ones(3, dtype=np.int64)
    size = cell_size
    if lo[0] > hi[0]:  # no active sphere
        return lo, dims, size
    while True:
        total = 1
        for k in range(3):
            dims[k] = int((hi[k] - lo[k]) / size) + 1
            total *= dims[k]
        if total <= max_cells:
            break
        size *= 1.5  # spheres far apart: coarser cells keep the grid small; still correct
    return lo, dims, size


@njit(**KERNEL)
def build_pair_list(pos, radius, active, skin, out_i, out_j):
    """Write every pair (i < j) of active spheres whose gap is below ``skin`` into out_i, out_j.

    Pairs come sorted by (i, j). Returns the number of pairs, or minus the number needed when the
    output arrays are too small (nothing valid is written then).
    """
    n = pos.shape[0]
    rmax = 0.0
    n_active = 0
    for i in range(n):
        if active[i]:
            n_active += 1
            if radius[i] > rmax:
                rmax = radius[i]
    if n_active < 2:
        return 0
    lo, dims, size = _cell_grid(pos, active, 2.0 * rmax + skin, 4 * n_active + 64)
    ncell = dims[0] * dims[1] * dims[2]
    cell_of = np.empty(n, dtype=np.int64)
    count = np.zeros(ncell + 1, dtype=np.int64)
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    cz = np.empty(n, dtype=np.int64)
    for i in range(n):
        if active[i]:
            ix = min(int((pos[i, 0] - lo[0]) / size), dims[0] - 1)
            iy = min(int((pos[i, 1] - lo[1]) / size), dims[1] - 1)
            iz = min(int((pos[i, 2] - lo[2]) / size), dims[2] - 1)
            cx[i] = ix
            cy[i] = iy
            cz[i] = iz
            c = (ix * dims[1] + iy) * dims[2] + iz
            cell_of[i] = c
            count[c + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]  # now count[c] is where cell c starts in members
    members = np.empty(n_active, dtype=np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        if active[i]:
            c = cell_of[i]
            members[fill[c]] = i
            fill[c] += 1
    row = np.empty(256, dtype=np.int64)
    n_pairs = 0
    overflow = False
    capacity = out_i.shape[0]
    for i in range(n):
        if not active[i]:
            continue
        m = 0
        for ix in range(max(cx[i] - 1, 0), min(cx[i] + 2, dims[0])):
            for iy in range(max(cy[i] - 1, 0), min(cy[i] + 2, dims[1])):
                for iz in range(max(cz[i] - 1, 0), min(cz[i] + 2, dims[2])):
                    c = (ix * dims[1] + iy) * dims[2] + iz
                    for q in range(count[c], count[c + 1]):
                        j = members[q]
                        if j <= i:
                            continue
                        dx = pos[j, 0] - pos[i, 0]
                        dy = pos[j, 1] - pos[i, 1]
                        dz = pos[j, 2] - pos[i, 2]
                        cut = radius[i] + radius[j] + skin
                        if dx * dx + dy * dy + dz * dz < cut * cut:
                            if m == row.shape[0]:
                                bigger = np.empty(2 * m, dtype=np.int64)
                                bigger[:m] = row
                                row = bigger
                            row[m] = j
                            m += 1
        # insertion sort: rows are short (a dozen neighbours at most for equal spheres)
        for a in range(1, m):
            v = row[a]
            b = a - 1
            while b >= 0 and row[b] > v:
                row[b + 1] = row[b]
                b -= 1
            row[b + 1] = v
        for a in range(m):
            if n_pairs < capacity:
                out_i[n_pairs] = i
                out_j[n_pairs] = row[a]
            else:
                overflow = True
            n_pairs += 1
    if overflow:
        return -n_pairs
    return n_pairs


@njit(**KERNEL)
def carry_history(pairs, n_old, scratch, n_new):
    """Copy each pair's spring, previous normal and last forces from the old sorted list
    (``pairs``, ``n_old`` rows) to the new one (``scratch.tmp_*``, ``n_new`` rows).

    Pairs absent from the old list start fresh (zero spring, zero normal = "no previous normal",
    zero forces). The forces are outputs of the last step (the next step overwrites them), carried
    so that a measurement right after a rebuild still sees them.
    """
    a = 0
    for b in range(n_new):
        bi = scratch.tmp_i[b]
        bj = scratch.tmp_j[b]
        while a < n_old and (pairs.i[a] < bi or (pairs.i[a] == bi and pairs.j[a] < bj)):
            a += 1
        if a < n_old and pairs.i[a] == bi and pairs.j[a] == bj:
            for k in range(3):
                scratch.tmp_shear[b, k] = pairs.shear[a, k]
                scratch.tmp_normal[b, k] = pairs.normal[a, k]
                scratch.tmp_ft[b, k] = pairs.ft[a, k]
            scratch.tmp_fn[b] = pairs.fn[a]
        else:
            for k in range(3):
                scratch.tmp_shear[b, k] = 0.0
                scratch.tmp_normal[b, k] = 0.0
                scratch.tmp_ft[b, k] = 0.0
            scratch.tmp_fn[b] = 0.0


@njit(**KERNEL)
def build_plate_candidates(pos, radius, active, box_lo, box_hi, skin, out_s, out_p):
    """Every (sphere, plate) with gap below ``skin``, sphere-major order. Returns the count.

    ``box_lo``/``box_hi`` are the plates' corners (axis-aligned boxes). ``out_s`` must hold
    n_spheres * n_plates entries, which bounds the count.
    """
    n = pos.shape[0]
    n_boxes = box_lo.shape[0]
    m = 0
    for i in range(n):
        if not active[i]:
            continue
        for p in range(n_boxes):
            d2 = 0.0
            for k in range(3):
                v = pos[i, k]
                if v < box_lo[p, k]:
                    d2 += (box_lo[p, k] - v) ** 2
                elif v > box_hi[p, k]:
                    d2 += (v - box_hi[p, k]) ** 2
            cut = radius[i] + skin
            if d2 < cut * cut:
                out_s[m] = i
                out_p[m] = p
                m += 1
    return m


def default_skin(radius: float) -> float:
    """Default Verlet skin [m]: a fifth of a radius; a sphere moving at 0.1 m/s rebuilds every 0.02 s."""
    return 0.2 * radius

