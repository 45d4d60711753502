"""The energy balance of the scene, as MercuryDPM writes one: state functions, works and losses.

Everything is in J. The accumulators live in ``Scene.energy`` (float64, the ``E_*`` indices below),
are saved with the scene's state (checkpoints) and are filled by the loop when the scene tracks
energy (``Params.track_energy``; ``RunConfig.energy_balance``). The discrete forms (docs/physics.md,
"Energy balance"):

* Kinetic energy (state): sum of (1/2) m v^2 and (1/2) I w^2 with the leapfrog's half-step
  velocities v(n+1/2). One step changes it by exactly dt F . vb + dt T . wb, with the mid-step
  velocities vb = (v(n-1/2) + v(n+1/2))/2 (and wb for the spin): every power below is taken with
  vb, wb, so the kinetic side of the balance is exact.
* Gravitational potential (state): -m g . x_mid with the mid-step position x_mid = x(n+1) - dt/2 v(n+1/2)
  (= (x(n) + x(n+1))/2). Its change is exactly -dt m g . vb, the work of gravity.
* Elastic energy (state): (1/2) k_n delta^2 of every contact at the current positions, plus
  |F_s|^2 / (2 k_t) of every stored tangential spring.
* Works and losses (cumulative), per contact and step, with u the relative velocity at the contact
  point from vb, wb (body 1 w.r.t. body 2, as the law): the normal spring's work on the spheres
  -k_n delta (n . u) dt (``W_EL_NORMAL``), the tangential spring's -F_s . u dt (``W_EL_TANGENTIAL``),
  the normal dashpot's loss (N - k_n delta)(n . u) dt (``D_NORMAL``; when the no-attraction clamp
  cuts N to 0 the dashpot's force is -k_n delta, so what the clamp cuts is in it), the tangential
  dashpot's (F_t - F_s) . u dt (``D_TANGENTIAL``), the Coulomb cap's mu N (|F_s trial| - mu N) / k_t
  and the spring energy of an erased contact (``D_SLIDING``). A moving wall does F . v_wall dt on
  its contacts (``W_SHAKE``; v_wall its mid-step velocity, ``loop.wall_velocities``); a sphere with
  an imposed velocity gets -(F + m g) . v dt from the constraint (``W_EXTRACTION``, also the jump
  of its energy when the velocity is imposed); Cundall
  damping takes -m (a_damped - a) . vb dt (and likewise for the spin, ``D_CUNDALL``). A sphere
  leaving the scene takes its kinetic, potential and contacts' elastic energy (``E_REMOVED``).

The springs' works and the elastic state differ by the leapfrog's discretisation error (the
spring force is evaluated once per step, the tangential spring is incremented with v(n-1/2) and
turned to first order): ``E_integrator`` = elastic state - (initial elastic energy - spring works -
sliding loss - elastic energy removed). The residual

    E_residual = (E_kin + E_el + E_grav - E_integrator)
                 - (E_initial + W_shake + W_extraction - D_normal - D_tangential - D_sliding - D_cundall - E_removed)

is then round-off only; its scale ``E_scale`` is the energy that moved through the balance:
initial and current kinetic + elastic energy plus the absolute works and losses (the potential's
zero is arbitrary, so it is not part of the scale).

Passes (after the step's two, ``engine.passes``): the pair pass stores every pair's overlap and
slip loss in ``e_pair``, the sphere pass every sphere's wall overlaps, slip losses and v(n-1/2)
(stores only: the forces' arithmetic, fused multiply-adds included, is untouched, so the
trajectory keeps its bits). After the leapfrog ``sphere_energy_*`` writes every sphere's terms to
its row of ``e_sphere`` and its vb, wb to ``vbar``, then ``pair_energy_*`` every pair's terms to
its row of ``e_pair``; ``add_step_energy`` sums them serially in pair, then sphere order. Rows, no
shared scalars: the same bits serial or threaded, on any number of threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..numerics import KERNEL, serial_and_threaded
from .columns import ENERGY_COLUMNS
from .forces import EP_DELTA, EP_SLIP, KN, KT, plate_geometry, spring_energy
from .integrate import damped
from .passes import ES_D_CUNDALL, ES_D_N, ES_D_SLIDE, ES_D_T, ES_FLOOR_DELTA, ES_SEEN, ES_W_EL_N, ES_W_EL_T, ES_W_EXTR, ES_W_SHAKE
from .state import EP_SIZE  # noqa: F401 (re-exported)

# accumulators (Scene.energy) [J]; E_INITIAL is NaN until the scene's first tracked step
(E_INITIAL, E_INITIAL_KE_EL, E_INITIAL_EL, W_SHAKE, W_EXTRACTION, W_EL_NORMAL, W_EL_TANGENTIAL, D_NORMAL,
 D_TANGENTIAL, D_SLIDING, D_CUNDALL, E_REMOVED, E_REMOVED_EL) = range(13)
N_ENERGY = 13

# e_pair columns after the pair pass's EP_DELTA, EP_SLIP: the pair's step terms
EP_W_EL_N, EP_D_N, EP_W_EL_T, EP_D_T = 2, 3, 4, 5

# the reported terms (table columns, trace columns after t, E_kinetic, N_active), in this order
COLUMNS = ENERGY_COLUMNS
N_COLUMNS = len(COLUMNS)


def new_accumulators():
    """A fresh accumulator array: zeros, E_INITIAL NaN (not started)."""
    out = np.zeros(N_ENERGY)
    out[E_INITIAL] = np.nan
    return out


@njit(inline="always", **KERNEL)
def wall_contact_power(nx, ny, nz, arm, fe, fn, fsx, fsy, fsz, ftx, fty, ftz, wn, wt, vbx, vby, vbz, wbx, wby, wbz):
    """One wall contact's powers [W]: (normal spring's on the bodies, normal dashpot's loss,
    tangential spring's on the bodies, tangential dashpot's loss, the wall's work). fe = kn delta, fn
    the normal force, fs the spring, ft the tangential force on the sphere; u = v_wall - (vb + wb x c2),
    c2 = -arm n, the law's relative velocity from the mid-step motion, with the wall's velocity
    ``wn`` (3) for the normal parts and ``wt`` (3) for the tangential ones (see ``loop.wall_velocities``)."""
    un = nx * (wn[0] - vbx) + ny * (wn[1] - vby) + nz * (wn[2] - vbz)  # w x n has no normal part
    ux = wt[0] - vbx + arm * (wby * nz - wbz * ny)
    uy = wt[1] - vby + arm * (wbz * nx - wbx * nz)
    uz = wt[2] - vbz + arm * (wbx * ny - wby * nx)
    shake = fn * (nx * wn[0] + ny * wn[1] + nz * wn[2]) + ftx * wt[0] + fty * wt[1] + ftz * wt[2]
    return (-fe * un, (fn - fe) * un, -(fsx * ux + fsy * uy + fsz * uz),
            (ftx - fsx) * ux + (fty - fsy) * uy + (ftz - fsz) * uz, shake)


def _sphere_energy(n, book, spheres, walls, params, wall_v):
    """After the sphere pass: every sphere it advanced gets its step terms (``ES_*`` columns of
    ``e_sphere``) from what the pass stored (wall overlaps, v(n-1/2) in ``vbar``), the contact arrays
    and the walls' velocities ``wall_v`` (``loop.wall_velocities``); ``vbar`` becomes the mid-step
    velocity and spin vb, wb for the pairs' pass (``engine.state`` bundles; ``book`` the EnergyBook)."""
    e_sphere, e_wall, vbar = book.e_sphere, book.e_wall, book.vbar
    vel, omega, radius, mass, inertia, imposed = (spheres.vel, spheres.omega, spheres.radius, spheres.mass,
                                                  spheres.inertia, spheres.imposed)
    force, torque = spheres.force, spheres.torque
    floor_fn, floor_shear, floor_ft = walls.floor_fn, walls.floor_shear, walls.floor_ft
    plate_normal, plate_fn, plate_shear, plate_ft = walls.plate_normal, walls.plate_fn, walls.plate_shear, walls.plate_ft
    coef, gravity, dt, cundall = params.coef, params.gravity, params.dt, params.cundall
    kn = coef[1, KN]
    for s in prange(n):
        if e_sphere[s, ES_SEEN] == 0.0:
            continue
        vbx = 0.5 * (vbar[s, 0] + vel[s, 0])
        vby = 0.5 * (vbar[s, 1] + vel[s, 1])
        vbz = 0.5 * (vbar[s, 2] + vel[s, 2])
        wbx = 0.5 * (vbar[s, 3] + omega[s, 0])
        wby = 0.5 * (vbar[s, 4] + omega[s, 1])
        wbz = 0.5 * (vbar[s, 5] + omega[s, 2])
        w_el_n = d_n = w_el_t = d_t = shake = 0.0
        delta = e_sphere[s, ES_FLOOR_DELTA]
        if delta >= 0.0:  # n = +z, lever arm h = R - delta
            a, b, c, d, e = wall_contact_power(0.0, 0.0, 1.0, radius[s] - delta, kn * delta, floor_fn[s],
                                               floor_shear[s, 0], floor_shear[s, 1], floor_shear[s, 2],
                                               floor_ft[s, 0], floor_ft[s, 1], floor_ft[s, 2], wall_v[0, :3],
                                               wall_v[0, 3:], vbx, vby, vbz, wbx, wby, wbz)
            w_el_n += a
            d_n += b
            w_el_t += c
            d_t += d
            shake += e
        for p in range(e_wall.shape[1]):
            delta = e_wall[s, p]
            if delta >= 0.0:
                a, b, c, d, e = wall_contact_power(plate_normal[s, p, 0], plate_normal[s, p, 1], plate_normal[s, p, 2],
                                                   radius[s] - 0.5 * delta, kn * delta, plate_fn[s, p],
                                                   plate_shear[s, p, 0], plate_shear[s, p, 1], plate_shear[s, p, 2],
                                                   plate_ft[s, p, 0], plate_ft[s, p, 1], plate_ft[s, p, 2],
                                                   wall_v[1 + p, :3], wall_v[1 + p, 3:], vbx, vby, vbz, wbx, wby, wbz)
                w_el_n += a
                d_n += b
                w_el_t += c
                d_t += d
                shake += e
        e_sphere[s, ES_W_EL_N] = dt * w_el_n
        e_sphere[s, ES_D_N] = dt * d_n
        e_sphere[s, ES_W_EL_T] = dt * w_el_t
        e_sphere[s, ES_D_T] = dt * d_t
        e_sphere[s, ES_W_SHAKE] = dt * shake
        if imposed[s] != 0:  # the constraint holds v against the forces and gravity (the spin is 0)
            e_sphere[s, ES_W_EXTR] = -dt * ((force[s, 0] + mass[s] * gravity[0]) * vel[s, 0]
                                            + (force[s, 1] + mass[s] * gravity[1]) * vel[s, 1]
                                            + (force[s, 2] + mass[s] * gravity[2]) * vel[s, 2])
        elif cundall != 0.0:  # what the damping took from the accelerations, on the mid-step motion
            dc = 0.0
            for q in range(3):
                vb = 0.5 * (vbar[s, q] + vel[s, q])
                wb = 0.5 * (vbar[s, 3 + q] + omega[s, q])
                a_free = force[s, q] * (1.0 / mass[s]) + gravity[q]  # as the leapfrog computes it
                al_free = torque[s, q] * (1.0 / inertia[s])
                dc += (mass[s] * (damped(a_free, vbar[s, q], cundall, dt) - a_free) * vb
                       + inertia[s] * (damped(al_free, vbar[s, 3 + q], cundall, dt) - al_free) * wb)
            e_sphere[s, ES_D_CUNDALL] = -dt * dc
        vbar[s, 0], vbar[s, 1], vbar[s, 2] = vbx, vby, vbz
        vbar[s, 3], vbar[s, 4], vbar[s, 5] = wbx, wby, wbz


sphere_energy_serial, sphere_energy_threaded = serial_and_threaded(_sphere_energy)


def _pair_energy(n_pairs, pairs, radius, book, kn, dt):
    """Every pair's step terms into ``book.e_pair[k, EP_W_EL_N:]`` from the forces of the step and
    the mid-step velocities ``book.vbar`` (v (3), w (3) per sphere); zeros for a pair not in contact."""
    pair_i, pair_j, pair_shear = pairs.i, pairs.j, pairs.shear
    pair_normal, pair_fn, pair_ft = pairs.normal, pairs.fn, pairs.ft
    vbar, e_pair = book.vbar, book.e_pair
    for k in prange(n_pairs):
        delta = e_pair[k, EP_DELTA]
        if delta < 0.0:
            e_pair[k, EP_W_EL_N] = 0.0
            e_pair[k, EP_D_N] = 0.0
            e_pair[k, EP_W_EL_T] = 0.0
            e_pair[k, EP_D_T] = 0.0
            continue
        i = pair_i[k]
        j = pair_j[k]
        nx, ny, nz = pair_normal[k, 0], pair_normal[k, 1], pair_normal[k, 2]
        a1 = radius[i] - 0.5 * delta
        a2 = -(radius[j] - 0.5 * delta)
        # the law's relative velocity of i w.r.t. j at the contact point, with vb and wb
        ux = (vbar[i, 0] + a1 * (vbar[i, 4] * nz - vbar[i, 5] * ny)) - (vbar[j, 0] + a2 * (vbar[j, 4] * nz - vbar[j, 5] * ny))
        uy = (vbar[i, 1] + a1 * (vbar[i, 5] * nx - vbar[i, 3] * nz)) - (vbar[j, 1] + a2 * (vbar[j, 5] * nx - vbar[j, 3] * nz))
        uz = (vbar[i, 2] + a1 * (vbar[i, 3] * ny - vbar[i, 4] * nx)) - (vbar[j, 2] + a2 * (vbar[j, 3] * ny - vbar[j, 4] * nx))
        un = nx * ux + ny * uy + nz * uz
        fe = kn * delta
        e_pair[k, EP_W_EL_N] = -dt * fe * un
        e_pair[k, EP_D_N] = dt * (pair_fn[k] - fe) * un
        fsx, fsy, fsz = pair_shear[k, 0], pair_shear[k, 1], pair_shear[k, 2]
        e_pair[k, EP_W_EL_T] = -dt * (fsx * ux + fsy * uy + fsz * uz)
        e_pair[k, EP_D_T] = dt * ((pair_ft[k, 0] - fsx) * ux + (pair_ft[k, 1] - fsy) * uy + (pair_ft[k, 2] - fsz) * uz)


pair_energy_serial, pair_energy_threaded = serial_and_threaded(_pair_energy)


@njit(**KERNEL)
def add_step_energy(book, n_pairs, n):
    """Add one step's terms to the accumulators ``book.acc``: per term, the pairs in list order,
    then the spheres in id order (a fixed order, whatever the threads)."""
    energy, e_pair, e_sphere = book.acc, book.e_pair, book.e_sphere
    w_el_n = d_n = w_el_t = d_t = slide = 0.0
    for k in range(n_pairs):
        w_el_n += e_pair[k, EP_W_EL_N]
        d_n += e_pair[k, EP_D_N]
        w_el_t += e_pair[k, EP_W_EL_T]
        d_t += e_pair[k, EP_D_T]
        slide += e_pair[k, EP_SLIP]
    shake = extr = cundall = 0.0
    for s in range(n):
        w_el_n += e_sphere[s, ES_W_EL_N]
        d_n += e_sphere[s, ES_D_N]
        w_el_t += e_sphere[s, ES_W_EL_T]
        d_t += e_sphere[s, ES_D_T]
        slide += e_sphere[s, ES_D_SLIDE]
        shake += e_sphere[s, ES_W_SHAKE]
        extr += e_sphere[s, ES_W_EXTR]
        cundall += e_sphere[s, ES_D_CUNDALL]
    energy[W_EL_NORMAL] += w_el_n
    energy[D_NORMAL] += d_n
    energy[W_EL_TANGENTIAL] += w_el_t
    energy[D_TANGENTIAL] += d_t
    energy[D_SLIDING] += slide
    energy[W_SHAKE] += shake
    energy[W_EXTRACTION] += extr
    energy[D_CUNDALL] += cundall


@njit(inline="always", **KERNEL)
def sphere_energy(s, pos, vel, omega, mass, inertia, gravity, dt):
    """(translational, rotational kinetic, gravitational) energy [J] of sphere s (mid-step position)."""
    kt = 0.5 * mass[s] * (vel[s, 0] ** 2 + vel[s, 1] ** 2 + vel[s, 2] ** 2)
    kr = 0.5 * inertia[s] * (omega[s, 0] ** 2 + omega[s, 1] ** 2 + omega[s, 2] ** 2)
    g = 0.0
    for q in range(3):
        g -= mass[s] * gravity[q] * (pos[s, q] - 0.5 * dt * vel[s, q])
    return kt, kr, g


@njit(inline="always", **KERNEL)
def pair_state(k, pos, radius, pair_i, pair_j, pair_shear, kn, kt):
    """(normal, tangential) elastic energy [J] of pair k now: (1/2) kn delta^2 (delta >= 0), |F_s|^2/(2 kt)."""
    i = pair_i[k]
    j = pair_j[k]
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    delta = radius[i] + radius[j] - math.sqrt(dx * dx + dy * dy + dz * dz)
    en = 0.5 * kn * delta * delta if delta >= 0.0 else 0.0
    return en, spring_energy(pair_shear[k, 0], pair_shear[k, 1], pair_shear[k, 2], kt)


@njit(inline="always", **KERNEL)
def wall_state(s, pos, radius, has_floor, floor_z, floor_shear, box_lo, box_hi, plate_shear, kn, kt):
    """(normal, tangential) elastic energy [J] of sphere s's floor and plate contacts now."""
    en = 0.0
    et = 0.0
    if has_floor:
        delta = radius[s] - (pos[s, 2] - floor_z)
        if delta >= 0.0:
            en += 0.5 * kn * delta * delta
        et += spring_energy(floor_shear[s, 0], floor_shear[s, 1], floor_shear[s, 2], kt)
    for p in range(box_lo.shape[0]):
        touching, _, _, _, dist = plate_geometry(pos[s, 0], pos[s, 1], pos[s, 2], radius[s], box_lo[p, 0], box_lo[p, 1],
                                                 box_lo[p, 2], box_hi[p, 0], box_hi[p, 1], box_hi[p, 2])
        if touching:
            delta = radius[s] - dist
            en += 0.5 * kn * delta * delta
        et += spring_energy(plate_shear[s, p, 0], plate_shear[s, p, 1], plate_shear[s, p, 2], kt)
    return en, et


@njit(**KERNEL)
def state_energy(spheres, pairs, n_pairs, walls, params):
    """The state functions now: (E_kin_trans, E_kin_rot, E_el_normal, E_el_tangential, E_grav) [J]
    of the spheres in the scene and their contacts (the first ``n_pairs`` pairs of the Verlet list)."""
    pos, vel, omega, radius, mass, inertia, active = (spheres.pos, spheres.vel, spheres.omega, spheres.radius,
                                                      spheres.mass, spheres.inertia, spheres.active)
    pair_i, pair_j, pair_shear = pairs.i, pairs.j, pairs.shear
    has_floor, floor_z, floor_shear = params.has_floor, walls.floor_z[0], walls.floor_shear
    box_lo, box_hi, plate_shear = walls.box_lo, walls.box_hi, walls.plate_shear
    gravity, dt, coef = params.gravity, params.dt, params.coef
    k_t = k_r = e_n = e_t = e_g = 0.0
    for s in range(pos.shape[0]):
        if active[s]:
            a, b, c = sphere_energy(s, pos, vel, omega, mass, inertia, gravity, dt)
            k_t += a
            k_r += b
            e_g += c
            a, b = wall_state(s, pos, radius, has_floor, floor_z, floor_shear, box_lo, box_hi, plate_shear,
                              coef[1, KN], coef[1, KT])
            e_n += a
            e_t += b
    for k in range(n_pairs):
        if active[pair_i[k]] and active[pair_j[k]]:
            a, b = pair_state(k, pos, radius, pair_i, pair_j, pair_shear, coef[0, KN], coef[0, KT])
            e_n += a
            e_t += b
    return k_t, k_r, e_n, e_t, e_g


@njit(**KERNEL)
def removal_energy(energy, step1, spheres, pairs, n_pairs, walls, params):
    """Book the energy of the spheres removed at step ``step1`` (their kinetic, potential and
    contacts' elastic energy, as ``state_energy`` counted it) to E_REMOVED, E_REMOVED_EL of the
    accumulators ``energy``."""
    pos, vel, omega, radius, mass, inertia, active = (spheres.pos, spheres.vel, spheres.omega, spheres.radius,
                                                      spheres.mass, spheres.inertia, spheres.active)
    removed_step = spheres.removed_step
    pair_i, pair_j, pair_shear = pairs.i, pairs.j, pairs.shear
    has_floor, floor_z, floor_shear = params.has_floor, walls.floor_z[0], walls.floor_shear
    box_lo, box_hi, plate_shear = walls.box_lo, walls.box_hi, walls.plate_shear
    gravity, dt, coef = params.gravity, params.dt, params.coef
    total = 0.0
    elastic = 0.0
    for s in range(pos.shape[0]):
        if not active[s] and removed_step[s] == step1:
            a, b, c = sphere_energy(s, pos, vel, omega, mass, inertia, gravity, dt)
            en, et = wall_state(s, pos, radius, has_floor, floor_z, floor_shear, box_lo, box_hi, plate_shear,
                                coef[1, KN], coef[1, KT])
            total += a + b + c + en + et
            elastic += en + et
    for k in range(n_pairs):  # the list holds spheres active at its build: one of them left now
        if not (active[pair_i[k]] and active[pair_j[k]]):
            en, et = pair_state(k, pos, radius, pair_i, pair_j, pair_shear, coef[0, KN], coef[0, KT])
            total += en + et
            elastic += en + et
    energy[E_REMOVED] += total
    energy[E_REMOVED_EL] += elastic


@njit(**KERNEL)
def energy_row(out, at, energy, k_t, k_r, e_n, e_t, e_g):
    """The reported terms (``COLUMNS``) into out[at:at + N_COLUMNS], from the accumulators and the
    state functions (``state_energy``)."""
    kin = k_t + k_r
    e_el = e_n + e_t
    integrator = e_el - (energy[E_INITIAL_EL] - energy[W_EL_NORMAL] - energy[W_EL_TANGENTIAL] - energy[D_SLIDING]
                         - energy[E_REMOVED_EL])
    dissipated = energy[D_NORMAL] + energy[D_TANGENTIAL] + energy[D_SLIDING] + energy[D_CUNDALL]
    budget = energy[E_INITIAL] + energy[W_SHAKE] + energy[W_EXTRACTION] - dissipated - energy[E_REMOVED]
    residual = (kin + e_el + e_g - integrator) - budget
    scale = (abs(energy[E_INITIAL_KE_EL]) + kin + e_el + abs(energy[W_SHAKE]) + abs(energy[W_EXTRACTION])
             + abs(energy[D_NORMAL]) + abs(energy[D_TANGENTIAL]) + abs(energy[D_SLIDING]) + abs(energy[D_CUNDALL]))
    values = (k_t, k_r, e_n, e_t, e_g, energy[W_SHAKE], energy[W_EXTRACTION], energy[D_NORMAL], energy[D_TANGENTIAL],
              energy[D_SLIDING], energy[D_CUNDALL], energy[E_REMOVED], integrator, residual, scale)
    for c in range(N_COLUMNS):
        out[at + c] = values[c]
