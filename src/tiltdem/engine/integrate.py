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


@njit(inline="always", **KERNEL)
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


@njit(inline="always", **KERNEL)
def leapfrog_sphere(free, x, v, w, f, t, inv_m, inv_i, g, dt, lam):
    """One component of one sphere's step (scalars): force f [N] and torque t [N m], inverse mass
    inv_m [1/kg] and moment of inertia inv_i [1/(kg m^2)], gravity g [m/s^2]. Returns the new
    (v, w, x). A sphere with an imposed velocity (not ``free``) keeps v and w and is only moved."""
    if free:
        v += dt * damped(f * inv_m + g, v, lam, dt)
        w += dt * damped(t * inv_i, w, lam, dt)
    x += dt * v
    return v, w, x
