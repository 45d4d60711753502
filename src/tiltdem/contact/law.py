"""The linear viscoelastic contact law with incremental tangential spring and Coulomb cap.

Small Numba functions of scalars only, inlined into the force kernels. They follow YADE's
``Law2_ScGeom_ViscElPhys_Basic`` step by step (docs/physics.md, "Contact law"):

1. the stored tangential spring is rotated with the contact (``rotate_shear``);
2. it is incremented by kt dt v_s, with v_s the tangential relative velocity at the contact point;
3. the normal force N = max(kn delta + cn v_n, 0) is never attractive (elastic and viscous parts
   clamped together);
4. if |F_s| > mu N the stored spring is truncated to the cone and no viscous shear is added;
   otherwise the viscous shear ct v_s is added (not stored), so the total may exceed mu N while the
   contact sticks.

For the energy balance (``engine.energy``) ``viscoelastic_force_slip`` also returns the energy the
Coulomb cap takes (the capped force times the slip); ``viscoelastic_force`` is the same law without it.

Sign conventions: n is the unit normal from body 1 to body 2, v is the velocity of body 1 relative
to body 2 at the contact point, v_n = n.v > 0 when approaching. The returned force acts on body 2;
body 1 receives its opposite.
"""

from __future__ import annotations

import math

from numba import njit

from ..numerics import KERNEL


@njit(inline="always", **KERNEL)
def rotate_shear(fsx, fsy, fsz, nox, noy, noz, nx, ny, nz, wsum_n, dt):
    """YADE's first-order rotation of the stored shear (ScGeom::rotate).

    (no) is the normal of the previous step, (n) the current one, ``wsum_n`` = n_old . (w1 + w2).
    Returns the rotated shear. It neither preserves the norm nor re-projects on the tangent plane,
    exactly as YADE.
    """
    # a = n_old x n_new ; Fs <- Fs - Fs x a
    ax = noy * nz - noz * ny
    ay = noz * nx - nox * nz
    az = nox * ny - noy * nx
    fx = fsx - (fsy * az - fsz * ay)
    fy = fsy - (fsz * ax - fsx * az)
    fz = fsz - (fsx * ay - fsy * ax)
    # twist t = (dt/2)(n_old . (w1 + w2)) n_old ; Fs <- Fs - Fs x t
    s = 0.5 * dt * wsum_n
    tx = s * nox
    ty = s * noy
    tz = s * noz
    gx = fx - (fy * tz - fz * ty)
    gy = fy - (fz * tx - fx * tz)
    gz = fz - (fx * ty - fy * tx)
    return gx, gy, gz


@njit(inline="always", **KERNEL)
def viscoelastic_force(delta, nx, ny, nz, vx, vy, vz, fsx, fsy, fsz, kn, kt, cn, ct, mu, dt):
    """One step of the law for a contact with overlap ``delta`` >= 0 [m].

    Inputs: normal n, relative velocity v [m/s] of body 1 w.r.t. body 2 at the contact point, the
    stored (already rotated) shear spring fs [N], and the coefficients.
    Returns (N, fsx, fsy, fsz, ftx, fty, ftz): the normal force magnitude [N], the new stored shear
    spring and the total tangential force (spring + viscous) on body 2 [N].
    """
    fn, fsx, fsy, fsz, ftx, fty, ftz, _ = viscoelastic_force_slip(delta, nx, ny, nz, vx, vy, vz, fsx, fsy, fsz,
                                                                  kn, kt, cn, ct, mu, dt)
    return fn, fsx, fsy, fsz, ftx, fty, ftz


@njit(inline="always", **KERNEL)
def viscoelastic_force_slip(delta, nx, ny, nz, vx, vy, vz, fsx, fsy, fsz, kn, kt, cn, ct, mu, dt):
    """``viscoelastic_force`` and, last, the energy [J] the Coulomb cap takes this step: the capped
    spring force times the slip, mu N (|F_s trial| - mu N) / k_t (0 while the contact sticks)."""
    vn = nx * vx + ny * vy + nz * vz
    vsx = vx - vn * nx
    vsy = vy - vn * ny
    vsz = vz - vn * nz
    fsx += kt * dt * vsx
    fsy += kt * dt * vsy
    fsz += kt * dt * vsz
    fn = kn * delta + cn * vn
    if fn < 0.0:
        fn = 0.0
    cap = mu * fn
    fs2 = fsx * fsx + fsy * fsy + fsz * fsz
    if fs2 > cap * cap:
        norm = math.sqrt(fs2)
        scale = cap / norm
        fsx *= scale
        fsy *= scale
        fsz *= scale
        return fn, fsx, fsy, fsz, fsx, fsy, fsz, (cap * (norm - cap) / kt if kt > 0.0 else 0.0)
    return fn, fsx, fsy, fsz, fsx + ct * vsx, fsy + ct * vsy, fsz + ct * vsz, 0.0
