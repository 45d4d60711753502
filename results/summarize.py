"""Per-point tables of a sweep's exported catalog, beside the paper's numbers (docs/results.md).

    python results/summarize.py results/fig6-reduced/runs.csv [more.csv ...] [--by N0 theta]

Reads the CSV of ``tiltdem catalog FOLDER --csv FILE`` (its done runs; several CSVs are read as
one, a run in two of them, by its hash, counted once) and prints Markdown:

* per point (the ``--by`` columns): seeds, regimes, z̄_0, n_c, z̄_c and r_m as mean ± standard
  deviation over the triggered runs; eq. 6's n_c from the point's measured z̄_0 and mean z̄_c, and
  from the paper's z̄_c = 4.27; φ_c by eq. 7 from the measured n_c;
* the pooled z̄_c of the triggered runs with N0 > 90 and θ > 18° (the paper's 4.27, range
  3.98-4.51), with a 95 % confidence interval of the mean (Student's t), and φ_c pooled likewise;
* the model's band against the runs, per point: eq. 6 from the point's z̄_0 at z̄_c = mean ± one
  standard deviation of the measured z̄_c (a higher z̄_c, an earlier collapse), beside the measured
  n_c's mean ± sd and range, the share of runs whose n_c lies in the band, and each run's n_c less
  eq. 6 at its own z̄_c (zero if z̄(n) follows eq. 5 to the collapse);
* with ``--difference COLUMN`` (one of the ``--by`` columns): per value of the other ``--by``
  columns, the change of the mean z̄_c and n_c of the triggered runs from the lowest to the highest
  value of COLUMN, with its standard error (sqrt(s1²/n1 + s2²/n2)) and their ratio, and the changes
  of z̄_c pooled over the groups (weighted by their inverse variances);
* with ``--paired`` too: the same from the seeds that have a triggered run at both values only, the
  mean of the per-seed differences with their standard error (sd/sqrt(n)), and in how many of those
  seeds n_c is the same at both.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from tiltdem.model import PAPER_ZC, PAPER_ZC_MAX, PAPER_ZC_MIN, Estimate, n_c_predicted, phi_c  # noqa: E402

# two-sided 95 % Student t quantiles by degrees of freedom (scipy is not a dependency)
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
       12: 2.179, 15: 2.131, 20: 2.086, 25: 2.060, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980}


def t95(dof: int) -> float:
    """The 95 % two-sided t quantile for ``dof`` degrees of freedom (the next tabulated one below)."""
    if dof < 1:
        return math.nan
    return T95[max(k for k in T95 if k <= dof)] if dof <= 120 else 1.960


def mean_sd(values, digits: int = 3) -> str:
    """"mean ± standard deviation" (ddof = 1) of the finite values, ``digits`` decimals; "-" if none."""
    e = Estimate.of(values)
    if e.count == 0:
        return "-"
    if e.count == 1:
        return f"{e.mean:.{digits}f}"
    return f"{e.mean:.{digits}f} ± {e.std:.{digits}f}"


def mean_ci(values) -> tuple[float, float, int]:
    """Mean, half-width of its 95 % confidence interval, count (of the finite values)."""
    e = Estimate.of(values)
    if e.count < 2:
        return e.mean, math.nan, e.count
    return e.mean, t95(e.count - 1) * e.std / math.sqrt(e.count), e.count


def point_table(df: pd.DataFrame, by: list[str]) -> list[str]:
    head = by + ["seeds", "regimes (none/triggered/instant)", "z̄_0", "n_c", "z̄_c", "r_m",
                 "eq. 6: n_c (our z̄_0, z̄_c)", "eq. 6: n_c (our z̄_0, z̄_c = 4.27)", "φ_c (measured n_c)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, g in df.groupby(by, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        trig = g[g.regime == "triggered"]
        n0 = int(g.N0.iloc[0])
        counts = "/".join(str(int((g.regime == r).sum())) for r in ("none", "triggered", "instant"))
        z0 = g.z0.dropna()
        ours = paper_zc = phi = "-"
        if len(trig) and len(z0):
            ours = f"{n_c_predicted(z0.mean(), trig.z_c.mean(), n0):.1f}"
            paper_zc = f"{n_c_predicted(z0.mean(), PAPER_ZC, n0):.1f}"
            phi = mean_sd([phi_c(n, n0) for n in trig.n_c])
        cells = [f"{k:g}" for k in key] + [str(len(g)), counts, mean_sd(z0), mean_sd(trig.n_c, 1), mean_sd(trig.z_c),
                                          mean_sd(trig.r_m), ours, paper_zc, phi]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def pooled(df: pd.DataFrame) -> list[str]:
    trig = df[(df.regime == "triggered") & (df.N0 > 90) & (df.theta > 18.0)]
    if trig.empty:
        return ["No triggered run with N0 > 90 and θ > 18°."]
    zc, zc_ci, n = mean_ci(trig.z_c)
    phis = [phi_c(nc, int(n0)) for nc, n0 in zip(trig.n_c, trig.N0)]
    ph, ph_ci, _ = mean_ci(phis)
    return [f"Pooled over the {n} triggered runs with N0 > 90 and θ > 18°: z̄_c = {zc:.3f} ± {zc_ci:.3f} "
            f"(95 % CI of the mean; runs range {trig.z_c.min():.2f}-{trig.z_c.max():.2f}, standard deviation "
            f"{trig.z_c.std(ddof=1):.2f}); the paper: {PAPER_ZC} ({PAPER_ZC_MIN}-{PAPER_ZC_MAX}). "
            f"φ_c = {ph:.3f} ± {ph_ci:.3f} (the paper: 0.82)."]


def band_table(df: pd.DataFrame, by: list[str]) -> list[str]:
    head = by + ["triggered runs", "eq. 6 band (z̄_c ± sd)", "n_c: mean ± sd", "n_c: range", "runs in the band",
                 "n_c − eq. 6 at the run's z̄_c"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, g in df.groupby(by, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        trig = g[(g.regime == "triggered") & g.z_c.notna() & g.n_c.notna()]
        z0 = g.z0.dropna()
        if len(trig) < 2 or not len(z0):
            continue
        n0, z0 = int(g.N0.iloc[0]), float(z0.mean())
        zc, sd = float(trig.z_c.mean()), float(trig.z_c.std(ddof=1))
        lo, hi = n_c_predicted(z0, zc + sd, n0), n_c_predicted(z0, max(zc - sd, 1e-9), n0)
        inside = int(((trig.n_c >= lo) & (trig.n_c <= hi)).sum())
        own = [n - n_c_predicted(z0, z, n0) for n, z in zip(trig.n_c, trig.z_c)]
        cells = [f"{k:g}" for k in key] + [str(len(trig)), f"{lo:.1f}-{hi:.1f}", mean_sd(trig.n_c, 1),
                                           f"{int(trig.n_c.min())}-{int(trig.n_c.max())}", f"{inside} of {len(trig)}",
                                           mean_sd(own, 1)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def change(a: pd.Series, b: pd.Series) -> tuple[float, float]:
    """The mean of ``b`` less the mean of ``a``, and its standard error sqrt(s_a²/n_a + s_b²/n_b)."""
    return float(b.mean() - a.mean()), math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))


def pooled_change(changes: list[tuple[float, float]]) -> tuple[float, float]:
    """The inverse-variance mean of (change, standard error) pairs, and its standard error."""
    w = [1 / se ** 2 for _, se in changes]
    return sum(wi * d for wi, (d, _) in zip(w, changes)) / sum(w), 1 / math.sqrt(sum(w))


def difference_table(df: pd.DataFrame, by: list[str], column: str, paired: bool = False) -> list[str]:
    others = [c for c in by if c != column]
    head = others + [f"{column}: from", "to", "seeds with both" if paired else "runs", "z̄_c: change ± standard error",
                     "in standard errors", "n_c: change ± standard error", "in standard errors"]
    if paired:
        head.append("the same n_c")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    changes = []
    trig = df[(df.regime == "triggered") & df.z_c.notna() & df.n_c.notna()]
    for key, g in (trig.groupby(others, sort=True) if others else [((), trig)]):
        key = key if isinstance(key, tuple) else (key,)
        values = sorted(g[column].unique())
        if len(values) < 2:
            continue
        a, b = g[g[column] == values[0]], g[g[column] == values[-1]]
        if paired:
            both = a.merge(b, on="seed", suffixes=("_a", "_b"))
            if len(both) < 2:
                continue
            cells = [f"{k:g}" for k in key] + [f"{values[0]:g}", f"{values[-1]:g}", str(len(both))]
        elif len(a) < 2 or len(b) < 2:
            continue
        else:
            cells = [f"{k:g}" for k in key] + [f"{values[0]:g}", f"{values[-1]:g}", f"{len(a)} and {len(b)}"]
        for q in ("z_c", "n_c"):
            if paired:
                per_seed = both[f"{q}_b"] - both[f"{q}_a"]
                d, se = float(per_seed.mean()), float(per_seed.std(ddof=1)) / math.sqrt(len(per_seed))
            else:
                d, se = change(a[q], b[q])
            digits = 3 if q == "z_c" else 1
            cells += [f"{d:+.{digits}f} ± {se:.{digits}f}", f"{d / se:.1f}" if se > 0 else "-"]
            if q == "z_c" and se > 0:
                changes.append((d, se))
        if paired:
            cells.append(f"{int((both.n_c_a == both.n_c_b).sum())} of {len(both)}")
        lines.append("| " + " | ".join(cells) + " |")
    if len(changes) > 1:
        d, se = pooled_change(changes)
        lines += ["", f"Pooled over the {len(changes)} groups: z̄_c changes by {d:+.3f} ± {se:.3f} "
                  f"({d / se:.1f} standard errors)."]
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("csv", type=Path, nargs="+", help="catalogs exported by `tiltdem catalog FOLDER --csv FILE`")
    ap.add_argument("--by", nargs="+", default=["N0", "theta"], help="the columns that make a point")
    ap.add_argument("--difference", metavar="COLUMN", help="one of the --by columns: the change of z̄_c and n_c "
                    "from its lowest to its highest value, per value of the others")
    ap.add_argument("--paired", action="store_true", help="with --difference: per-seed differences, from the seeds "
                    "with a triggered run at both values")
    args = ap.parse_args(argv)
    if args.paired and args.difference is None:
        print("error: --paired needs --difference COLUMN", file=sys.stderr)
        return 2
    if args.difference is not None and args.difference not in args.by:
        print(f"error: --difference {args.difference}: must be one of the --by columns ({' '.join(args.by)})",
              file=sys.stderr)
        return 2
    frames = []
    for path in args.csv:
        df = pd.read_csv(path)
        missing = [c for c in args.by + ["status", "regime", "N0", "theta", "z0", "n_c", "z_c", "r_m"] if c not in df]
        if missing:
            print(f"error: {path} has no column {', '.join(missing)} (a `tiltdem catalog --csv` export?)",
                  file=sys.stderr)
            return 2
        frames.append(df)
    df = pd.concat(frames, ignore_index=True)
    if "hash" in df:
        df = df.drop_duplicates(subset="hash")
    done = df[df.status == "done"]
    print(f"{len(done)} done runs of {len(df)} in {', '.join(str(p) for p in args.csv)}\n")
    print("\n".join(point_table(done, args.by)))
    print()
    print("\n".join(pooled(done)))
    band = band_table(done, args.by)
    if len(band) > 2:
        print("\nThe model's band: eq. 6 from the point's z̄_0 at its z̄_c ± sd, against the measured n_c\n")
        print("\n".join(band))
    if args.difference is not None:
        how = "paired by seed" if args.paired else "triggered runs"
        print(f"\nFrom the lowest to the highest {args.difference}, {how}\n")
        print("\n".join(difference_table(done, args.by, args.difference, args.paired)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
