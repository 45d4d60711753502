"""Particle-steps per second on the settled 846-sphere monolayer: tiltdem against YADE, side by side.

    python benchmarks/bench_engine.py [--scale 3] [--steps 20000] [--repeat 5] [--no-yade] [--memory] [--scaling]
    python benchmarks/bench_engine.py --against ../old/src   # this tree against another tiltdem, side by side
    python benchmarks/bench_engine.py --passes [--against ../old/src]   # where a step's time goes

Both codes settle the same lattice (scale s, theta = 20 deg, default contact parameters, dt = 4e-5 s)
for 1 s, then time ``--steps`` steps with one thread. The measurements alternate (tiltdem, YADE,
tiltdem, ...) so that both see the same machine load; the ratio is reported per round (each
tiltdem measurement over the YADE one that follows it), with its median, and best over best. YADE runs
as ``yade -j1 -n -x benchmarks/yade_monolayer.py`` (Debian package ``yade``, 2023.02a).
``--memory`` also runs the 2370-sphere protocol for a short while in a fresh process and reports its
peak resident memory. ``--against SRC`` times another tiltdem source tree (e.g. a ``git worktree``
of the previous commit) instead of YADE, each measurement in a fresh process, alternating.
``--passes`` splits the serial step of the settled monolayer: the pair pass alone (``forces.pair_forces``
called on the settled state, restored before each timing) in ns per pair and per sphere, and the rest of
the step (force reset, floor, plates, leapfrog, removal checks, list checks) in ns per sphere, the
fastest of ``--repeat`` rounds each (with ``--against``, both trees alternately, in fresh processes).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def tiltdem_rate(scale: int, settle_steps: int, steps: int) -> float:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from tiltdem import numerics
    from tiltdem.config import RunConfig

    try:
        from tiltdem.protocol.setup import build_scene
    except ImportError:  # a tiltdem before the protocol's split (--against an older tree)
        from tiltdem.protocol.experiment import build_scene
    if hasattr(numerics, "prepare_kernels"):  # older trees prepared them at import
        numerics.prepare_kernels()  # before the first kernel call (numerics)
    cfg = RunConfig.build(scale=scale)
    scene, _ = build_scene(cfg)
    scene.run(steps=settle_steps)
    t0 = time.perf_counter()
    scene.run(steps=steps)
    return scene.n_spheres * steps / (time.perf_counter() - t0)


def pass_times(scale: int, settle_steps: int, steps: int, rounds: int) -> dict:
    """The settled monolayer's serial step split in two (see the module's docstring): the fastest of
    ``rounds`` timings of ``steps`` pair passes and of ``steps`` whole steps, from the same state."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    import numpy as np
    from numba import njit

    from tiltdem import numerics
    from tiltdem.config import RunConfig
    from tiltdem.engine import forces
    from tiltdem.protocol.setup import build_scene

    numerics.prepare_kernels()
    scene, _ = build_scene(RunConfig.build(scale=scale))
    scene.run(steps=settle_steps)
    n, n_pairs = scene.n_spheres, int(scene.counts.n_pairs[0])
    saved = {name: [np.copy(a) for a in getattr(scene, name)] for name in ("spheres", "pairs", "walls", "counts")}

    def restore():
        for name, arrays in saved.items():
            for live, copy in zip(getattr(scene, name), arrays):
                live[...] = copy

    @njit
    def pair_passes(k, spheres, pairs, n_pairs, coef, dt):
        for _ in range(k):
            forces.pair_forces(spheres, pairs, n_pairs, coef, dt)

    p = scene.params
    pair_passes(1, scene.spheres, scene.pairs, n_pairs, p.coef, p.dt)  # compile outside the timing
    best_pairs = best_step = float("inf")
    for _ in range(rounds):
        restore()
        t0 = time.perf_counter()
        pair_passes(steps, scene.spheres, scene.pairs, n_pairs, p.coef, p.dt)
        best_pairs = min(best_pairs, (time.perf_counter() - t0) / steps)
        restore()
        t0 = time.perf_counter()
        scene.run(steps=steps)
        best_step = min(best_step, (time.perf_counter() - t0) / steps)
    touching = int(np.count_nonzero(scene.pairs.fn[:n_pairs] > 0.0))
    return dict(n=n, pairs=n_pairs, touching=touching, pair_ns=best_pairs * 1e9 / n_pairs,
                pair_ns_sphere=best_pairs * 1e9 / n, rest_ns_sphere=(best_step - best_pairs) * 1e9 / n,
                step_ns_sphere=best_step * 1e9 / n)


def print_passes(label: str, t: dict) -> None:
    print(f"{label}: N = {t['n']}, {t['pairs'] / t['n']:.2f} pairs per sphere ({t['touching'] / t['n']:.2f} touching); "
          f"pair pass {t['pair_ns']:.1f} ns per pair = {t['pair_ns_sphere']:.1f} ns per sphere; rest of the step "
          f"{t['rest_ns_sphere']:.1f} ns per sphere; whole step {t['step_ns_sphere']:.1f} ns per sphere "
          f"({1e3 / t['step_ns_sphere']:.2f} M particle-steps/s)", flush=True)


def tree_passes(src: str, a) -> dict:
    """pass_times of the tiltdem whose sources are in ``src``, in a fresh process."""
    code = (f"import sys, json; sys.path.insert(0, {str(HERE)!r}); import bench_engine; "
            f"print(json.dumps(bench_engine.pass_times({a.scale}, {a.settle_steps}, {a.pass_steps}, {a.repeat})))")
    env = dict(os.environ, PYTHONPATH=src, NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def passes(a) -> None:
    here = str(HERE.parent / "src")
    trees = [here] + ([a.against] if a.against else [])
    for _ in range(2 if a.against else 1):  # with --against: this tree, the other, this, the other
        for tree in trees:
            print_passes("this tree" if tree == here else tree, tree_passes(tree, a))


def yade_rate(scale: int, settle_steps: int, steps: int, dt: float) -> float:
    cmd = ["yade", "-j1", "-n", "-x", str(HERE / "yade_monolayer.py"), str(scale), str(settle_steps), str(steps),
           repr(dt)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=HERE.parent).stdout
    return float(re.search(r"RESULT (\S+)", out).group(1))


def tree_rate(src: str, scale: int, settle_steps: int, steps: int) -> float:
    """tiltdem_rate of the tiltdem whose sources are in ``src``, in a fresh process."""
    code = (f"import sys; sys.path.insert(0, {str(HERE)!r}); import bench_engine; "
            f"print(bench_engine.tiltdem_rate({scale}, {settle_steps}, {steps}))")
    env = dict(os.environ, PYTHONPATH=src, NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    return float(out.strip().splitlines()[-1])


def against(src: str, a) -> None:
    """This tree and ``src`` alternately, ``a.repeat`` rounds; ratios per round."""
    here = str(HERE.parent / "src")
    for tree in (here, src):  # compile (or load the caches) outside the timing
        tree_rate(tree, 1, 10, 10)
    ours, theirs = [], []
    for _ in range(a.repeat):
        ours.append(tree_rate(here, a.scale, a.settle_steps, a.steps))
        theirs.append(tree_rate(src, a.scale, a.settle_steps, a.steps))
        print(f"this tree: {ours[-1] / 1e6:.3f}   {src}: {theirs[-1] / 1e6:.3f} M particle-steps/s", flush=True)
    ratios = [o / t for o, t in zip(ours, theirs)]
    print(f"\n{a.repeat} rounds, settled scale-{a.scale} monolayer, one thread; this tree / {src}: per round "
          f"{', '.join(f'{r:.3f}' for r in ratios)}; median {statistics.median(ratios):.3f}, "
          f"best/best {max(ours) / max(theirs):.3f}")


def peak_memory_mb(scale: int) -> float:
    code = ("import resource; from tiltdem.config import RunConfig; from tiltdem.protocol.experiment import "
            "run_experiment; import tempfile;\n"
            f"cfg = RunConfig.build(scale={scale}, settle_time=0.3, shake_time=0.3, rest_time=0.1, interval=0.3, "
            "max_extractions=3)\n"
            "run_experiment(cfg, tempfile.mkdtemp())\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return float(out.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=int, default=3)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--settle-steps", type=int, default=25000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--no-yade", action="store_true")
    p.add_argument("--memory", action="store_true")
    p.add_argument("--scaling", action="store_true", help="tiltdem alone at scales 1..5 (linear in N?)")
    p.add_argument("--against", metavar="SRC", help="another tiltdem's src folder to time side by side (no YADE)")
    p.add_argument("--passes", action="store_true", help="where the serial step's time goes (pair pass, the rest)")
    p.add_argument("--pass-steps", type=int, default=2000, help="steps per timing with --passes")
    a = p.parse_args()
    if a.passes:
        passes(a)
        return
    if a.against:
        against(a.against, a)
        return
    dt = 4e-5
    have_yade = not a.no_yade and shutil.which("yade") is not None
    tiltdem_rate(1, 10, 10)  # compile (or load the cache) outside the timing
    ours, theirs = [], []
    for _ in range(a.repeat):
        ours.append(tiltdem_rate(a.scale, a.settle_steps, a.steps))
        print(f"tiltdem: {ours[-1] / 1e6:.2f} M particle-steps/s", flush=True)
        if have_yade:
            theirs.append(yade_rate(a.scale, a.settle_steps, a.steps, dt))
            print(f"YADE:    {theirs[-1] / 1e6:.2f} M particle-steps/s", flush=True)
    print(f"\n{a.repeat} rounds, N = settled scale-{a.scale} monolayer, dt = {dt}, one thread each")
    print(f"tiltdem best {max(ours) / 1e6:.2f}, median {statistics.median(ours) / 1e6:.2f} M particle-steps/s")
    if theirs:
        ratios = [o / t for o, t in zip(ours, theirs)]
        print(f"YADE    best {max(theirs) / 1e6:.2f}, median {statistics.median(theirs) / 1e6:.2f} M particle-steps/s")
        print(f"ratio   per round {', '.join(f'{r:.2f}' for r in ratios)}; median {statistics.median(ratios):.2f}x, "
              f"best/best {max(ours) / max(theirs):.2f}x")
    elif not a.no_yade:
        print("YADE not found (apt-get install yade): no ratio")
    if a.scaling:
        print("\nscaling (tiltdem, settled lattice, 2000 steps after 0.4 s): a flat rate means cost linear in N")
        for scale in range(1, 6):
            rate = tiltdem_rate(scale, 10000, 2000)
            print(f"  scale {scale} (N0 = {6 * scale * (16 * scale - 1)}): {rate / 1e6:.2f} M particle-steps/s")
    if a.memory:
        print(f"peak memory, 2370-sphere protocol (short): {peak_memory_mb(5):.0f} MB")


if __name__ == "__main__":
    main()
