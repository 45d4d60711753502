"""Sleeping spheres: a sphere at rest is not integrated until a force wakes it.

Between extractions nearly the whole pile is at rest long before the interval ends, yet the plain
step integrates every sphere. With ``Params.sleeping`` a free sphere that stayed ``sleep_steps``
steps slower than ``sleep_speed`` (translation, and spin times its radius) with a net force
|F + m g| below ``sleep_imbalance`` m |g| (and a torque below that force times its radius) falls
asleep: its velocity and spin are set to zero and it is no longer integrated. Its contacts with
the walls and with other sleeping spheres are frozen: both bodies stand still, so the contact law
would return nearly the force it stored (no overlap change, no relative velocity, no spring
increment; the stored force differs only by the damping of the last integrated step's velocities
and its last displacement: with the defaults, c_n v or k_n v dt, under 5e-7 of the weight per
contact, below ``sleep_imbalance``), and the pair pass skips them. Their stored forces are summed
once into ``Sleep.frozen_force`` and ``frozen_torque``. Its contacts with awake spheres are computed as usual, and every step the
sphere pass adds them to the frozen sums: if the imbalance exceeds ``wake_imbalance`` m |g| (or the
torque that force times the radius) the sphere wakes. A contact that opens or closes on a sleeping
sphere changes its imbalance by the contact's force, so it wakes it too.

Outside the loop, ``Scene`` wakes every sphere when it is changed from Python (an extraction, a
removal, spheres, walls or a removal box added); the loop wakes every sphere while the container
moves and lets none fall asleep then (``run_steps``).

The changes the sphere pass marks (``Sleep.change``) are applied after it, serially, in ascending
sphere order (``apply_changes``): the same bits for any number of threads.

Units: SI; the imbalances are fractions of the sphere's weight.
"""

from __future__ import annotations

import math

from numba import njit

from ..numerics import KERNEL

# Sleep.change
NO_CHANGE, FALL_ASLEEP, WAKE = 0, 1, 2


@njit(inline="always", **KERNEL)
def imbalance2(fx, fy, fz, m, gravity):
    """|F + m g|^2 [N^2]: the squared net force on a sphere of mass m [kg] with contact force F [N]."""
    ax = fx + m * gravity[0]
    ay = fy + m * gravity[1]
    az = fz + m * gravity[2]
    return ax * ax + ay * ay + az * az


@njit(**KERNEL)
def frozen_sum(s, spheres, pairs, sleep, scratch):
    """Sphere s's frozen forces into ``sleep.frozen_force``/``frozen_torque``: its walls' force of
    its last integrated step and the stored forces of its contacts with sleeping spheres, in
    ascending pair order (``scratch.adj_start``/``adj_pair``, built with the lists)."""
    pos, radius = spheres.pos, spheres.radius
    for q in range(3):
        sleep.frozen_force[s, q] = sleep.wall_force[s, q]
        sleep.frozen_torque[s, q] = sleep.wall_torque[s, q]
    for a in range(scratch.adj_start[s], scratch.adj_start[s + 1]):
        k = scratch.adj_pair[a]
        i = pairs.i[k]
        j = pairs.j[k]
        other = j if i == s else i
        if sleep.asleep[other] == 0:
            continue
        nx, ny, nz = pairs.normal[k, 0], pairs.normal[k, 1], pairs.normal[k, 2]
        if nx == 0.0 and ny == 0.0 and nz == 0.0:  # no contact
            continue
        fn = pairs.fn[k]
        fx = fn * nx + pairs.ft[k, 0]
        fy = fn * ny + pairs.ft[k, 1]
        fz = fn * nz + pairs.ft[k, 2]
        dist = math.sqrt((pos[j, 0] - pos[i, 0]) ** 2 + (pos[j, 1] - pos[i, 1]) ** 2 + (pos[j, 2] - pos[i, 2]) ** 2)
        delta = radius[i] + radius[j] - dist
        cx = ny * fz - nz * fy
        cy = nz * fx - nx * fz
        cz = nx * fy - ny * fx
        if s == j:  # the force on j is F, its torque a2 (n x F), a2 = -(R_j - delta/2)
            arm = -(radius[j] - 0.5 * delta)
            sign = 1.0
        else:  # on i: -F and -a1 (n x F), a1 = R_i - delta/2
            arm = -(radius[i] - 0.5 * delta)
            sign = -1.0
        sleep.frozen_force[s, 0] += sign * fx
        sleep.frozen_force[s, 1] += sign * fy
        sleep.frozen_force[s, 2] += sign * fz
        sleep.frozen_torque[s, 0] += arm * cx
        sleep.frozen_torque[s, 1] += arm * cy
        sleep.frozen_torque[s, 2] += arm * cz


@njit(**KERNEL)
def apply_changes(n, spheres, pairs, sleep, scratch, counts):
    """Apply the sphere pass's ``sleep.change`` marks: wake, then put to sleep (velocity and spin
    zeroed), and recompute the frozen sums of every sleeping sphere that changed or touches one that
    did. Serial, ascending ids."""
    change, asleep, mark = sleep.change, sleep.asleep, sleep.mark
    for s in range(n):
        if change[s] == WAKE:
            asleep[s] = 0
            sleep.still_steps[s] = 0
            counts.n_asleep[0] -= 1
        elif change[s] == FALL_ASLEEP:
            asleep[s] = 1
            sleep.still_steps[s] = 0
            counts.n_asleep[0] += 1
            for q in range(3):
                spheres.vel[s, q] = 0.0
                spheres.omega[s, q] = 0.0
    for s in range(n):
        if change[s] != NO_CHANGE:
            mark[s] = 1
            for a in range(scratch.adj_start[s], scratch.adj_start[s + 1]):
                k = scratch.adj_pair[a]
                mark[pairs.i[k]] = 1
                mark[pairs.j[k]] = 1
    for s in range(n):
        if mark[s] != 0 and asleep[s] != 0:
            frozen_sum(s, spheres, pairs, sleep, scratch)
        mark[s] = 0
        change[s] = NO_CHANGE


@njit(**KERNEL)
def wake_all(sleep, counts):
    """Wake every sphere (their frozen sums are recomputed when they fall asleep again)."""
    for s in range(sleep.asleep.shape[0]):
        sleep.asleep[s] = 0
        sleep.still_steps[s] = 0
        sleep.change[s] = NO_CHANGE
    counts.n_asleep[0] = 0
