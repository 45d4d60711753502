"""Phase classification from a catalog: (theta, W/d, mu) -> regime, with the fraction of seeds in each.

The regime of a point is the one most of its seeds reached (ties go to the more unstable regime:
instant over triggered over none); ``frac_none``, ``frac_triggered`` and ``frac_instant`` say how
the seeds split. A run stopped before it could decide (``max_extractions`` reached with spheres
left and no avalanche: regime null in its summary) counts in ``frac_undecided``, never as none; a
point whose runs are all undecided is "undecided".
"""

from __future__ import annotations

REGIMES = ("none", "triggered", "instant")
UNDECIDED = "undecided"
TIE_ORDER = ("instant", "triggered", "none")


def phase_table(df, by: tuple[str, ...] = ("theta", "W_d", "mu")):
    """One row per point of ``by`` over the done runs of ``df`` (a catalog frame)."""
    import pandas as pd

    cols = (list(by) + ["runs", "regime"] + [f"frac_{r}" for r in (*REGIMES, UNDECIDED)]
            + ["r_m_mean", "n_c_mean", "z_c_mean"])
    if df.empty:
        return pd.DataFrame(columns=cols)
    df = df[df["status"] == "done"] if "status" in df else df
    rows = []
    for key, g in df.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        counts = g["regime"].fillna(UNDECIDED).value_counts()
        n = int(len(g))
        fracs = {r: float(counts.get(r, 0)) / n for r in (*REGIMES, UNDECIDED)}
        best = max(TIE_ORDER, key=lambda r: (fracs[r], -TIE_ORDER.index(r)))
        if fracs[best] == 0.0:
            best = UNDECIDED
        rows.append({**dict(zip(by, key)), "runs": n, "regime": best,
                     **{f"frac_{r}": fracs[r] for r in (*REGIMES, UNDECIDED)},
                     "r_m_mean": float(g["r_m"].mean()),
                     "n_c_mean": float(g["n_c"].mean()) if g["n_c"].notna().any() else float("nan"),
                     "z_c_mean": float(g["z_c"].mean()) if g["z_c"].notna().any() else float("nan")})
    return pd.DataFrame(rows, columns=cols)
