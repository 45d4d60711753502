"""How z̄_0 and z̄_c depend on the counting of contacts: a contact counted only above an overlap threshold.

    python results/contact_threshold.py results/contact-threshold/z_threshold.csv
    python results/contact_threshold.py results/contact-threshold/z_threshold.csv \\
        --collect results/fig6-large/runs.csv runs/fig6          # write the table first

The runs count a lateral contact (sphere-sphere or sphere-fence, never the floor) while its overlap
δ > 0 (``contact_threshold`` = 0, docs/physics.md). The overlaps are tiny: a ping-pong ball weighs
0.029 N and k_n = 10^4 N/m, so a contact carrying one weight overlaps by 3 µm (the median lateral
overlap of these runs is 1.4-3.8 µm). ``--collect`` reads, for every done triggered run of a catalog (its folders under the sweep
folder, which stay out of git), the stored states at n = 0 (z̄_0) and at the end of interval
n_s − 1 (z̄_c), counts each state's contacts again with δ > threshold for the thresholds below
(over the spheres inside, an extracted sphere still rising left out, as the runs do), and writes one
row per run and threshold. At threshold 0 it must give the runs' own z̄_0 and z̄_c to
the bit (checked: the stored contacts are the ones the run counted).

Printed per threshold: z̄_0 at 846 spheres, 20°; the pooled z̄_c over N0 > 90 and θ > 18° with its
95 % confidence interval (``summarize.py``'s rule); the change of z̄_c from the lowest to the highest
θ (20° to 24° here) per N0 with its standard error, and pooled by inverse variance; and eq. 6's
n_c from each point's z̄_0 and mean z̄_c at that threshold against the measured n_c (which no
threshold changes: the regimes count spheres, not contacts).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from summarize import change, mean_ci, pooled_change  # noqa: E402

from tiltdem.analysis.run import Run  # noqa: E402
from tiltdem.model import PAPER_ZC, n_c_predicted  # noqa: E402
from tiltdem.storage.vtk import KIND_FLOOR, KIND_SPHERE  # noqa: E402  (the contacts' kind codes)

# overlap thresholds [d]: 0 (the runs' rule), then 4 nm to 1.2 µm for d = 40 mm
THRESHOLDS = (0.0, 1e-7, 1e-6, 3e-6, 1e-5, 3e-5)


def z_mean(state, threshold: float, extracted=()) -> float:
    """Mean lateral coordination of the spheres inside in a stored state, a contact counted while its
    overlap exceeds ``threshold`` [m] (a contact with a sphere outside counts for the one inside).
    ``extracted``: the ids extracted so far; one still there is rising, and the runs leave it out."""
    c = state.contacts
    use = (c.kind != KIND_FLOOR) & (c.overlap > threshold)
    where = {int(k): q for q, k in enumerate(state.id)}
    z = np.zeros(len(state.id), dtype=np.int64)
    for kind, a, b in zip(c.kind[use], c.id1[use], c.id2[use]):
        z[where[int(b)]] += 1
        if kind == KIND_SPHERE:  # both spheres
            z[where[int(a)]] += 1
    counted = state.inside & ~np.isin(state.id, np.asarray(extracted, dtype=np.int64))
    return float(z[counted].mean())


def collect(runs_csv: Path, sweep: Path, out: Path) -> None:
    """z̄_0 and z̄_c at every threshold for the done triggered runs of ``runs_csv`` (folders under ``sweep``)."""
    cat = pd.read_csv(runs_csv)
    rows = []
    for r in cat[(cat.status == "done") & (cat.regime == "triggered")].itertuples():
        with Run(sweep / r.folder) as run:
            d = run.d
            n_crit = int(r.n_s) - 1
            start, critical = run.snapshot(0), run.snapshot(n_crit)
            table = run.table
            extracted = table.extracted_id[(table.n >= 1) & (table.n <= n_crit)].to_numpy()
            for t in THRESHOLDS:
                z0, zc = z_mean(start, t * d), z_mean(critical, t * d, extracted)
                if t == 0.0 and (z0 != r.z0 or zc != r.z_c):
                    raise SystemExit(f"{sweep / r.folder}: counting with δ > 0 gives z0 = {z0}, z_c = {zc}, "
                                     f"the run measured {r.z0}, {r.z_c}: the stored contacts are not the counted ones")
                rows.append({"hash": r.hash, "N0": r.N0, "theta": r.theta, "seed": r.seed, "n_c": r.n_c,
                             "threshold_d": t, "z0": z0, "z_c": zc})
    if not rows:
        raise SystemExit(f"{runs_csv}: no done triggered runs, nothing to collect")
    pd.DataFrame(rows).to_csv(out, index=False)
    print(f"wrote {out} ({len(rows) // len(THRESHOLDS)} runs, {len(THRESHOLDS)} thresholds)")


def rises(g: pd.DataFrame) -> tuple[dict[int, tuple[float, float]], tuple[float, float]]:
    """The change of z̄_c from the lowest to the highest θ per N0 that has both (mean difference, its
    standard error), and pooled over those N0 (inverse-variance weights)."""
    per = {}
    for n0, h in g.groupby("N0"):
        thetas = sorted(h.theta.unique())
        a, b = h[h.theta == thetas[0]].z_c, h[h.theta == thetas[-1]].z_c
        if len(thetas) < 2 or len(a) < 2 or len(b) < 2:
            continue
        per[int(n0)] = change(a, b)
    return per, (pooled_change(list(per.values())) if per else (math.nan, math.nan))


def report(df: pd.DataFrame) -> list[str]:
    d = 0.04  # the default diameter [m], for the nm column only
    lo, hi = df.theta.min(), df.theta.max()
    sizes = sorted(rises(df[df.threshold_d == 0.0])[0])
    lines = ["| threshold [d] | [nm] | z̄_0 (846, 20°) | z̄_c pooled (N0 > 90, θ > 18°), ± 95 % CI | runs | "
             + " | ".join(f"z̄_c {lo:g}° to {hi:g}°, N0 = {n0}" for n0 in sizes)
             + " | the same, pooled over N0 | eq. 6 n_c / measured n_c, per point (range) |",
             "|" + "---|" * (7 + len(sizes))]
    for t, g in df.groupby("threshold_d", sort=True):
        ref = g[(g.N0 == 846) & (g.theta == 20.0)]
        z0 = f"{ref.z0.mean():.3f}" if len(ref) else "-"
        big = g[(g.N0 > 90) & (g.theta > 18.0)]
        zc, ci, n = mean_ci(big.z_c)
        per, (dz, se) = rises(g)
        ratios = [n_c_predicted(p.z0.mean(), p.z_c.mean(), int(n0)) / p.n_c.mean()
                  for (n0, _), p in g.groupby(["N0", "theta"])]
        cells = [f"{per[n0][0]:+.2f} ± {per[n0][1]:.2f}" if n0 in per else "-" for n0 in sizes]
        lines.append(f"| {t:g} | {t * d * 1e9:.0f} | {z0} | {zc:.3f} ± {ci:.3f} | {n} | " + " | ".join(cells)
                     + f" | {dz:+.3f} ± {se:.3f} ({dz / se:.1f} SE) | {min(ratios):.2f}-{max(ratios):.2f} |")
    lines += ["", "(The changes with θ: mean difference ± its standard error. The paper: z̄_0 ≈ 5.22, "
              f"z̄_c = {PAPER_ZC}; the measured n_c is the same at every threshold.)"]
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("table", type=Path, help="z̄_0, z̄_c per run and threshold (written by --collect)")
    ap.add_argument("--collect", nargs=2, type=Path, metavar=("RUNS_CSV", "SWEEP"),
                    help="first write the table from a catalog CSV and its sweep folder's runs")
    args = ap.parse_args(argv)
    if args.collect:
        collect(args.collect[0], args.collect[1], args.table)
    print("\n".join(report(pd.read_csv(args.table))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
