"""Per-sphere coordination number z_i and elastic energy E_i, counting lateral contacts only.

Lateral contacts are sphere-sphere and sphere-fence (plate) contacts, never the floor. A contact
counts while its overlap delta > ``threshold`` (default 0; docs/physics.md, "Protocol"). Its elastic energy is
(1/2) kn delta^2 (the paper's definition; the tangential spring is not counted). E_i takes half of
each of its sphere-sphere contacts' energy and all of its fence contacts'.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..numerics import KERNEL


@njit(**KERNEL)
def lateral_fields(pos, radius, active, pair_i, pair_j, box_lo, box_hi, cand_s, cand_p, kn_sphere, kn_wall, threshold):
    """Return (z, E, n_fence) per sphere: lateral contact count, elastic energy [J], fence contacts.

    pos [m], radius [m], active: per sphere; (pair_i, pair_j): the sphere pairs to test; (cand_s,
    cand_p): the (sphere, plate) pairs to test, plate p the box box_lo[p]..box_hi[p] [m]; kn [N/m]
    of the sphere-sphere and sphere-wall laws; threshold [m]."""
    n_pairs = pair_i.shape[0]
    n_cand = cand_s.shape[0]
    n = pos.shape[0]
    z = np.zeros(n, dtype=np.int64)
    e = np.zeros(n)
    n_fence = np.zeros(n, dtype=np.int64)
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        if not (active[i] and active[j]):
            continue
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        delta = radius[i] + radius[j] - math.sqrt(dx * dx + dy * dy + dz * dz)
        if delta > threshold:
            z[i] += 1
            z[j] += 1
            half = 0.25 * kn_sphere * delta * delta
            e[i] += half
            e[j] += half
    for c in range(n_cand):
        i = cand_s[c]
        p = cand_p[c]
        if not active[i]:
            continue
        d2 = 0.0
        for q in range(3):
            v = min(max(pos[i, q], box_lo[p, q]), box_hi[p, q])
            d2 += (pos[i, q] - v) ** 2
        delta = radius[i] - math.sqrt(d2)
        if delta > threshold:
            z[i] += 1
            n_fence[i] += 1
            e[i] += 0.5 * kn_wall * delta * delta
    return z, e, n_fence


def scene_fields(scene, threshold: float = 0.0):
    """z_i, E_i [J] and fence-contact count of every sphere of a ``Scene`` (inactive ones get 0)."""
    pair_i, pair_j, cand_s, cand_p = scene.neighbour_lists()
    box_lo, box_hi = scene.plates()
    return lateral_fields(scene.pos, scene.radius, scene.active, pair_i, pair_j, box_lo, box_hi, cand_s, cand_p,
                          scene.contact.sphere.kn, scene.contact.wall.kn, threshold)
