"""What sets the angle where the avalanche is instant? (docs/results.md, Figure 6)

    python results/instant_boundary.py --scale 1 --theta 25 26 27 28 29 30
    python results/instant_boundary.py --scale 3 --theta 24 25 26 27 28 --variants default mu=1.0

An instant avalanche happens in the stages (settle, shake, rest), which draw no random number, so
one run of the stages per (variant, theta) decides it (``max_extractions = 0``; no run folder
is written). For each variant (one or more run parameters changed from the defaults)
it prints N_out(0), the spheres that left during the stages, per theta, and the first theta where
more than the avalanche threshold (0.8 N0) left. At 90 spheres a run takes 1-3 s, at 846 5-20 s.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.protocol.experiment import run_experiment  # noqa: E402

# name -> the run parameters it changes (docs/parameters.md)
VARIANTS = {
    "default": {},
    "fence_height=0.20": {"fence_height": 0.20},
    "fence_height=0.25": {"fence_height": 0.25},
    "mu=1.0": {"mu": 1.0},
    "restitution=0.3": {"restitution": 0.3},
    "restitution=tangential_restitution=0.3": {"restitution": 0.3, "tangential_restitution": 0.3},
    "restitution=tangential_restitution=0.5": {"restitution": 0.5, "tangential_restitution": 0.5},
    "normal_damping=classic": {"normal_damping": "classic"},
    "tangential_damping=none": {"tangential_damping": "none"},
    "wall_mass=yade": {"wall_mass": "yade"},
    "kt_ratio=1.0": {"kt_ratio": 1.0},
    "kn=1e5, dt=1e-5": {"kn": 1e5, "dt": 1e-5},
    "lattice_gap=0.001": {"lattice_gap": 0.001},
    "shake_velocity=0": {"shake_velocity": 0.0},
    "cundall_damping=0.1": {"cundall_damping": 0.1},
    "tilt_time=1": {"tilt_time": 1.0},
}


def n_out0(scale: int, theta: float, changes: dict) -> int:
    """The spheres that leave during the stages of (scale, theta) with ``changes``."""
    cfg = RunConfig.build(scale=scale, theta=theta, max_extractions=0, **changes)
    return int(run_experiment(cfg).summary["N_out0"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=int, default=1, help="system size s (W = 8 s d)")
    ap.add_argument("--theta", type=float, nargs="+", default=[25.0, 26.0, 27.0, 28.0, 29.0, 30.0],
                    help="tilt angles [deg]")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME",
                    help=f"variants to run (default: all): {', '.join(VARIANTS)}")
    args = ap.parse_args()
    n0 = RunConfig.build(scale=args.scale).n0
    print(f"N_out(0), spheres that leave in the stages, of N0 = {n0} (W = {8 * args.scale} d)\n")
    print("| variant | " + " | ".join(f"{t:g}°" for t in args.theta) + " | instant from |")
    print("|---|" + "---|" * len(args.theta) + "---|")
    for name in args.variants:
        out = [n_out0(args.scale, t, VARIANTS[name]) for t in args.theta]
        first = next((f"{t:g}°" for t, k in zip(args.theta, out) if k > 0.8 * n0), f"> {args.theta[-1]:g}°")
        print(f"| {name} | " + " | ".join(str(k) for k in out) + f" | {first} |", flush=True)


if __name__ == "__main__":
    main()
