"""Time integration: YADE's leapfrog (NewtonIntegrator) for spheres.

Forces at step n use positions x^n and half-step velocities v^(n-1/2). Then, per sphere,
a = F/m + g (with optional Cundall damping), v^(n+1/2) = v^(n-1/2) + dt a, x^(n+1) = x^n + dt v^(n+1/2),
and likewise w += dt T/I for the spin. A sphere with an imposed velocity keeps its velocity and spin
exactly (all degrees of freedom blocked, as YADE's blockedDOFs='xyzXYZ') and is only advanced.
The initial velocity the user sets counts as v^(-1/2).

Cundall (YADE "NewtonIntegrator.damping") is off by default: per component,
a_k <- a_k (1 - lambda sgn(a_k (v_k + a_k dt/2))), gravity included, as YADE does.
"""

from __future__ import annotations

from numba import njit

from ..numerics import KERNEL


@njit(**KERNEL)
def damped(a, v, lam, dt):
    """Acceleration a after Cundall damping lambda, given the velocity v (scalars)."""
    if lam == 0.0:
        return a
    s = a * (v + 0.5 * a * dt)
    if s > 0.0:
        return a * (1.0 - lam)
    if s < 0.0:
        return a * (1.0 + lam)
    return a


@njit(**KERNEL)
def leapfrog(pos, vel, omega, force, torque, mass, inertia, active, imposed, gravity, dt, cundall,
             vmax, pos_at_build):
    """Advance every active sphere by one step.

    Returns (bad, max_disp2): the index of the first sphere whose speed is not finite or exceeds
    ``vmax`` [m/s] (-1 if none), and the largest squared displacement [m^2] since ``pos_at_build``.
    """
    vmax2 = vmax * vmax
    bad = -1
    max_disp2 = 0.0
    for i in range(pos.shape[0]):
        if not active[i]:
            continue
        if not imposed[i]:
            inv_m = 1.0 / mass[i]
            inv_i = 1.0 / inertia[i]
            for k in range(3):
                vel[i, k] += dt * damped(force[i, k] * inv_m + gravity[k], vel[i, k], cundall, dt)
                omega[i, k] += dt * damped(torque[i, k] * inv_i, omega[i, k], cundall, dt)
        v2 = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2]
        d2 = 0.0
        for k in range(3):
            pos[i, k] += dt * vel[i, k]
            dk = pos[i, k] - pos_at_build[i, k]
            d2 += dk * dk
        if not (v2 <= vmax2) and bad < 0:  # also catches NaN
            bad = i
        if d2 > max_disp2:
            max_disp2 = d2
    return bad, max_disp2
