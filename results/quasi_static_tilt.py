"""How far does a settled pile hold if the plane is tilted slowly? (docs/results.md, Figure 6)

    python results/quasi_static_tilt.py --scale 1 --theta 26 --step 0.5 --hold 1
    python results/quasi_static_tilt.py --scale 3 --theta 24 --step 1 --hold 3

The protocol's stages (settle, shake, rest; the defaults) at --theta, where the pile holds; then
the plane is tilted by --step degrees at a time (``Scene.set_gravity``: g turned in the plane's
frame, at once) and held --hold seconds, until more than 0.8 N0 spheres have left or 40 deg. Prints
the spheres that have left after each hold. The protocol itself never tilts: it releases the lattice
at its final angle, so this measures how much of the instant avalanche is that release's impact.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.engine.removal import MIGRATED  # noqa: E402
from tiltdem.protocol.experiment import Experiment  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=int, default=1, help="system size s (W = 8 s d)")
    ap.add_argument("--theta", type=float, default=26.0, help="angle of the stages [deg]")
    ap.add_argument("--step", type=float, default=0.5, help="tilt added each time [deg]")
    ap.add_argument("--hold", type=float, default=1.0, help="time held at each angle [s]")
    args = ap.parse_args()

    cfg = RunConfig.build(scale=args.scale, theta=args.theta, max_extractions=0)
    experiment = Experiment(cfg)
    experiment.run()  # the stages, then no extraction
    scene = experiment.scene

    def left() -> int:
        return int((scene.removed_reason == MIGRATED).sum())

    print(f"N0 = {cfg.n0} (W = {8 * args.scale} d); after the stages at {args.theta:g} deg: {left()} left")
    theta = args.theta
    while theta < 40.0 and left() <= 0.8 * cfg.n0:
        theta += args.step
        scene.set_gravity(cfg.gravity_vector(theta))
        scene.run(time=args.hold)
        print(f"theta = {theta:.2f} deg, after {args.hold:g} s: {left()} left", flush=True)


if __name__ == "__main__":
    main()
