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
def lateral_fields(pos, radius, active, pair_i, pair_j, n_pairs, box_lo, box_hi, cand_s, cand_p, n_cand,
                   kn_sphere, kn_wall, threshold):
    """Return (z, E, n_fence) per sphere: lateral contact count, elastic energy [J], fence contacts."""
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
    from ..engine import loop as L

    scene.refresh_neighbours()
    c = scene.counters
    return lateral_fields(scene.pos, scene.radius, scene.active, scene.pair_i, scene.pair_j, int(c[L.C_NPAIRS]),
                          scene.box_lo, scene.box_hi, scene.cand_s, scene.cand_p, int(c[L.C_NCAND]),
                          scene.coef[0, 0], scene.coef[1, 0], threshold)
