"""YADE side of benchmarks/bench_engine.py: the settled monolayer, timed.

Run by the benchmark as ``yade -j1 -n -x benchmarks/yade_monolayer.py SCALE SETTLE_STEPS TIMED_STEPS DT``.
Same geometry and contact parameters as tiltdem's defaults: floor = Wall(axis=2) with tilted
gravity, fence = four fixed boxes, ViscElMat explicit branch with material values doubled (YADE
combines identical materials in series, so the contact gets kn = 1e4, kt = 5e3, cn, ct of tiltdem's
sphere-sphere family), Cundall damping 0. Prints one line: RESULT <particle-steps per second>.
"""
import math
import sys
import time

from yade import O, utils
from yade.wrapper import (Bo1_Box_Aabb, Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter, Ig2_Box_Sphere_ScGeom,
                          Ig2_Sphere_Sphere_ScGeom, Ig2_Wall_Sphere_ScGeom, InsertionSortCollider, InteractionLoop,
                          Ip2_ViscElMat_ViscElMat_ViscElPhys, Law2_ScGeom_ViscElPhys_Basic, NewtonIntegrator,
                          ViscElMat)

scale, settle_steps, timed_steps, dt = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
d, m, theta, g = 0.04, 2.93e-3, math.radians(20.0), 9.8
r = d / 2
rho = m / (4.0 / 3.0 * math.pi * r**3)
cn_ss, ct_ss = 0.9355616773903719, 0.32639344087118655  # tiltdem's sphere-sphere values
mat = O.materials.append(ViscElMat(kn=2e4, ks=1e4, cn=2 * cn_ss, cs=2 * ct_ss, density=rho,
                                   frictionAngle=math.atan(0.7)))
pos = []
for row in range(12 * scale):
    long_row = row % 2 == 0
    count = 8 * scale if long_row else 8 * scale - 1
    x0 = r if long_row else d
    for k in range(count):
        pos.append((x0 + k * d, row * d * math.sqrt(3) / 2, r))
for p in pos:
    O.bodies.append(utils.sphere(p, r, material=mat))
h = 0.17 * d
a = math.sqrt(d * h - h * h)
t = 0.1 * d
xc = 4 * scale * d
half = (8 * scale - 1) * d / 2 + a
y0 = -a
y1 = (12 * scale - 1) * d * math.sqrt(3) / 2 + a
O.bodies.append(utils.wall(0, axis=2, sense=1, material=mat))
boxes = [((xc, y0 - t / 2, h / 2), (half + t, t / 2, h / 2)), ((xc, y1 + t / 2, h / 2), (half + t, t / 2, h / 2)),
         ((xc - half - t / 2, (y0 + y1) / 2, h / 2), (t / 2, (y1 - y0) / 2, h / 2)),
         ((xc + half + t / 2, (y0 + y1) / 2, h / 2), (t / 2, (y1 - y0) / 2, h / 2))]
for c, e in boxes:
    O.bodies.append(utils.box(c, e, fixed=True, material=mat))
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                    [Ip2_ViscElMat_ViscElMat_ViscElPhys()], [Law2_ScGeom_ViscElPhys_Basic()]),
    NewtonIntegrator(damping=0.0, gravity=(0, -g * math.sin(theta), -g * math.cos(theta))),
]
O.dt = dt
O.run(settle_steps, True)
t0 = time.perf_counter()
O.run(timed_steps, True)
wall = time.perf_counter() - t0
print("RESULT", len(pos) * timed_steps / wall)
print("SPHERES", len(pos), "INTERACTIONS", O.interactions.countReal())
