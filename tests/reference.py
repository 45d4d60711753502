"""Slow, obviously correct NumPy twins of the force kernels, written from contact-law.md in vector form.

One contact at a time, with 3-vectors and np.cross; no unrolling, no shared code with the kernels.
"""

from __future__ import annotations

import numpy as np


def law(delta, n, v, fs, n_old, w_sum, kn, kt, cn, ct, mu, dt):
    """YADE's Law2_ScGeom_ViscElPhys_Basic for one contact (body 1 -> body 2).

    v: velocity of 1 relative to 2 at the contact point; fs: stored spring; n_old: previous normal
    (None for a fresh contact); w_sum: w1 + w2. Returns (N, new spring, total tangential force).
    """
    fs = np.array(fs, dtype=float)
    if n_old is None:
        fs = np.zeros(3)
    else:
        a = np.cross(n_old, n)
        fs = fs - np.cross(fs, a)
        t = 0.5 * dt * np.dot(n_old, w_sum) * n_old
        fs = fs - np.cross(fs, t)
    vn = np.dot(n, v)
    vs = v - vn * n
    fs = fs + kt * dt * vs
    N = max(kn * delta + cn * vn, 0.0)
    if np.dot(fs, fs) > (mu * N) ** 2:
        fs = fs * (mu * N / np.linalg.norm(fs))
        return N, fs, fs.copy()
    return N, fs, fs + ct * vs


def forces(pos, vel, omega, radius, pairs, pair_state, floor_z, floor_vel, floor_state, boxes, plate_state,
           coef, dt):
    """Forces and torques of one step, plus the new contact states.

    pairs: list of (i, j), i < j; pair_state[(i, j)] = (spring, previous normal or None);
    floor_state[i] = spring; boxes: list of (lo, hi, velocity); plate_state[(i, p)] = (spring, normal).
    coef: rows sphere-sphere, sphere-wall; columns kn, kt, cn, ct, mu.
    """
    n_s = pos.shape[0]
    F = np.zeros((n_s, 3))
    T = np.zeros((n_s, 3))
    new_pairs, new_floor, new_plates = {}, {}, {}
    kn, kt, cn, ct, mu = coef[0]
    for i, j in pairs:
        d = pos[j] - pos[i]
        dist = np.linalg.norm(d)
        delta = radius[i] + radius[j] - dist
        if delta < 0:
            continue
        n = d / dist
        cp = pos[i] + (radius[i] - delta / 2) * n
        c1, c2 = cp - pos[i], cp - pos[j]
        v = (vel[i] + np.cross(omega[i], c1)) - (vel[j] + np.cross(omega[j], c2))
        fs, n_old = pair_state.get((i, j), (np.zeros(3), None))
        N, fs, ft = law(delta, n, v, fs, n_old, omega[i] + omega[j], kn, kt, cn, ct, mu, dt)
        f = N * n + ft
        F[j] += f
        F[i] -= f
        T[i] += np.cross(c1, -f)
        T[j] += np.cross(c2, f)
        new_pairs[(i, j)] = (fs, n)
    kn, kt, cn, ct, mu = coef[1]
    for i in range(n_s):
        if floor_z is None:
            break
        delta = radius[i] - (pos[i, 2] - floor_z)
        if delta < 0:
            continue
        n = np.array([0.0, 0.0, 1.0])
        cp = np.array([pos[i, 0], pos[i, 1], floor_z])
        c2 = cp - pos[i]
        v = np.asarray(floor_vel) - (vel[i] + np.cross(omega[i], c2))
        fs = floor_state.get(i, np.zeros(3))
        N, fs, ft = law(delta, n, v, fs, n, omega[i], kn, kt, cn, ct, mu, dt)
        f = N * n + ft
        F[i] += f
        T[i] += np.cross(c2, f)
        new_floor[i] = fs
    for p, (lo, hi, bvel) in enumerate(boxes):
        for i in range(n_s):
            closest = np.clip(pos[i], lo, hi)
            d = pos[i] - closest
            dist = np.linalg.norm(d)
            delta = radius[i] - dist
            if delta < 0 or dist == 0:
                continue
            n = d / dist
            cp = pos[i] - (radius[i] - delta / 2) * n
            c2 = cp - pos[i]
            v = np.asarray(bvel) - (vel[i] + np.cross(omega[i], c2))
            fs, n_old = plate_state.get((i, p), (np.zeros(3), None))
            N, fs, ft = law(delta, n, v, fs, n_old, omega[i], kn, kt, cn, ct, mu, dt)
            f = N * n + ft
            F[i] += f
            T[i] += np.cross(c2, f)
            new_plates[(i, p)] = (fs, n)
    return F, T, new_pairs, new_floor, new_plates
