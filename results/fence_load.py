"""Who holds the pile at n = 0: the floor's friction or the fence? (docs/results.md, Figure 8)

    python results/fence_load.py runs/fig8     # every stored initial state of a sweep folder
    python results/fence_load.py DIR...        # initial-state entries (folders with state.json)

For each stored initial state (the pile after the stages, the same for every seed of a point):
the downhill component of the pile's weight, N m g sin(theta), and the share of it that the floor's
tangential forces, the downhill plate and the other three plates carry (their +y components; the
shares add up to 1 for a pile at rest, since the sphere-sphere forces cancel in pairs); then, for the
spheres touching the downhill plate (the front row), the floor's normal force on them and the
plate's force normal to the floor, in units of m g cos(theta): a front sphere that the fence lifts
off the floor (floor force 0) is about to roll over it. The contact angle is that of a resting
sphere on the plate's top edge, atan((d/2 - h) / sqrt(d h - h^2)) from the floor.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from tiltdem.storage.checkpoint import read_checkpoint  # noqa: E402


def budget(entry: Path) -> dict:
    """The pile's load budget at n = 0 of one initial-state entry."""
    stage = json.loads((entry / "state.json").read_text())["stage_values"]
    scene, _, _, _ = read_checkpoint(entry)
    inside = scene["spheres.active"] == 1
    mass = scene["spheres.mass"][inside]
    theta = math.radians(stage["theta"])
    weight_down = float(mass.sum()) * stage["gravity"] * math.sin(theta)
    weight_normal = float(mass.mean()) * stage["gravity"] * math.cos(theta)  # one sphere's
    floor_y = float(scene["walls.floor_ft"][inside][:, 1].sum())
    on_sphere = (scene["walls.plate_fn"][inside][:, :, None] * scene["walls.plate_normal"][inside]
                 + scene["walls.plate_ft"][inside])  # (n, plate, 3): force of each plate on each sphere [N]
    plates_y = on_sphere[:, :, 1].sum(axis=0)
    downhill = int(np.argmin(scene["walls.box_hi"][:, 1]))
    front = np.linalg.norm(on_sphere[:, downhill, :], axis=1) > 0.0
    h = stage["fence_height"] * stage["diameter"]
    r = 0.5 * stage["diameter"]
    floor_fn = scene["walls.floor_fn"][inside][front] / weight_normal
    return dict(h_d=stage["fence_height"], theta=stage["theta"], mu=stage["mu"], n=int(inside.sum()),
                floor=floor_y / weight_down, fence=plates_y[downhill] / weight_down,
                others=(plates_y.sum() - plates_y[downhill]) / weight_down, front=int(front.sum()),
                floor_fn_min=float(floor_fn.min()) if front.any() else math.nan,
                floor_fn_mean=float(floor_fn.mean()) if front.any() else math.nan,
                lift=float(on_sphere[front, downhill, 2].mean() / weight_normal) if front.any() else math.nan,
                angle=math.degrees(math.atan2(r - h, math.sqrt(2.0 * r * h - h * h))))


def entries(paths: list[Path]) -> list[Path]:
    found = []
    for path in paths:
        if (path / "state.json").exists():
            found.append(path)
        else:
            found += sorted(p.parent for p in (path / "initial-states").glob("*/state.json"))
    return found


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", type=Path, help="sweep folders or initial-state entries")
    rows = sorted((budget(e) for e in entries(p.parse_args().paths)), key=lambda b: (b["theta"], b["mu"], b["h_d"]))
    if not rows:
        sys.exit("no stored initial state found (a sweep folder's initial-states/<key>/state.json)")
    print("| h/d | θ [°] | μ | N | floor | downhill fence | other plates | front spheres "
          "| their floor force (min, mean) | the fence's lift | edge contact angle [°] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for b in rows:
        print(f"| {b['h_d']:.2f} | {b['theta']:g} | {b['mu']:g} | {b['n']} | {b['floor']:.3f} | {b['fence']:.3f} "
              f"| {b['others']:.3f} | {b['front']} | {b['floor_fn_min']:.2f}, {b['floor_fn_mean']:.2f} "
              f"| {b['lift']:.2f} | {b['angle']:.0f} |")


if __name__ == "__main__":
    main()
