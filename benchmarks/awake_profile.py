"""How many spheres are awake, and what a step costs, through one run with sleeping spheres.

    python benchmarks/awake_profile.py [--scale 2] [--theta 12] [--seed 1] [--extractions 300] [--per 50] [--plain]

Runs one adaptive-interval run with sleeping spheres (the sweep defaults; ``--plain``: without)
through the ``Experiment`` API, its stages from a shared initial state in a temporary folder, and
records at every chunk (``frame_interval``) the step, the active and the sleeping spheres and the
wall clock. Prints the awake fraction of the sphere-steps, and the wall time per step and per
sphere-step (awake or not), per ``--per`` extractions (compare the wall per sphere-step with
``bench_engine.py``'s settled pile on the same machine, in the same sitting).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.protocol.experiment import Experiment  # noqa: E402
from tiltdem.protocol.initial_states import InitialStates  # noqa: E402
from tiltdem.protocol.observers import Observer  # noqa: E402


class AwakeCounter(Observer):
    """(extraction, step, active, asleep, wall clock) at every chunk."""

    def __init__(self):
        self.rows = []

    def chunk(self, exp, n, stage):
        sc = exp.scene
        self.rows.append((n, sc.step, int((sc.active == 1).sum()), int(sc.asleep.sum()), time.perf_counter()))


def report(rows: np.ndarray, per: int = 50) -> list[str]:
    """The awake fraction and the wall per step, per ``per`` extractions, from the counter's rows."""
    n, step, active, asleep, clock = rows.T
    d_step, d_t = np.diff(step), np.diff(clock)
    same = (d_step > 0) & (np.diff(n) == 0)  # chunks inside one interval (no extraction, measurement between)
    awake, sleeping = active[1:] - asleep[1:], asleep[1:]
    aw = (awake[same] * d_step[same]).sum()
    sl = (sleeping[same] * d_step[same]).sum()
    lines = [f"awake fraction of the sphere-steps: {aw / (aw + sl):.3f}; wall per sphere-step (awake or not) "
             f"{d_t[same].sum() * 1e9 / (aw + sl):.0f} ns", "",
             "| extractions | awake fraction | spheres (mean) | ns per step | ns per sphere-step | chunks |",
             "|---|---|---|---|---|---|"]
    for lo in range(0, int(n.max()) + 1, per):
        m = same & (n[1:] >= lo) & (n[1:] < lo + per)
        if m.any():
            frac = (awake[m] * d_step[m]).sum() / ((awake[m] + sleeping[m]) * d_step[m]).sum()
            lines.append(f"| {lo}-{lo + per - 1} | {frac:.2f} | {np.mean(active[1:][m]):.0f} | "
                         f"{d_t[m].sum() / d_step[m].sum() * 1e9:.0f} | "
                         f"{d_t[m].sum() / (active[1:][m] * d_step[m]).sum() * 1e9:.0f} | {m.sum()} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--theta", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--extractions", type=int, default=300)
    ap.add_argument("--per", type=int, default=50, help="extractions per row of the table")
    ap.add_argument("--plain", action="store_true", help="without sleeping spheres (every sphere integrated)")
    args = ap.parse_args(argv)
    cfg = RunConfig.build(scale=args.scale, theta=args.theta, seed=args.seed, adaptive_interval=True,
                          sleeping=not args.plain, max_extractions=args.extractions)
    with tempfile.TemporaryDirectory() as store:
        exp = Experiment(cfg, initial_state=InitialStates(store))
        counter = exp.observe(AwakeCounter())
        start = time.perf_counter()
        res = exp.run()
        wall = time.perf_counter() - start
    print(f"N0 = {cfg.n0}, theta = {cfg.theta:g} deg, seed {cfg.seed}: {res.summary['n_extractions']} extractions, "
          f"{res.summary['sim_time']:.1f} s simulated in {wall:.0f} s (compiling included)")
    print("\n".join(report(np.array(counter.rows, dtype=float), args.per)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
