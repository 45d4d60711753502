"""Per-sphere fields of a state: hexatic order psi6, and contacts split into in-row, inter-row, fence.

Lattice rows run along x (across the slope). A sphere-sphere contact is *in-row* when its branch
vector lies within 15 deg of the x axis, *inter-row* otherwise (the +-60 deg directions of a perfect
lattice). Fence contacts are what z_i counts beyond the sphere-sphere contacts.

psi6_i = | (1/N_i) sum_j exp(6 i theta_ij) | over the N_i neighbours j whose in-plane centre
distance is below ``cutoff`` (default 1.2 d, between the first (1 d) and second (sqrt 3 d)
neighbour shells of the lattice); 1 for a sphere whose neighbours sit on a hexagonal lattice,
0 for a sphere with no neighbour.

``sphere_fields(run, n)``: all of them for the spheres of one snapshot of a run (``tiltdem fields``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

IN_ROW_MAX_ANGLE = 15.0  # [deg] from the x axis


def pairs_within(position: np.ndarray, distance: float, block: int = 512) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All pairs (i < j) with centre distance below ``distance`` [m]: (i, j, distance). Brute force in
    blocks (O(N^2), fine for the paper's N0 <= 2370)."""
    n = position.shape[0]
    out_i, out_j, out_r = [], [], []
    for a in range(0, n, block):
        pa = position[a:a + block]
        diff = position[None, :, :] - pa[:, None, :]
        r = np.sqrt((diff ** 2).sum(axis=2))
        ii, jj = np.nonzero(r < distance)
        keep = jj > ii + a
        out_i.append(ii[keep] + a)
        out_j.append(jj[keep])
        out_r.append(r[ii[keep], jj[keep]])
    if not out_i:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_r)


def psi6(position: np.ndarray, d: float, cutoff: float = 1.2) -> np.ndarray:
    """Hexatic order |psi6| per sphere, from in-plane (x, y) neighbours within ``cutoff`` d."""
    xy = np.asarray(position)[:, :2]
    i, j, _ = pairs_within(np.column_stack([xy, np.zeros(len(xy))]), cutoff * d)
    dx, dy = xy[j, 0] - xy[i, 0], xy[j, 1] - xy[i, 1]
    phase = np.exp(6j * np.arctan2(dy, dx))  # the same for j -> i (angle + 180 deg)
    total = np.zeros(len(xy), dtype=complex)
    count = np.zeros(len(xy))
    np.add.at(total, i, phase)
    np.add.at(total, j, phase)
    np.add.at(count, i, 1)
    np.add.at(count, j, 1)
    out = np.zeros(len(xy))
    has = count > 0
    out[has] = np.abs(total[has] / count[has])
    return out


def contact_split(position: np.ndarray, z: np.ndarray, d: float, threshold: float = 0.0) -> pd.DataFrame:
    """Per sphere: in_row, inter_row, fence contact counts and z (= their sum as stored).

    Sphere-sphere contacts are those with overlap d - r_ij > ``threshold`` [m] (equal spheres).
    """
    i, j, r = pairs_within(position, d - threshold)
    dx = position[j, 0] - position[i, 0]
    dy = position[j, 1] - position[i, 1]
    angle = np.degrees(np.abs(np.arctan2(dy, dx)))
    angle = np.minimum(angle, 180.0 - angle)
    in_row = angle <= IN_ROW_MAX_ANGLE
    n = position.shape[0]
    n_in = np.bincount(i[in_row], minlength=n) + np.bincount(j[in_row], minlength=n)
    n_inter = np.bincount(i[~in_row], minlength=n) + np.bincount(j[~in_row], minlength=n)
    fence = np.maximum(np.asarray(z) - n_in - n_inter, 0)
    return pd.DataFrame({"in_row": n_in, "inter_row": n_inter, "fence": fence, "z": np.asarray(z)})


def contact_totals(position: np.ndarray, z: np.ndarray, d: float, threshold: float = 0.0) -> dict[str, float]:
    """Contacts in the whole state: in-row and inter-row pairs, fence contacts, and z_mean."""
    split = contact_split(position, z, d, threshold)
    return {"in_row": int(split["in_row"].sum()) // 2, "inter_row": int(split["inter_row"].sum()) // 2,
            "fence": int(split["fence"].sum()), "z_mean": float(np.mean(z)) if len(z) else math.nan}


@dataclass(frozen=True)
class SphereFields:
    """Per-sphere fields of one stored state of a run (``sphere_fields``)."""

    n: int  # the extraction whose snapshot it is
    t: float  # [s]
    table: pd.DataFrame  # id, x_over_d, y_over_d, in_row, inter_row, fence, z, E [J], psi6, speed [m/s]
    inside: np.ndarray  # (N,) bool: centre within the fence's footprint

    def report(self) -> str:
        """One line: the sphere counts, and z_mean, psi6_mean and the contacts of the spheres inside."""
        sub = self.table[self.inside]
        return (f"n = {self.n}, t = {self.t:.2f} s: {len(self.table)} spheres ({int(self.inside.sum())} inside); inside: "
                f"z_mean = {sub['z'].mean():.3f}, psi6_mean = {sub['psi6'].mean():.3f}, contacts in-row = "
                f"{int(sub['in_row'].sum())}, inter-row = {int(sub['inter_row'].sum())} (per-sphere counts), fence = "
                f"{int(sub['fence'].sum())}")


def sphere_fields(run, n: int | None = None) -> SphereFields:
    """z_i, E_i, psi6, speed and the contact split of every sphere of ``run`` (``analysis.run.Run``)
    in its snapshot n (default the last stored)."""
    n = n if n is not None else run.snapshot_numbers[-1]
    st = run.state_at(n)
    d = run.d
    df = contact_split(st.position, st.z, d, run.config.contact_threshold * d)  # [d] -> [m]
    df.insert(0, "id", st.id)
    df.insert(1, "x_over_d", st.position[:, 0] / d)
    df.insert(2, "y_over_d", st.position[:, 1] / d)
    df["E"] = st.E
    df["psi6"] = psi6(st.position, d)
    df["speed"] = st.speed
    inside = st.inside if st.inside is not None else run.fence.inside(st.position)
    return SphereFields(n, st.t, df, inside)
