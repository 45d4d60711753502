"""The README's table of the shipped sweeps: runs and estimated one-core time of each, from the
calibrated estimate (``tiltdem.sweeps.estimate``; ``tiltdem calibrate`` first for this machine's),
with the sweeps' default protocol (the adaptive interval and sleeping spheres), the adaptive interval
alone, and the paper's fixed interval; then the whole campaign file by file, and with each run once
(a sweep copies the runs that another sweep folder has done, ``sweeps.reuse``).

    python benchmarks/sweep_table.py
"""

from __future__ import annotations

import glob
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from tiltdem.sweeps.estimate import human, load_calibration, sweep_seconds  # noqa: E402
from tiltdem.sweeps.keys import run_key  # noqa: E402
from tiltdem.sweeps.spec import load_sweep  # noqa: E402


def main() -> int:
    cal = load_calibration()
    print(f"Estimated one-core time ({cal.describe()}):\n")
    print("| sweep file | runs | one core, sweep default (adaptive + sleeping) | adaptive interval alone "
          "| fixed 3 s interval |")
    print("|---|---:|---:|---:|---:|")
    protocols = ({}, {"sleeping": False}, {"adaptive_interval": False, "sleeping": False})
    totals = [0.0] * len(protocols)
    campaign = {}  # the campaign's runs, each once (sweeps.reuse copies a run another folder has done)
    n_runs = 0
    for path in sorted(glob.glob(str(ROOT / "sweeps" / "*.toml"))):
        sweep = load_sweep(path)
        times = [sweep_seconds([c.model_copy(update=p) for c in sweep.runs], cal) for p in protocols]
        if not Path(path).stem.startswith(("quick", "fig2b-small")):
            totals = [a + b for a, b in zip(totals, times)]
            campaign.update({run_key(c): c for c in sweep.runs})
            n_runs += len(sweep)
        print(f"| `{Path(path).name}` ({sweep.description}) | {len(sweep)} | " + " | ".join(map(human, times)) + " |")
    print(f"| all but `quick` and `fig2b-small` | {n_runs} | " + " | ".join(map(human, totals)) + " |")
    once = [sweep_seconds([c.model_copy(update=p) for c in campaign.values()], cal) for p in protocols]
    print(f"| the same, each run once (runs shared between sweep folders) | {len(campaign)} | "
          + " | ".join(map(human, once)) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
