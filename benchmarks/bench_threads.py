"""Threads within one run: particle-steps per second of the settled monolayer with the serial step,
and the threaded step (engine/passes.py, the same bits) on 1 and 2 threads, in alternating rounds.

    python benchmarks/bench_threads.py [--scales 3 5] [--steps 4000] [--repeat 3]

Ratios are per round (each threaded measurement over the serial one of the same round); the
median is reported. On a shared 2-core machine the 2-thread number needs both cores free.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.numerics import prepare_kernels  # noqa: E402
from tiltdem.protocol.experiment import build_scene  # noqa: E402

VARIANTS = (("serial", 1, 0), ("threaded x1", 1, 1), ("threaded x2", 2, 1))


def settled(scale: int):
    scene, _ = build_scene(RunConfig.build(scale=scale))
    scene.run(steps=int(round(1.0 / scene.dt)))  # 1 s of settling
    return scene


def rate(scene, threads: int, split: int, steps: int) -> float:
    scene.set_threads(threads, threaded_passes=bool(split))
    scene.run(steps=50)  # warm-up (thread pool, adjacency)
    t0 = time.perf_counter()
    scene.run(steps=steps)
    return scene.n_spheres * steps / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scales", type=int, nargs="+", default=[3, 5])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    prepare_kernels()  # before the first kernel call (numerics)
    for scale in args.scales:
        scene = settled(scale)
        rates = {name: [] for name, _, _ in VARIANTS}
        for _ in range(args.repeat):
            for name, threads, split in VARIANTS:
                rates[name].append(rate(scene, threads, split, args.steps))
        print(f"N0 = {scene.n_spheres}: million particle-steps/s, median (best) over {args.repeat} rounds")
        for name, _, _ in VARIANTS:
            r = rates[name]
            ratio = statistics.median(a / b for a, b in zip(r, rates["serial"]))
            print(f"  {name:>12}: {statistics.median(r) / 1e6:6.2f} ({max(r) / 1e6:6.2f})   x{ratio:.2f} vs serial")
    return 0


if __name__ == "__main__":
    sys.exit(main())
