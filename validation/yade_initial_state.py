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

from yade import O
from yade.wrapper import (Bo1_Box_Aabb, Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter, Ig2_Box_Sphere_ScGeom,
                          Ig2_Sphere_Sphere_ScGeom, Ig2_Wall_Sphere_ScGeom, InsertionSortCollider, InteractionLoop,
                          Ip2_ViscElMat_ViscElMat_ViscElPhys, Law2_ScGeom_ViscElPhys_Basic, NewtonIntegrator,
                          PyRunner)

sys.path.insert(0, "validation")  # yade_common; run from the repository root
from yade_common import build_monolayer  # noqa: E402

scale, theta_deg, out_path = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
g, dt = 9.8, 4e-5
theta = math.radians(theta_deg)
spheres, container = build_monolayer(scale)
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
