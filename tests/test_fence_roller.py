"""A sphere alone against the downhill fence rolls along it undamped: why piles that do not
avalanche are seldom at rest (docs/performance.md, "The whole campaign").

Tolerance: rolling without slipping on the floor and on the plate's edge, no contact slides and the
law has no rolling resistance (as YADE's), so nothing takes energy from the roller; its speed over
0.5 s may change only by what the contact springs' small oscillations exchange with it. 1e-3 of the
speed bounds them (measured: no change at all, to the last bit; it spins about the floor normal
too, so that it rolls without slipping on the edge as well).
"""

from __future__ import annotations

import numpy as np
from conftest import MASS, RADIUS, needs_jit

from tiltdem import ContactLaw, Scene

DT = 2e-5
R = RADIUS
FLOOR, PLATE = 1, 2  # Contacts.kind: 0 sphere-sphere, 1 floor, 2 plate


def fence_row() -> Scene:
    """A floor tilted by 20 deg and its downhill plate (top edge at 0.5 R); sphere 0 alone against
    it, sent along it at 1 cm/s; spheres 1 and 2 on it side by side with sphere 3 in the notch
    above them, 16 R away."""
    law = ContactLaw.from_restitution(mass=MASS, kn=1e4, e_n=0.5, mu=0.5)
    th = np.radians(20.0)
    sc = Scene(dt=DT, gravity=(0.0, -9.81 * np.sin(th), -9.81 * np.cos(th)), contact=law)
    sc.add_floor(0.0)
    h = 0.5 * R
    a = np.sqrt(2 * R * h - h * h)  # from the plate's inner face to a resting sphere's centre
    sc.add_plate((-4 * R, -a - 0.01, 0.0), (40 * R, -a, h))
    sc.add_spheres([[0.0, 0.0, R]], radius=R, mass=MASS, velocities=[[0.01, 0.0, 0.0]])
    sc.add_spheres([[20 * R, 0.0, R], [22 * R, 0.0, R], [21 * R, np.sqrt(3.0) * R, R]], radius=R, mass=MASS)
    return sc


@needs_jit("a second of simulated time")
def test_a_sphere_alone_at_the_fence_rolls_on_undamped():
    sc = fence_row()
    sc.run(time=0.5)  # the start's sliding is over: it rolls on the floor and the plate's edge
    v1 = sc.vel[0, 0]
    sc.run(time=0.5)
    v2 = sc.vel[0, 0]
    assert v1 > 1e-3, f"the sphere stopped: {v1} m/s"
    assert abs(v2 - v1) < 1e-3 * v1, (v1, v2)
    c = sc.contacts()
    mine = (c.id2 == 0) | ((c.kind == 0) & (c.id1 == 0))
    assert sorted(c.kind[mine].tolist()) == [FLOOR, PLATE]  # the floor and the fence, no sphere
    assert not c.sliding.any()
