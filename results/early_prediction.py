"""Is a run's n_c predictable from its initial state, or from its first extractions? (docs/results.md)

    python results/early_prediction.py results/fig6-reduced/runs.csv results/fig6-reduced/z_mean.csv
    python results/early_prediction.py ... --collect runs/fig6-reduced    # write z_mean.csv first

``z_mean.csv`` holds z̄(n) and N_in(n) of every done triggered run (``--collect`` takes them from the
run folders of a sweep, which stay out of git). For each point (N0, θ) and each run that had not
started to collapse by extraction m (n_s > m, m = half of eq. 6's n_c for the paper's z̄_0 and
z̄_c, so before any typical collapse), three predictions of n_c, all with the paper's z̄_c = 4.27
(not fitted to these runs):

* **initial state**: eq. 6 from the point's z̄_0. Every seed of a point starts from the same
  stored state (the stages draw no random number), so this is one number per point;
* **eq. 5 from z̄(m)**: eq. 6 restarted at extraction m, n_c = m + ln(4.27 / z̄(m)) / ln(1 - 2/(N0 - m));
* **trend to m**: ln z̄(n) fitted by a straight line over n = 0..m, extrapolated to ln 4.27.

Printed per point: the runs used, the spread of the measured n_c, and each prediction's
root-mean-square error against the measured n_c, beside the baseline of knowing nothing of the run:
the mean n_c of the point's other seeds (leave one out). A prediction is useful only if its error
is well below that baseline. The initial-state prediction is one number per point, so its error is
the spread about the mean plus its bias: it cannot beat the baseline by more than the leave-one-out
penalty (a factor sqrt(k / (k - 1)) for k runs).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from tiltdem.model import PAPER_ZC, n_c_predicted, paper_n_c  # noqa: E402


def collect(runs_csv: Path, sweep: Path, out: Path) -> None:
    """z̄(n), N_in(n) of the done triggered runs of ``runs_csv`` from their folders under ``sweep``."""
    cat = pd.read_csv(runs_csv)
    rows = []
    for r in cat[(cat.status == "done") & (cat.regime == "triggered")].itertuples():
        table = pd.read_csv(sweep / r.folder / "extractions.csv", usecols=["n", "N_in", "z_mean"])
        rows.append(table.assign(hash=r.hash))
    if not rows:
        raise SystemExit(f"{runs_csv}: no done triggered runs, nothing to collect")
    pd.concat(rows)[["hash", "n", "N_in", "z_mean"]].to_csv(out, index=False)
    print(f"wrote {out} ({len(rows)} runs)")


def rms(err) -> float:
    e = np.asarray(err, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def predictions(cat: pd.DataFrame, z: pd.DataFrame) -> list[str]:
    done = cat[(cat.status == "done") & (cat.regime == "triggered")]
    if done.empty:
        return ["no done triggered runs: nothing to predict"]
    lines = ["| N0 | θ | m | runs with n_s > m (of) | n_c: mean ± sd | RMS error: the other seeds' mean | "
             "initial state | eq. 5 from z̄(m) | trend to m |", "|---|---|---|---|---|---|---|---|---|"]
    missing = 0
    for (n0, theta), g in done.groupby(["N0", "theta"]):
        n0 = int(n0)
        m = max(1, paper_n_c(n0) // 2)
        use = g[(g.n_s > m) & g.hash.isin(z.hash)]
        missing += int(((g.n_s > m) & ~g.hash.isin(z.hash)).sum())
        err_init, err_eq5, err_trend = [], [], []
        err_base = [(use.n_c.sum() - r.n_c) / (len(use) - 1) - r.n_c for r in use.itertuples()] if len(use) > 1 else []
        for r in use.itertuples():
            zr = z[z.hash == r.hash].set_index("n").sort_index()
            z_m = float(zr.z_mean.loc[m])
            err_init.append(n_c_predicted(r.z0, PAPER_ZC, n0) - r.n_c)
            err_eq5.append(m + math.log(PAPER_ZC / z_m) / math.log(1.0 - 2.0 / (n0 - m)) - r.n_c)
            early = zr.loc[0:m]
            slope, intercept = np.polyfit(early.index.to_numpy(float), np.log(early.z_mean.to_numpy()), 1)
            err_trend.append((math.log(PAPER_ZC) - intercept) / slope - r.n_c if slope < 0 else math.inf)
        spread = f"{use.n_c.mean():.1f} ± {use.n_c.std(ddof=1):.1f}" if len(use) > 1 else "-"
        lines.append(f"| {n0} | {theta:g} | {m} | {len(use)} ({len(g)}) | {spread} | {rms(err_base):.1f} | "
                     f"{rms(err_init):.1f} | {rms(err_eq5):.1f} | {rms(err_trend):.1f} |")
    if missing:
        lines.append(f"({missing} run(s) left out: not in the z̄(n) table)")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs_csv", type=Path, help="a catalog exported by `tiltdem catalog FOLDER --csv FILE`")
    ap.add_argument("z_table", type=Path, help="z̄(n) of its runs (written by --collect)")
    ap.add_argument("--collect", type=Path, metavar="SWEEP", help="first write z_table from this sweep folder's runs")
    args = ap.parse_args(argv)
    if args.collect:
        collect(args.runs_csv, args.collect, args.z_table)
    print("\n".join(predictions(pd.read_csv(args.runs_csv), pd.read_csv(args.z_table))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
