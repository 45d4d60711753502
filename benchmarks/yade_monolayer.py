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

from yade import O
from yade.wrapper import (Bo1_Box_Aabb, Bo1_Sphere_Aabb, Bo1_Wall_Aabb, ForceResetter, Ig2_Box_Sphere_ScGeom,
                          Ig2_Sphere_Sphere_ScGeom, Ig2_Wall_Sphere_ScGeom, InsertionSortCollider, InteractionLoop,
                          Ip2_ViscElMat_ViscElMat_ViscElPhys, Law2_ScGeom_ViscElPhys_Basic, NewtonIntegrator)

sys.path.insert(0, "validation")  # yade_common; run from the repository root
from yade_common import build_monolayer  # noqa: E402

scale, settle_steps, timed_steps, dt = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
g, theta = 9.8, math.radians(20.0)
spheres, _ = build_monolayer(scale)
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
print("RESULT", len(spheres) * timed_steps / wall)
print("SPHERES", len(spheres), "INTERACTIONS", O.interactions.countReal())
