"""What a run's protocol costs the host outside the compiled steps, per chunk (for issue 15's ensembles).

    python benchmarks/protocol_host_time.py [--scale 1] [--theta 20] [--extractions 20]

Runs the GPU backend's protocol (the adaptive interval, no sleeping spheres) through the
``Experiment`` API on the CPU, from a shared initial state in a temporary folder (a first run
stores it and loads the kernels; the second, seed 2, is timed), and times every call of the
compiled steps (``Scene.run_steps_cpu``). The rest of the wall time is the host's own work per chunk:
the rest test, the observers (trace, collapse captures, snapshots at measurements), the chunk
bookkeeping. In an ensemble every run does that in its own thread, under the GIL, between launches.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.engine.scene import Scene  # noqa: E402
from tiltdem.protocol.experiment import Experiment  # noqa: E402
from tiltdem.protocol.initial_states import InitialStates  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=int, default=1)
    ap.add_argument("--theta", type=float, default=20.0)
    ap.add_argument("--extractions", type=int, default=20)
    args = ap.parse_args(argv)
    spent = {"s": 0.0, "calls": 0, "steps": 0}
    compiled = Scene.run_steps_cpu

    def timed(scene, n_steps):
        t = time.perf_counter()
        out = compiled(scene, n_steps)
        spent["s"] += time.perf_counter() - t
        spent["calls"] += 1
        spent["steps"] += n_steps
        return out

    Scene.run_steps_cpu = timed
    with tempfile.TemporaryDirectory() as store:
        for seed in (1, 2):
            cfg = RunConfig.build(scale=args.scale, theta=args.theta, seed=seed, adaptive_interval=True,
                                  sleeping=False, max_extractions=args.extractions)
            spent.update(s=0.0, calls=0, steps=0)
            start = time.perf_counter()
            Experiment(cfg, initial_state=InitialStates(store)).run()
            wall = time.perf_counter() - start
    host = wall - spent["s"]
    print(f"N0 = {cfg.n0}, theta = {args.theta:g} deg, seed 2, {args.extractions} extractions: wall {wall:.1f} s, "
          f"compiled steps {spent['s']:.1f} s in {spent['calls']} chunks of {spent['steps'] / spent['calls']:.0f} "
          f"steps; outside them {host:.2f} s, {host / spent['calls'] * 1e3:.2f} ms per chunk")
    return 0


if __name__ == "__main__":
    sys.exit(main())
