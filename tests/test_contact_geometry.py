"""The four places that find contacts agree on a real settled pile.

The kernels find sphere-sphere and sphere-plate contacts inline while computing forces
(``engine.forces``); ``Scene.contacts()`` recomputes the geometry in NumPy from the positions;
``measure.contacts.lateral_fields`` counts z_i and E_i from the neighbour lists; and
``analysis.fields.contact_split`` splits z_i into in-row, inter-row and fence contacts from the
positions alone, by brute force. They cannot share one routine (the kernels' geometry is inlined
for speed), so this test holds them to each other: the 90-sphere pile of the paper's config after
0.5 s of settling at theta = 20 deg (at rest: speeds of order 1e-12 m/s).
"""

from __future__ import annotations

import numpy as np
import pytest

from tiltdem.analysis.fields import contact_split, pairs_within
from tiltdem.config import RunConfig
from tiltdem.measure.contacts import scene_fields
from tiltdem.protocol.experiment import build_scene

EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def settled():
    cfg = RunConfig.build(scale=1)
    scene, _ = build_scene(cfg)
    scene.run(time=0.5)
    return cfg, scene


def by_id(scene, values: np.ndarray) -> np.ndarray:
    """Per-sphere values of the spheres in the scene (``Scene.positions``, ...) indexed by id."""
    out = np.zeros((scene.n_spheres,) + values.shape[1:])
    out[scene.ids] = values
    return out


def test_counts_agree(settled):
    cfg, sc = settled
    c = sc.contacts()
    n, ids = sc.n_spheres, sc.ids
    pair = (c.kind == 0) & (c.overlap > cfg.contact_threshold)
    plate = (c.kind == 2) & (c.overlap > cfg.contact_threshold)
    per_sphere = np.bincount(c.id1[pair], minlength=n) + np.bincount(c.id2[pair], minlength=n)
    fence = np.bincount(c.id2[plate], minlength=n)
    z, _, n_fence = scene_fields(sc, cfg.contact_threshold)
    # measure: z_i counts the sphere-sphere and plate contacts Scene.contacts() finds, sphere by sphere
    np.testing.assert_array_equal(z, per_sphere + fence)
    np.testing.assert_array_equal(n_fence, fence)
    # analysis, from the positions alone: the same sphere-sphere contacts, and hence the same fence ones
    split = contact_split(sc.positions, z[ids], cfg.diameter, cfg.contact_threshold)
    np.testing.assert_array_equal((split["in_row"] + split["inter_row"]).to_numpy(), per_sphere[ids])
    np.testing.assert_array_equal(split["fence"].to_numpy(), fence[ids])
    # a real pile: most spheres have neighbours, the outer rows lean on the fence
    assert pair.sum() > 150 and fence.sum() > 10 and z[ids].mean() > 4


def test_overlaps_agree(settled):
    cfg, sc = settled
    c = sc.contacts()
    n, ids, d = sc.n_spheres, sc.ids, cfg.diameter
    law = cfg.contact_law()
    pos = sc.positions
    pair = (c.kind == 0) & (c.overlap > 0)
    plate = (c.kind == 2) & (c.overlap > 0)
    # rounding of an overlap: a difference of coordinates of size L (the pile's extent), a few operations
    atol = 8 * EPS * np.abs(pos).max()
    i, j, r = pairs_within(pos, d)
    brute = dict(zip(ids[i] * n + ids[j], d - r))
    assert set(brute) == set(c.id1[pair] * n + c.id2[pair])
    np.testing.assert_allclose([brute[k] for k in c.id1[pair] * n + c.id2[pair]], c.overlap[pair], rtol=0, atol=atol)
    # measure's E_i: a quarter of kn delta^2 from each sphere-sphere contact, half kn_wall delta^2 from each plate
    e = np.zeros(n)
    np.add.at(e, c.id1[pair], 0.25 * law.sphere.kn * c.overlap[pair] ** 2)
    np.add.at(e, c.id2[pair], 0.25 * law.sphere.kn * c.overlap[pair] ** 2)
    np.add.at(e, c.id2[plate], 0.5 * law.wall.kn * c.overlap[plate] ** 2)
    _, e_measure, _ = scene_fields(sc)
    np.testing.assert_allclose(e_measure, e, rtol=1e-9, atol=0)


def test_the_kernels_saw_the_same_contacts(settled):
    """The normal force of each contact at the last step (Contacts.fn, from the kernels) is
    kn delta + cn v_n (at least 0) for the kernels' delta; Scene.contacts() computes delta in NumPy
    from the positions one step later. The two differ by at most (cn + kn dt) (|v_1| + |v_2|) (the
    damping, and the step's motion), twice that for the leapfrog's half-step velocities, plus the
    rounding of kn delta (kn times the overlaps' rounding). Sphere-sphere, floor and plate contacts."""
    cfg, sc = settled
    c = sc.contacts()
    law = cfg.contact_law()
    speed = np.linalg.norm(by_id(sc, sc.velocities), axis=1)
    rounding = 8 * EPS * np.abs(sc.positions).max()
    for kind, coef in ((0, law.sphere), (1, law.wall), (2, law.wall)):
        sel = (c.kind == kind) & (c.overlap > 0)
        v = speed[c.id2[sel]] + (speed[c.id1[sel]] if kind == 0 else 0.0)
        tol = 2 * (coef.cn + coef.kn * sc.dt) * v + coef.kn * rounding
        assert sel.sum() > 10
        assert np.all(np.abs(c.fn[sel] - coef.kn * c.overlap[sel]) <= tol), kind
