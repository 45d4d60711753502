"""The README's table of the shipped sweeps: runs and estimated one-core time of each, from the
calibrated estimate (``tiltdem.sweeps.estimate``; ``tiltdem calibrate`` first for this machine's),
with the paper's fixed interval beside the sweeps' default protocol.

    python benchmarks/sweep_table.py
"""

from __future__ import annotations

import glob
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from tiltdem.sweeps.estimate import human, load_calibration, sweep_seconds  # noqa: E402
from tiltdem.sweeps.spec import load_sweep  # noqa: E402


def main() -> int:
    cal = load_calibration()
    print(f"Estimated one-core time ({cal.describe()}):\n")
    print("| sweep file | runs | one core, sweep default | one core, fixed 3 s interval |")
    print("|---|---:|---:|---:|")
    totals = [0.0, 0.0]
    for path in sorted(glob.glob(str(ROOT / "sweeps" / "*.toml"))):
        sweep = load_sweep(path)
        new = sweep_seconds(sweep.runs, cal)
        old = sweep_seconds([c.model_copy(update={"adaptive_interval": False}) for c in sweep.runs], cal)
        if not Path(path).stem.startswith(("quick", "fig2b-small")):
            totals[0] += new
            totals[1] += old
        print(f"| `{Path(path).name}` ({sweep.description}) | {len(sweep)} | {human(new)} | {human(old)} |")
    print(f"| the shipped campaign (all but quick and fig2b-small) | | {human(totals[0])} | {human(totals[1])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
