"""YADE side of validation/compare_yade.py: the paper's protocol up to n = 0 (settle, shake, rest).

    yade -j1 -n -x validation/yade_initial_state.py SCALE THETA OUT.json

(``tests/yade/initial_state_s1.json`` and ``_s3.json`` were made with SCALE = 1 and 3, THETA = 20.)

Same lattice, fence (four fixed boxes, top edge 0.17 d), floor (Wall, axis 2, tilted gravity),
contact parameters (ViscElMat explicit branch, material values doubled so that the contact values are
kn = 1e4, ks = 5e3, cn = 0.93556, cs = 0.32639 for every contact, walls included, as tiltdem with
``wall_mass = "yade"``), dt = 4e-5 s, damping 0. The floor and boxes move along x during the shake.
Writes z_i (lateral contacts with penetrationDepth > 0) and the positions at the end of the rest.
"""
import json
import math
import sys

from yade import O, utils
from yade.wrapper import (Bo1_Box_Aabb, Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter, Ig2_Box_Sphere_ScGeom,
                          Ig2_Sphere_Sphere_ScGeom, Ig2_Wall_Sphere_ScGeom, InsertionSortCollider, InteractionLoop,
                          Ip2_ViscElMat_ViscElMat_ViscElPhys, Law2_ScGeom_ViscElPhys_Basic, NewtonIntegrator,
                          PyRunner, ViscElMat)

scale, theta_deg, out_path = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
d, m, g, dt = 0.04, 2.93e-3, 9.8, 4e-5
r = d / 2
theta = math.radians(theta_deg)
rho = m / (4.0 / 3.0 * math.pi * r**3)
mat = O.materials.append(ViscElMat(kn=2e4, ks=1e4, cn=2 * 0.9355616773903719, cs=2 * 0.32639344087118655,
                                   density=rho, frictionAngle=math.atan(0.7)))
spheres = []
for row in range(12 * scale):
    long_row = row % 2 == 0
    count = 8 * scale if long_row else 8 * scale - 1
    x0 = r if long_row else d
    for k in range(count):
        spheres.append(O.bodies.append(utils.sphere((x0 + k * d, row * d * math.sqrt(3) / 2, r), r, material=mat)))
h = 0.17 * d
a = math.sqrt(d * h - h * h)
t = 0.1 * d
xc = 4 * scale * d
half = (8 * scale - 1) * d / 2 + a
y0 = -a
y1 = (12 * scale - 1) * d * math.sqrt(3) / 2 + a
container = [O.bodies.append(utils.wall(0, axis=2, sense=1, material=mat))]
for c, e in [((xc, y0 - t / 2, h / 2), (half + t, t / 2, h / 2)), ((xc, y1 + t / 2, h / 2), (half + t, t / 2, h / 2)),
             ((xc - half - t / 2, (y0 + y1) / 2, h / 2), (t / 2, (y1 - y0) / 2, h / 2)),
             ((xc + half + t / 2, (y0 + y1) / 2, h / 2), (t / 2, (y1 - y0) / 2, h / 2))]:
    container.append(O.bodies.append(utils.box(c, e, fixed=True, material=mat)))
fence = set(container[1:])


def shake():
    # tiltdem evaluates v at the start of each step: t = iter * dt
    tt = O.iter * dt
    v = 0.1 * math.sin(2 * math.pi * (tt - 1.0)) if 1.0 <= tt < 3.0 else 0.0
    for b in container:
        O.bodies[b].state.vel = (v, 0, 0)


O.engines = [
    ForceResetter(),
    PyRunner(command="shake()", iterPeriod=1),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                    [Ip2_ViscElMat_ViscElMat_ViscElPhys()], [Law2_ScGeom_ViscElPhys_Basic()]),
    NewtonIntegrator(damping=0.0, gravity=(0, -g * math.sin(theta), -g * math.cos(theta))),
]
O.dt = dt
O.run(int(round(4.0 / dt)), True)
z = {b: 0 for b in spheres}
for i in O.interactions:
    if not i.isReal or i.geom.penetrationDepth <= 0:
        continue
    for me, other in ((i.id1, i.id2), (i.id2, i.id1)):
        if me in z and (other in z or other in fence):
            z[me] += 1
from yade.config import version  # noqa: E402

json.dump({"generator": "validation/yade_initial_state.py", "yade": version, "scale": scale, "theta": theta_deg,
           "dt": dt, "time": O.time, "note": "positions and lateral z_i at the end of settle + shake + rest",
           "z": [z[b] for b in spheres], "pos": [list(O.bodies[b].state.pos) for b in spheres]},
          open(out_path, "w"), indent=1)
print("WROTE", out_path)
