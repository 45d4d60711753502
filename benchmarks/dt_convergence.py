"""z̄_0, the mean lateral coordination after the stages, against the time step dt.

    python benchmarks/dt_convergence.py [--scales 1 2 3 5] [--dt 5e-6 1e-5 2e-5 2.5e-5 4e-5 5e-5 8e-5]

Runs the paper's stages (settle 1 s, shake 2 s, rest 1 s; no extraction) through the ``Experiment``
API for each scale and dt, and prints a Markdown table of z̄_0, the number of sphere-sphere contacts
and how many of them overlap by less than 0.1 µm (the in-row contacts whose count dt moves), and
each run's wall time. Each default dt divides the stages (1 s) into a whole number of steps. The
stages depend on no seed, so one run per (scale, dt) is the whole answer.
docs/physics.md ("The time step and z̄_0") gives the table of 2026-12-21.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.protocol.experiment import Experiment  # noqa: E402

SHALLOW = 1e-7  # [m]: an overlap below 0.1 µm counts as shallow (the settled in-row contacts carry ~1 µm)


def initial_state(scale: int, dt: float) -> dict:
    """z̄_0 and the sphere-sphere contacts of the stages at (scale, dt) (θ = 20°, the other defaults)."""
    exp = Experiment(RunConfig.build(scale=scale, dt=dt, max_extractions=0))
    start = time.perf_counter()
    res = exp.run()
    wall = time.perf_counter() - start
    contacts = exp.scene.contacts()
    overlap = np.asarray(contacts.overlap)[np.asarray(contacts.kind) == 0]
    return {"z0": res.summary["z0"], "pairs": int(overlap.size), "shallow": int((overlap < SHALLOW).sum()),
            "wall": wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scales", type=int, nargs="+", default=[1, 2, 3, 5])
    ap.add_argument("--dt", type=float, nargs="+", default=[5e-6, 1e-5, 2e-5, 2.5e-5, 4e-5, 5e-5, 8e-5])
    args = ap.parse_args(argv)
    print("| scale (N0) | dt [s] | z̄_0 | sphere-sphere contacts | of them < 0.1 µm | wall [s] |")
    print("|---|---|---|---|---|---|")
    for scale in args.scales:
        for dt in args.dt:
            r = initial_state(scale, dt)
            n0 = RunConfig.build(scale=scale).n0
            print(f"| {scale} ({n0}) | {dt:g} | {r['z0']:.4f} | {r['pairs']} | {r['shallow']} | {r['wall']:.0f} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
