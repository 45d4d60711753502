"""What recording a run costs: whole runs of this tree against another, side by side, same outputs.

    git worktree add ../old <commit>
    python benchmarks/bench_recording.py --against ../old/src --rounds 3
    python benchmarks/bench_recording.py --against ../old/src --scale 2 --theta 12 --max-extractions 60

Each round runs ``tiltdem run`` once with each tree, alternating (this tree first in odd rounds), in
fresh processes (the kernels loaded from each tree's disk cache; one run per tree first, untimed, to
compile them), and reads each run's ``wall_time`` (summary.json: the protocol without start-up and
compiling). The defaults are a pile that never avalanches (90 spheres, theta = 10 deg, every sphere
extracted: 200 simulated seconds), where the recording (the trace, the collapse frames, the
checkpoints, the table) weighs most against the steps. Then it checks that both trees wrote the same
run file (every dataset and attribute of run.h5 but the summary's wall times) and the same
extractions.csv. Prints the wall times, the median of the per-round ratios, and the verdict.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent / "src"
sys.path.insert(0, str(HERE))


def run(src: Path, args, out: Path) -> float:
    cfg = out.with_suffix(".toml")
    lines = [f"scale = {args.scale}", f"theta = {args.theta}", f"seed = {args.seed}", "adaptive_interval = true",
             f"sleeping = {'true' if args.sleeping else 'false'}"]
    if args.max_extractions is not None:
        lines.append(f"max_extractions = {args.max_extractions}")
    cfg.write_text("\n".join(lines) + "\n")
    env = dict(os.environ, PYTHONPATH=str(src))
    subprocess.run([sys.executable, "-m", "tiltdem.cli", "run", str(cfg), "--out", str(out), "--force", "--quiet"],
                   check=True, env=env, stdout=subprocess.DEVNULL)
    return float(json.loads((out / "summary.json").read_text())["wall_time"])


def differences(a: Path, b: Path) -> list[str]:
    """What differs between two run folders' run.h5 (``storage.output.run_file_contents``: every
    dataset and attribute but the summary, whose times differ) and extractions.csv."""
    from tiltdem.storage.output import run_file_contents

    da, db = run_file_contents(a / "run.h5"), run_file_contents(b / "run.h5")
    found = [f"{k}: only in the {'first' if k in da else 'second'}" for k in sorted(set(da) ^ set(db))]
    for k in sorted(set(da) & set(db)):
        x, y = np.asarray(da[k]), np.asarray(db[k])
        same = x.shape == y.shape and (np.array_equal(x, y, equal_nan=True) if x.dtype.kind == "f"
                                       else np.array_equal(x, y))
        if not same:
            found.append(f"{k}: differs")
    if (a / "extractions.csv").read_text() != (b / "extractions.csv").read_text():
        found.append("extractions.csv: differs")
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", type=Path, required=True, help="the other tree's src folder")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scale", type=int, default=1)
    ap.add_argument("--theta", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-extractions", type=int, default=None)
    ap.add_argument("--no-sleeping", dest="sleeping", action="store_false")
    args = ap.parse_args()
    trees = {"this": HERE, "other": args.against.resolve()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, src in trees.items():  # compile both trees' kernels into their caches
            run(src, argparse.Namespace(**{**vars(args), "max_extractions": 1}), tmp / f"warm-{name}")
        walls: dict[str, list[float]] = {"this": [], "other": []}
        for k in range(args.rounds):
            order = ["this", "other"] if k % 2 == 0 else ["other", "this"]
            for name in order:
                walls[name].append(run(trees[name], args, tmp / name))
            print(f"round {k + 1}: this {walls['this'][-1]:.1f} s, other {walls['other'][-1]:.1f} s", flush=True)
        ratios = [o / t for t, o in zip(walls["this"], walls["other"])]
        diff = differences(tmp / "this", tmp / "other")
    print(f"scale {args.scale}, theta {args.theta} deg, seed {args.seed}, max_extractions {args.max_extractions}: "
          f"this tree {statistics.median(walls['this']):.1f} s, the other {statistics.median(walls['other']):.1f} s "
          f"(medians); other/this per round {', '.join(f'{r:.3f}' for r in ratios)}, median {statistics.median(ratios):.3f}")
    print("outputs: the same run.h5 and extractions.csv" if not diff else "outputs DIFFER: " + "; ".join(diff[:10]))


if __name__ == "__main__":
    main()
