"""Phase classification from a catalog: (theta, W/d, mu) -> regime, with the fraction of seeds in each.

The regime of a point is the one most of its seeds reached (ties go to the more unstable regime:
instant over triggered over none, and any of them over undecided); ``frac_none``, ``frac_triggered``,
``frac_instant`` and ``frac_undecided`` say how the seeds split. A run stopped before it could decide
(``max_extractions`` reached with spheres left and no avalanche: regime null in its summary) counts
as undecided, never as none: a point most of whose runs are undecided is "undecided".
"""

from __future__ import annotations

REGIMES = ("none", "triggered", "instant")
UNDECIDED = "undecided"
TIE_ORDER = ("instant", "triggered", "none", UNDECIDED)
ALL_REGIMES = (*REGIMES, UNDECIDED)


def regime_fractions(g) -> dict[str, float]:
    """The fraction of the runs of ``g`` (catalog rows) in each regime of ALL_REGIMES (null: undecided)."""
    counts = g["regime"].fillna(UNDECIDED).value_counts()
    return {r: float(counts.get(r, 0)) / len(g) for r in ALL_REGIMES}


def phase_table(df, by: tuple[str, ...] = ("theta", "W_d", "mu")):
    """One row per point of ``by`` over the done runs of ``df`` (a catalog frame)."""
    import pandas as pd

    cols = (list(by) + ["runs", "regime"] + [f"frac_{r}" for r in ALL_REGIMES]
            + ["r_m_mean", "n_c_mean", "z_c_mean"])
    if df.empty:
        return pd.DataFrame(columns=cols)
    df = df[df["status"] == "done"] if "status" in df else df
    rows = []
    for key, g in df.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        fracs = regime_fractions(g)
        best = max(TIE_ORDER, key=lambda r: (fracs[r], -TIE_ORDER.index(r)))
        rows.append({**dict(zip(by, key)), "runs": int(len(g)), "regime": best,
                     **{f"frac_{r}": fracs[r] for r in ALL_REGIMES},
                     "r_m_mean": float(g["r_m"].mean()),
                     "n_c_mean": float(g["n_c"].mean()) if g["n_c"].notna().any() else float("nan"),
                     "z_c_mean": float(g["z_c"].mean()) if g["z_c"].notna().any() else float("nan")})
    return pd.DataFrame(rows, columns=cols)
