"""The sphere pass alone (engine/passes.py: border sums, plates, floor, leapfrog, removal check) on
the settled monolayer: its serial build, and its threaded build on 1 and 2 threads, in rounds.

    python benchmarks/bench_sphere_pass.py [--src OTHER/src] [--scale 5] [--calls 400] [--rounds 3]

Each timing calls the pass ``--calls`` times from one compiled loop, restoring the pair sums and
the motion before each call (the pass adds the walls' forces and moves the spheres); the restore
alone is timed too and taken off. ``--src`` times another tree's kernels (run it in its own
process, alternating with this tree's, for a side-by-side comparison).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--src", default=str(Path(__file__).resolve().parents[1] / "src"))
    ap.add_argument("--scale", type=int, default=5)
    ap.add_argument("--calls", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    sys.path.insert(0, a.src)
    import numba
    import numpy as np
    from numba import njit

    from tiltdem.config import RunConfig
    from tiltdem.engine import passes
    from tiltdem.engine.forces import pair_forces
    from tiltdem.numerics import KERNEL, prepare_kernels
    from tiltdem.protocol.experiment import build_scene

    prepare_kernels()
    scene, _ = build_scene(RunConfig.build(scale=a.scale))
    scene.run(steps=int(round(0.04 / scene.dt)) * 25)  # 1 s of settling
    sp, w, sc, par = scene.spheres, scene.walls, scene.scratch, scene.params
    n = sp.pos.shape[0]
    sp.force[:] = 0.0
    sp.torque[:] = 0.0
    pair_forces(sp, scene.pairs, scene.n_pairs, par.coef, par.dt)
    box_vel = np.zeros((max(w.box_lo.shape[0], 1), 3))
    floor_vel = np.zeros(3)
    saved = tuple(x.copy() for x in (sp.force, sp.torque, sp.pos, sp.vel, sp.omega))

    @njit(**KERNEL)
    def restore(f0, t0, p0, v0, w0, sp):
        for i in range(f0.shape[0]):
            for q in range(3):
                sp.force[i, q] = f0[i, q]
                sp.torque[i, q] = t0[i, q]
                sp.pos[i, q] = p0[i, q]
                sp.vel[i, q] = v0[i, q]
                sp.omega[i, q] = w0[i, q]

    def looped(sphere_pass):
        @njit(**KERNEL)
        def loop(k, do, n, sp, w, par, sc, box_vel, floor_vel, f0, t0, p0, v0, w0):
            done = 0
            for _ in range(k):
                restore(f0, t0, p0, v0, w0, sp)
                if do:
                    done += sphere_pass(n, False, sp, w, par, sc, box_vel, floor_vel, 1)[3]
            return done
        return loop

    serial, threaded = looped(passes.sphere_pass_serial), looped(passes.sphere_pass_threaded)

    def per_call(loop, do: bool) -> float:
        args = (n, sp, w, par, sc, box_vel, floor_vel) + saved
        loop(2, do, *args)
        t0 = time.perf_counter()
        loop(a.calls, do, *args)
        return (time.perf_counter() - t0) / a.calls * 1e6

    print(f"{a.src}: {n} spheres, {a.calls} calls per timing")
    for r in range(a.rounds):
        base = per_call(serial, False)
        t_serial = per_call(serial, True) - base
        numba.set_num_threads(1)
        t1 = per_call(threaded, True) - base
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        t2 = per_call(threaded, True) - base
        print(f"round {r + 1}: serial {t_serial:.1f} us, threaded on 1 thread {t1:.1f} us, on 2 threads {t2:.1f} us "
              f"(restore {base:.1f} us taken off)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
