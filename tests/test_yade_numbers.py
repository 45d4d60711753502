"""The engine against numbers measured with YADE 2023.02a (contact-law.md, section 5).

The same contact parameters as YADE's explicit branch, the same step order. Head-on restitutions come
from ``tests/yade/reference.json`` (made by running YADE); the other numbers are the ones quoted in
contact-law.md (4 digits). Note: contact-law.md quotes 0.7876 for the sphere-wall restitution of the
first case; YADE run here gives 0.78782, which is what we match.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import MASS, RADIUS

from tiltdem import ContactCoefficients, ContactLaw, Scene


def yade_explicit(kn=1e4, ks=5e3, cn=0.8636, cs=0.4318, wall_m_eff=MASS / 2):
    """YADE's explicit ViscElMat branch (material values are halved by the series rule)."""
    ss = ContactCoefficients(kn=kn, kt=ks, cn=cn, ct=cs, mu=0.7, m_eff=MASS / 2)
    wall = ContactCoefficients(kn=kn, kt=ks, cn=cn, ct=cs, mu=0.7, m_eff=wall_m_eff)
    return ContactLaw(sphere=ss, wall=wall)


REFERENCE = json.loads((Path(__file__).parent / "yade" / "reference.json").read_text())


@pytest.mark.parametrize("case", REFERENCE["cases"], ids=lambda c: f"kn{c['contact']['kn']:g}")
@pytest.mark.unit
def test_head_on_restitution_as_yade(case):
    # golden numbers made by tests/yade/make_reference.py with YADE itself (see its provenance)
    c = case["contact"]
    law = yade_explicit(c["kn"], c["ks"], c["cn"], c["cs"])
    tol = REFERENCE["tolerance"]
    sc = Scene(dt=REFERENCE["dt"], gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0, 0, 0], [2 * RADIUS + 1e-9, 0, 0]], radius=RADIUS, mass=MASS,
                   velocities=[[0.5, 0, 0], [-0.5, 0, 0]])
    sc.run(time=4e-3)
    v = sc.velocities
    assert v[1, 0] - v[0, 0] == pytest.approx(case["e_sphere_sphere"], abs=tol)
    sc = Scene(dt=REFERENCE["dt"], gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0, 0, RADIUS + 1e-9]], radius=RADIUS, mass=MASS, velocities=[[0, 0, -1.0]])
    sc.add_floor(0.0)
    sc.run(time=4e-3)
    assert sc.velocities[0, 2] == pytest.approx(case["e_sphere_wall"], abs=tol)


@pytest.mark.unit
def test_drop_on_wall_and_rest_as_yade():
    # contact-law.md: a drop from 5 cm onto a Wall with gravity: first bounce e = 0.7863; at rest
    # delta = m g / Kn = 2.8714e-6 m
    law = yade_explicit()
    g = 9.8
    sc = Scene(dt=1e-6, gravity=(0, 0, -g), contact=law)
    sc.add_spheres([[0, 0, RADIUS + 0.05]], radius=RADIUS, mass=MASS)
    sc.add_floor(0.0)
    sc.run(time=np.sqrt(2 * 0.05 / g) - 1e-3)  # just before the contact
    while not len(sc.contacts()):
        sc.run(steps=1)
    v_in = -sc.velocities[0, 2]
    while len(sc.contacts()):
        sc.run(steps=1)
    # first bounce, in and out velocities at the contact's ends (YADE: 0.7863, quoted to 4 digits)
    assert sc.velocities[0, 2] / v_in == pytest.approx(0.7863, abs=2e-4)
    sc.dt = 2e-5
    sc.run(time=2.0)
    assert RADIUS - sc.positions[0, 2] == pytest.approx(2.8714e-6, rel=1e-4)


@pytest.mark.unit
def test_slide_to_roll_as_yade():
    # contact-law.md: sliding on a Wall, Ft/N = 0.700, final v = 0.14285 for v0 = 0.2 m/s
    law = yade_explicit()
    sc = Scene(dt=1e-5, gravity=(0, 0, -9.8), contact=law)
    sc.add_spheres([[0, 0, RADIUS]], radius=RADIUS, mass=MASS, velocities=[[0.2, 0, 0]])
    sc.add_floor(0.0)
    sc.run(time=0.2)
    assert sc.velocities[0, 0] == pytest.approx(0.14285, abs=2e-4)


@pytest.mark.parametrize("scale", [1, 3])
def test_initial_state_matches_yade(scale):
    # tests/yade/initial_state_s{1,3}.json: YADE runs of the protocol to n = 0 (settle 1 s, shake 2 s,
    # rest 1 s; 100 000 steps) for 90 and 846 spheres, with one coefficient set for every contact;
    # tiltdem with wall_mass = "yade" is the same model. Measured agreement: 1e-13 d (90) and 6e-11 d
    # (846) in the positions (the codes sum forces in different orders); 1e-8 d leaves room for
    # round-off on other CPUs, while a physical difference (a damping, a lever arm, the step order)
    # shows as 1e-6 d or more.
    from tiltdem.config import RunConfig
    from tiltdem.measure.contacts import scene_fields
    from tiltdem.protocol.experiment import Experiment

    ref = json.loads((Path(__file__).parent / "yade" / f"initial_state_s{scale}.json").read_text())
    exp = Experiment(RunConfig.build(scale=scale, theta=ref["theta"], dt=ref["dt"], wall_mass="yade", max_extractions=0))
    exp.run()
    np.testing.assert_allclose(exp.scene.pos, np.array(ref["pos"]), rtol=0, atol=1e-8 * 2 * RADIUS)
    z, _, _ = scene_fields(exp.scene)
    np.testing.assert_array_equal(z, ref["z"])
