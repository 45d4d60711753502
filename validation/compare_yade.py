"""Compare tiltdem with YADE 2023.02a on the paper's protocol up to n = 0 (settle, shake, rest).

    python validation/compare_yade.py [--scale 1] [--theta 20]

Runs validation/yade_initial_state.py under YADE (one thread) and tiltdem with the same contact
coefficients for every contact (``wall_mass = "yade"``: YADE has one coefficient set, so walls get
the sphere-sphere c_n and c_t). Prints the mean lateral coordination z0, the histogram of z_i, and
how far the final positions are apart. The two codes sum forces in different orders, so the states
are not bit for bit the same; measured, they agree to 1e-13 to 6e-11 d in every position, with the
same coordination of every sphere (the golden data of tests/yade/, checked by the tests).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from tiltdem.config import RunConfig
from tiltdem.measure.contacts import scene_fields
from tiltdem.protocol.experiment import Experiment

HERE = Path(__file__).resolve().parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=int, default=1)
    p.add_argument("--theta", type=float, default=20.0)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "yade.json"
        subprocess.run(["yade", "-j1", "-n", "-x", str(HERE / "yade_initial_state.py"), str(a.scale), str(a.theta),
                        str(out)], check=True, capture_output=True, cwd=HERE.parent)
        yade = json.loads(out.read_text())
    z_yade = np.array(yade["z"])
    pos_yade = np.array(yade["pos"])
    exp = Experiment(RunConfig.build(scale=a.scale, theta=a.theta, wall_mass="yade", max_extractions=0))
    result = exp.run()
    z_ours, _, _ = scene_fields(exp.scene)
    inside = exp.protocol.inside_ids()
    print(f"N0 = {len(z_yade)}, theta = {a.theta} deg, after settle + shake + rest (4 s)")
    print(f"z0  YADE {z_yade.mean():.4f}   tiltdem {result.summary['z0']:.4f} (inside: {inside.size})")
    print("z_i histogram 0..6   YADE", np.bincount(z_yade, minlength=7).tolist())
    print("                  tiltdem", np.bincount(z_ours[inside], minlength=7).tolist())
    dpos = np.linalg.norm(exp.scene.pos - pos_yade, axis=1) / 0.04
    print(f"position difference / d: median {np.median(dpos):.2e}, max {dpos.max():.2e}")
    print(f"same z_i for {np.mean(z_ours == z_yade) * 100:.1f} % of the spheres")


if __name__ == "__main__":
    main()
