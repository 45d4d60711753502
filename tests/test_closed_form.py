"""Closed-form checks of the engine: collisions, resting, free fall, rolling, friction, energy.

Each test states its tolerance and why. Fine time steps (dt = 1e-6 s, tc/1200) make the leapfrog's
own error negligible where the test is about the contact law.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import MASS, RADIUS

from tiltdem import ContactLaw, Scene
from tiltdem.contact.law import viscoelastic_force

pytestmark = pytest.mark.unit

D = 2 * RADIUS


def two_spheres(law, v_rel, dt=1e-6, spins=None, offset=(0.0, 0.0)):
    """Sphere 0 at the origin, sphere 1 just beyond touching along +x, approaching at v_rel."""
    sc = Scene(dt=dt, gravity=(0, 0, 0), contact=law)
    v = np.asarray(v_rel, dtype=float)
    sc.add_spheres([[0, 0, 0], [D + 1e-9, offset[0], offset[1]]], radius=RADIUS, mass=MASS,
                   velocities=[0.5 * v, -0.5 * v], spins=spins)
    return sc


def run_until_apart(sc, max_time=5e-3):
    """Step until the spheres' contacts are gone (checked every 50 steps); returns contact steps."""
    steps_in_contact = 0
    touched = False
    for _ in range(int(max_time / sc.dt / 50)):
        for _ in range(50):
            sc.run(steps=1)
            n = len(sc.contacts())
            if n:
                touched = True
                steps_in_contact += 1
        if touched and n == 0:
            return steps_in_contact
    raise AssertionError("contact did not end")


def clamped_contact_time(cn, kn, m_eff):
    """Duration of delta >= 0 for the clamped linear law: force-free flight after the force hits 0."""
    beta = cn / (2 * m_eff)
    w = math.sqrt(kn / m_eff - beta**2)

    def delta(t):
        return math.exp(-beta * t) * math.sin(w * t) / w

    def rate(t):
        return math.exp(-beta * t) * (w * math.cos(w * t) - beta * math.sin(w * t)) / w

    lo, hi = 0.5 * math.pi / w, math.pi / w  # kn delta + cn rate changes sign in here
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if kn * delta(mid) + cn * rate(mid) > 0:
            lo = mid
        else:
            hi = mid
    tf = 0.5 * (lo + hi)
    return tf + delta(tf) / -rate(tf)


def test_restitution_and_contact_time_sphere_sphere(law):
    sc = two_spheres(law, (1.0, 0, 0))
    steps = run_until_apart(sc)
    v = sc.velocities
    e = (v[1, 0] - v[0, 0]) / 1.0
    # leapfrog lag of the dashpot velocity: error ~ zeta omega dt = 3e-4 at dt = 1e-6 s
    assert e == pytest.approx(0.70, abs=1e-3)
    tc = clamped_contact_time(law.sphere.cn, law.sphere.kn, law.sphere.m_eff)
    assert tc == pytest.approx(1.21e-3, rel=0.01)  # experiment.md: tc = 1.21 ms sphere-sphere
    # the contact is seen at whole steps: 3 dt of resolution
    assert steps * sc.dt == pytest.approx(tc, abs=3 * sc.dt)


def test_restitution_sphere_floor(law):
    sc = Scene(dt=1e-6, gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0, 0, RADIUS + 1e-9]], radius=RADIUS, mass=MASS, velocities=[[0, 0, -1.0]])
    sc.add_floor(0.0)
    steps = run_until_apart(sc)
    # rigid wall: m_eff = m, so cn = 1.3231 N s/m gives e = 0.70; same leapfrog error as above
    assert sc.velocities[0, 2] == pytest.approx(0.70, abs=1e-3)
    tc = clamped_contact_time(law.wall.cn, law.wall.kn, law.wall.m_eff)
    assert steps * sc.dt == pytest.approx(tc, abs=3 * sc.dt)


def test_restitution_at_default_dt(law):
    # at the run's dt = 4e-5 s (tc/30) the half-step dashpot velocity biases e by O(zeta omega dt)
    # ~ 1 %; YADE shows the same drift (contact-law.md: 0.7183 -> 0.7217 from 0.001 to 0.05 tc)
    sc = two_spheres(law, (1.0, 0, 0), dt=4e-5)
    sc.run(time=4e-3)
    v = sc.velocities
    assert (v[1, 0] - v[0, 0]) == pytest.approx(0.70, abs=0.015)


def test_rest_overlap_on_tilted_floor(law):
    theta = math.radians(20)
    g = 9.8
    sc = Scene(dt=1e-5, gravity=(0, -g * math.sin(theta), -g * math.cos(theta)), contact=law)
    sc.add_spheres([[0, 0, RADIUS]], radius=RADIUS, mass=MASS)
    sc.add_floor(0.0)
    sc.run(time=0.2)
    delta = RADIUS - sc.positions[0, 2]
    # the normal oscillation has decayed by exp(-zeta omega t) = e^-45: only round-off is left
    assert delta == pytest.approx(MASS * g * math.cos(theta) / law.wall.kn, rel=1e-6)
    # a lone sphere rolls without slipping (mu = 0.7 > 2/7 tan 20): a = 5/7 g sin(theta)
    v1 = sc.velocities[0, 1]
    sc.run(time=0.05)
    accel = (sc.velocities[0, 1] - v1) / 0.05
    # the tangential spring rings (period 2.6 ms) around the rolling solution: 0.1 % over 50 ms
    assert accel == pytest.approx(-5 / 7 * g * math.sin(theta), rel=1e-3)


def test_leapfrog_free_fall(law):
    dt = 1e-4
    g = np.array([0.0, 0.0, -9.8])
    v0 = np.array([0.1, -0.2, 2.0])
    sc = Scene(dt=dt, gravity=g, contact=law)
    sc.add_spheres([[0, 0, 1.0]], radius=RADIUS, mass=MASS, velocities=[v0])
    n = 1000
    sc.run(steps=n)
    # leapfrog with v^(-1/2) = v0: x_n = x0 + n dt v0 + g dt^2 n (n + 1) / 2, exactly in real numbers;
    # 1000 additions of O(1e-4) terms leave round-off below 1e-12 m
    expected = np.array([0, 0, 1.0]) + n * dt * v0 + g * dt**2 * n * (n + 1) / 2
    np.testing.assert_allclose(sc.positions[0], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sc.velocities[0], v0 + n * dt * g, rtol=0, atol=1e-12)


def test_gravity_changed_during_a_run(law):
    """``Scene.set_gravity`` (the plane tilted during a run): a free sphere falls with the first g,
    then with the second, from the next step on (the same leapfrog sums, to round-off: 1e-12);
    a bad vector is refused with a message that names it."""
    dt = 1e-4
    g1, g2 = np.array([0.0, 0.0, -9.8]), np.array([0.0, -9.8 * math.sin(0.5), -9.8 * math.cos(0.5)])
    sc = Scene(dt=dt, gravity=g1, contact=law)
    sc.add_spheres([[0, 0, 1.0]], radius=RADIUS, mass=MASS)
    sc.run(steps=300)
    sc.set_gravity(g2)
    sc.run(steps=200)
    np.testing.assert_allclose(sc.velocities[0], 300 * dt * g1 + 200 * dt * g2, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="gravity"):
        sc.set_gravity([0.0, float("nan"), -9.8])


def test_sliding_turns_into_rolling(law):
    v0 = 1.0
    sc = Scene(dt=1e-5, gravity=(0, 0, -9.8), contact=law)
    sc.add_spheres([[0, 0, RADIUS - MASS * 9.8 / law.wall.kn]], radius=RADIUS, mass=MASS, velocities=[[v0, 0, 0]])
    sc.add_floor(0.0)
    sc.run(time=0.01)  # sliding lasts 2 v0 / (7 mu g) = 42 ms
    c = sc.contacts()
    ratio = np.linalg.norm(c.ft[0]) / c.fn[0]
    # while sliding the spring sits on the Coulomb cone and no viscous shear is added: exactly mu
    assert ratio == pytest.approx(law.wall.mu, rel=1e-9)
    sc.run(time=0.2)
    # rolling: v = 5/7 v0 for a solid sphere; the spring's ringing leaves < 0.2 % in the speed
    assert sc.velocities[0, 0] == pytest.approx(5 / 7 * v0, rel=2e-3)
    assert sc.spins[0, 1] * RADIUS == pytest.approx(5 / 7 * v0, rel=2e-3)


def test_coulomb_cap_unit():
    # the law's two branches against their definitions (contact-law.md section 2, steps 5-7)
    rng = np.random.default_rng(3)
    kn, kt, cn, ct, mu, dt = 1e4, 5e3, 0.9, 0.3, 0.7, 4e-5
    n_slide = 0
    for _ in range(500):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        v = rng.normal(size=3) * 10 ** rng.uniform(-4, 1)
        fs = rng.normal(size=3) * 10 ** rng.uniform(-5, -1)
        delta = 10 ** rng.uniform(-9, -5)
        fn, sx, sy, sz, tx, ty, tz = viscoelastic_force(delta, *n, *v, *fs, kn, kt, cn, ct, mu, dt)
        vn = n @ v
        vs = v - vn * n
        trial = fs + kt * dt * vs
        N = max(kn * delta + cn * vn, 0.0)
        assert fn == pytest.approx(N, rel=1e-14, abs=1e-300)  # clamped, never attractive
        spring, total = np.array([sx, sy, sz]), np.array([tx, ty, tz])
        if np.linalg.norm(trial) > mu * N:  # sliding: the spring is cut to the cone, no viscous part
            n_slide += 1
            np.testing.assert_allclose(spring, trial * mu * N / np.linalg.norm(trial), rtol=1e-12, atol=1e-300)
            np.testing.assert_array_equal(total, spring)
        else:  # sticking: the spring is kept and the viscous shear added (may exceed mu N)
            np.testing.assert_allclose(spring, trial, rtol=1e-12, atol=1e-300)
            np.testing.assert_allclose(total, trial + ct * vs, rtol=1e-12, atol=1e-18)
    assert 50 < n_slide < 450  # both branches exercised


def test_oblique_impacts_never_gain_energy(law):
    rng = np.random.default_rng(7)
    for _ in range(12):
        direction = rng.normal(size=3)
        direction[0] = abs(direction[0]) + 0.3  # approaching along +x
        direction /= np.linalg.norm(direction)
        spins = rng.normal(size=(2, 3)) * 30.0
        sc = two_spheres(law, direction * rng.uniform(0.1, 2.0), spins=spins,
                         offset=tuple(rng.uniform(-0.3, 0.3, size=2) * D))
        e0 = sc.kinetic_energy()
        sc.run(time=4e-3)
        assert len(sc.contacts()) == 0
        # dissipative law: no gain beyond round-off (the first-order spring rotation could add
        # O((w dt)^2) of the spring's energy, far below 1e-9 of the kinetic energy here)
        assert sc.kinetic_energy() <= e0 * (1 + 1e-9)
    for _ in range(8):  # sphere-floor, oblique and spinning
        sc = Scene(dt=1e-6, gravity=(0, 0, 0), contact=law)
        v = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), -rng.uniform(0.1, 2)])
        sc.add_spheres([[0, 0, RADIUS + 1e-9]], radius=RADIUS, mass=MASS, velocities=[v],
                       spins=[rng.normal(size=3) * 50])
        sc.add_floor(0.0)
        e0 = sc.kinetic_energy()
        sc.run(time=4e-3)
        assert sc.kinetic_energy() <= e0 * (1 + 1e-9)


def test_no_damping_conserves_energy():
    elastic = ContactLaw.from_restitution(mass=MASS, e_n=1.0, e_t=1.0, mu=0.0)
    assert elastic.sphere.cn == 0 and elastic.sphere.ct == 0
    sc = two_spheres(elastic, (1.0, 0, 0))
    e0 = sc.kinetic_energy()
    sc.run(time=3e-3)
    # leapfrog is symplectic: a linear spring gives the energy back to O((w dt)^2) = 7e-6
    assert sc.kinetic_energy() == pytest.approx(e0, rel=1e-5)

    # a few spheres bouncing in a box of plates on the floor, frictionless, under gravity
    g = 9.8
    sc = Scene(dt=1e-5, gravity=(0, 0, -g), contact=elastic)
    rng = np.random.default_rng(1)
    pos = np.array([[x, y, RADIUS + 0.01 + 0.005 * k] for k, (x, y) in
                    enumerate([(0.03, 0.03), (0.08, 0.03), (0.03, 0.08), (0.08, 0.085), (0.055, 0.055)])])
    sc.add_spheres(pos, radius=RADIUS, mass=MASS, velocities=rng.normal(size=(5, 3)) * 0.3)
    sc.add_floor(0.0)
    for lo, hi in [((-0.01, -0.01, 0), (0, 0.12, 0.05)), ((0.11, -0.01, 0), (0.12, 0.12, 0.05)),
                   ((0, -0.01, 0), (0.11, 0, 0.05)), ((0, 0.11, 0), (0.11, 0.12, 0.05))]:
        sc.add_plate(lo, hi)

    def energy():
        c = sc.contacts()
        return sc.kinetic_energy() + MASS * g * sc.positions[:, 2].sum() + 0.5 * 1e4 * (c.overlap**2).sum()

    e0 = energy()
    sc.run(time=0.3)
    # many impacts, each returning energy to O((w dt)^2) ~ 7e-4 of its contact energy, and the
    # half-step velocities make the kinetic energy itself O(dt) off: 1e-3 of the total
    assert energy() == pytest.approx(e0, rel=1e-3)


def test_fence_top_edge_distance(law):
    theta = math.radians(20)
    h = 0.17 * D
    a = math.sqrt(D * h - h * h)
    sc = Scene(dt=4e-5, gravity=(0, -9.8 * math.sin(theta), -9.8 * math.cos(theta)), contact=law)
    sc.add_spheres([[0, a + 0.002, RADIUS]], radius=RADIUS, mass=MASS)
    sc.add_floor(0.0)
    sc.add_plate((-0.1, -0.004, 0.0), (0.1, 0.0, h))  # inner face at y = 0
    sc.run(time=1.5)
    assert np.linalg.norm(sc.velocities[0]) < 1e-6  # at rest
    y = sc.positions[0, 1]
    # the overlaps (a few micrometres: m g / kn = 2.9 um) shift the centre by less than 1e-4 d
    assert y == pytest.approx(a, abs=1e-4 * D)
    assert a / D == pytest.approx(0.3756, abs=1e-4)
    c = sc.contacts()
    edge = c.normal[c.kind == 2][0]
    # contact-law.md: n = (0.7513, 0.6600) in (y, z) from the edge to the centre
    np.testing.assert_allclose(edge, [0.0, 0.7513, 0.6600], atol=2e-4)


def test_sphere_rolls_over_the_fence_top_edge(law):
    # a sphere rolling downhill at 1 m/s meets a plate of height 0.17 d: it climbs the top edge
    # (contact with the edge line, not the face) and leaves over it; a slow one is held
    theta = math.radians(20)
    g = (0, -9.8 * math.sin(theta), -9.8 * math.cos(theta))
    h = 0.17 * D
    a = math.sqrt(D * h - h * h)
    outcomes = []
    for speed in (1.0, 0.05):
        sc = Scene(dt=4e-5, gravity=g, contact=law)
        sc.add_spheres([[0, a + 0.001, RADIUS]], radius=RADIUS, mass=MASS, velocities=[[0, -speed, 0]],
                       spins=[[speed / RADIUS, 0, 0]])
        sc.add_floor(0.0)
        sc.add_plate((-0.1, -0.004, 0.0), (0.1, 0.0, h))
        sc.run(time=0.5)
        outcomes.append(sc.positions[0, 1])
    fast, slow = outcomes
    assert fast < -0.004 - RADIUS  # beyond the plate
    assert slow > 0.0  # still uphill of the inner face
