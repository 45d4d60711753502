"""Generate tests/yade/reference.json with YADE (Debian package `yade`, 2023.02a).

    yade -j1 -n -x tests/yade/make_reference.py

Head-on impacts at 1 m/s relative, dt = 1e-6 s, no gravity, NewtonIntegrator damping 0, ViscElMat's
explicit branch (material values; YADE halves them for identical materials). Sphere-sphere and
sphere-Wall(axis=2). Never edit the JSON by hand: rerun this script.
"""
import datetime
import json
import math
import os

from yade import O, utils
from yade.config import version
from yade.wrapper import (
    Bo1_Sphere_Aabb,
    Bo1_Wall_Aabb,
    ForceResetter,
    Ig2_Sphere_Sphere_ScGeom,
    Ig2_Wall_Sphere_ScGeom,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_ViscElMat_ViscElMat_ViscElPhys,
    Law2_ScGeom_ViscElPhys_Basic,
    NewtonIntegrator,
    ViscElMat,
)

M, R, DT = 2.93e-3, 0.02, 1e-6
RHO = M / (4.0 / 3.0 * math.pi * R**3)


def impact(material, wall):
    O.reset()
    mat = O.materials.append(ViscElMat(density=RHO, frictionAngle=math.atan(0.7), **material))
    if wall:
        s = O.bodies.append(utils.sphere((0, 0, R + 1e-9), R, material=mat))
        O.bodies.append(utils.wall(0, axis=2, sense=1, material=mat))
        O.bodies[s].state.vel = (0, 0, -1.0)
        bo, ig = [Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()], [Ig2_Wall_Sphere_ScGeom()]
    else:
        a = O.bodies.append(utils.sphere((0, 0, 0), R, material=mat))
        b = O.bodies.append(utils.sphere((2 * R + 1e-9, 0, 0), R, material=mat))
        O.bodies[a].state.vel = (0.5, 0, 0)
        O.bodies[b].state.vel = (-0.5, 0, 0)
        bo, ig = [Bo1_Sphere_Aabb()], [Ig2_Sphere_Sphere_ScGeom()]
    O.engines = [ForceResetter(), InsertionSortCollider(bo),
                 InteractionLoop(ig, [Ip2_ViscElMat_ViscElMat_ViscElPhys()], [Law2_ScGeom_ViscElPhys_Basic()]),
                 NewtonIntegrator(damping=0, gravity=(0, 0, 0))]
    O.dt = DT
    O.run(4000, True)
    if wall:
        return O.bodies[0].state.vel[2]
    return O.bodies[1].state.vel[0] - O.bodies[0].state.vel[0]


cases = []
for material in ({"kn": 2e4, "ks": 1e4, "cn": 1.7271, "cs": 0.8636}, {"kn": 1e4, "ks": 5e3, "cn": 0.8636, "cs": 0.4318}):
    cases.append({"material": material, "contact": {k: v / 2 for k, v in material.items()},
                  "e_sphere_sphere": impact(material, False), "e_sphere_wall": impact(material, True)})
out = {"generator": "tests/yade/make_reference.py", "yade": version, "date": datetime.date.today().isoformat(),
       "dt": DT, "mass": M, "radius": R, "tolerance": 2e-5,
       "tolerance_reason": "same step order; differences only from the 1e-9 m initial gap and round-off",
       "cases": cases}
path = os.path.join("tests", "yade", "reference.json")  # run from the repository root (yade execs this file)
with open(path, "w") as f:
    json.dump(out, f, indent=2)
print("wrote", path)
