"""How long, and how much of the pile, moves after an extraction: the data behind the adaptive
interval's rest window and behind any sleeping scheme.

    python benchmarks/motion_after_extraction.py [--scale 3] [--theta 20] [--extractions 10] [--out F.md]

Runs the paper's fixed 3 s interval from the shared initial state and, every 0.01 s of every
interval, counts the free spheres (in the scene, not the one being extracted) faster than 1e-3
... 1e-8 m/s, and those whose contact force changed by more than 1e-3 m g since the
previous sample (a sphere at rest whose load is still being redistributed). Prints, per time since
the extraction, the median and the largest count over the intervals, and how many intervals still
had a sphere moving faster than each speed at 1 s and at the end (creep a short wait would miss).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.protocol.experiment import Experiment  # noqa: E402
from tiltdem.protocol.initial_states import InitialStates  # noqa: E402
from tiltdem.protocol.observers import Observer  # noqa: E402

SPEEDS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)  # m/s
FORCE_CHANGE = 1e-3  # of m g


class Motion(Observer):
    """Counts per chunk of each extraction interval (n >= 1)."""

    def __init__(self):
        self.samples: dict[int, list[tuple[float, list[int], int]]] = {}
        self.start: dict[int, float] = {}
        self.last_force = None

    def chunk(self, exp, n: int, stage: str) -> None:
        if stage != "extract" or n < 1:
            return
        sc = exp.scene
        if n not in self.start:
            self.start[n] = round(exp.rows[-1]["t"], 9)  # the end of the previous interval
            self.last_force = None
        free = (sc.active == 1) & (sc.imposed == 0)
        speed = np.linalg.norm(sc.vel[free], axis=1)
        mg = float(np.mean(sc.mass[free])) * 9.81
        force = sc.force[free].copy()
        changed = -1
        if self.last_force is not None and self.last_force.shape == force.shape:
            changed = int((np.linalg.norm(force - self.last_force, axis=1) > FORCE_CHANGE * mg).sum())
        self.last_force = force
        self.samples.setdefault(n, []).append((sc.time - self.start[n], [int((speed > v).sum()) for v in SPEEDS],
                                               changed))


def sample_at(rows: list, t: float) -> tuple:
    """The interval's sample nearest to ``t`` [s] after its extraction."""
    return min(rows, key=lambda row: abs(row[0] - t))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=int, default=3)
    ap.add_argument("--theta", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--extractions", type=int, default=10)
    ap.add_argument("--initial-states", default=None, help="store of shared initial states (default: a temporary one)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = RunConfig.build(scale=args.scale, theta=args.theta, seed=args.seed, max_extractions=args.extractions,
                          frame_interval=0.01)  # chunks every 0.01 s (frame_interval does not change results)
    store = InitialStates(args.initial_states or tempfile.mkdtemp(prefix="tiltdem-motion-"))
    exp = Experiment(cfg, initial_state=store)
    motion = exp.observe(Motion())
    exp.run()
    times = [0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0, 2.99]
    lines = [f"# Motion after an extraction: s = {args.scale} (N0 = {cfg.n0}), theta = {args.theta:g} deg, "
             f"seed {args.seed}, extractions 1-{args.extractions}, fixed 3 s interval", "",
             "Free spheres (not the one extracted) faster than each speed, and those whose contact force changed "
             f"by more than {FORCE_CHANGE:g} m g in the last 0.01 s: median [largest] over the intervals.", "",
             "| t after extraction [s] | " + " | ".join(f"> {v:g} m/s" for v in SPEEDS) + " | force changing |",
             "|---" * (len(SPEEDS) + 2) + "|"]
    for t in times:
        counts, changed = [], []
        for n, rows in motion.samples.items():
            _, speeds, force = sample_at(rows, t)
            counts.append(speeds)
            changed.append(force)
        c = np.array(counts)
        ch = np.array(changed)
        cells = [f"{int(np.median(c[:, i]))} [{int(c[:, i].max())}]" for i in range(len(SPEEDS))]
        lines.append(f"| {t:g} | " + " | ".join(cells) + f" | {int(np.median(ch))} [{int(ch.max())}] |")
    lines += ["", f"Intervals (of {len(motion.samples)}) with some free sphere faster than each speed:", "",
              "| at t [s] | " + " | ".join(f"> {v:g} m/s" for v in SPEEDS) + " |", "|---" * (len(SPEEDS) + 1) + "|"]
    for t in (0.3, 0.6, 1.0, 2.0, 2.99):
        moving = np.zeros(len(SPEEDS), int)
        for rows in motion.samples.values():
            moving += np.array(sample_at(rows, t)[1]) > 0
        lines.append(f"| {t:g} | " + " | ".join(str(m) for m in moving) + " |")
    report = "\n".join(lines)
    print(report)
    if args.out:
        Path(args.out).write_text(report + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
