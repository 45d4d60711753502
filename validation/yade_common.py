"""The paper's monolayer built in YADE (shared by the YADE scripts of validation/ and benchmarks/).

Imported under YADE's own Python: the scripts put this folder on sys.path (they run from the
repository root). Same lattice, fence and floor as tiltdem.geometry.lattice and build_scene:
spheres of d = 0.04 m, m = 2.93 g; a Wall (axis 2) floor; four fixed boxes of height 0.17 d and
thickness 0.1 d whose inner top edges just touch the lattice. ViscElMat's explicit branch with the
material values doubled, so that every contact gets kn = 1e4, ks = 5e3 N/m and tiltdem's
sphere-sphere cn, ct.
"""
import math

from yade import O, utils
from yade.wrapper import ViscElMat

D, MASS = 0.04, 2.93e-3
CN_SS, CT_SS = 0.9355616773903719, 0.32639344087118655  # tiltdem's sphere-sphere values [N s/m]


def build_monolayer(scale):
    """Lattice, floor and fence of scale s. Returns (sphere ids, container ids: floor then plates)."""
    r = D / 2
    rho = MASS / (4.0 / 3.0 * math.pi * r**3)
    mat = O.materials.append(ViscElMat(kn=2e4, ks=1e4, cn=2 * CN_SS, cs=2 * CT_SS, density=rho,
                                       frictionAngle=math.atan(0.7)))
    spheres = []
    for row in range(12 * scale):
        long_row = row % 2 == 0
        count = 8 * scale if long_row else 8 * scale - 1
        x0 = r if long_row else D
        for k in range(count):
            spheres.append(O.bodies.append(utils.sphere((x0 + k * D, row * D * math.sqrt(3) / 2, r), r, material=mat)))
    h = 0.17 * D
    a = math.sqrt(D * h - h * h)
    t = 0.1 * D
    xc = 4 * scale * D
    half = (8 * scale - 1) * D / 2 + a
    y0 = -a
    y1 = (12 * scale - 1) * D * math.sqrt(3) / 2 + a
    container = [O.bodies.append(utils.wall(0, axis=2, sense=1, material=mat))]
    for c, e in [((xc, y0 - t / 2, h / 2), (half + t, t / 2, h / 2)), ((xc, y1 + t / 2, h / 2), (half + t, t / 2, h / 2)),
                 ((xc - half - t / 2, (y0 + y1) / 2, h / 2), (t / 2, (y1 - y0) / 2, h / 2)),
                 ((xc + half + t / 2, (y0 + y1) / 2, h / 2), (t / 2, (y1 - y0) / 2, h / 2))]:
        container.append(O.bodies.append(utils.box(c, e, fixed=True, material=mat)))
    return spheres, container
