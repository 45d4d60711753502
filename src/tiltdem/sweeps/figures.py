"""The paper's figures that need many runs, drawn from one or more sweep catalogs.

* Figure 2: (a) r_m vs theta for each W; (b) phase diagram theta vs W/d; (c) theta vs mu at one W.
* Figure 6: z_c and n_c vs N0 for each theta, mean +- standard deviation over seeds, with the model.
* Figures 7-9: z_c and n_c vs mu, vs h/d and vs kn/(P d), with the model's value and band.

Every function takes a catalog frame (``Catalog(...).frame()`` or ``open_frames([...])``) of done runs
and writes a PNG (and a PDF if asked) with ``tiltdem.figures.style``. Means and standard deviations
are over the seeds of each point; runs without an avalanche (n_c -> N0, z_c undefined) are left out
of the z_c and n_c panels and counted in the panel's note; Figure 6 shows only the avalanches
triggered by extraction (the model's regime), Figures 7-9 the instant ones too (n_c = 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures.style import REGIME_MARKERS, figure, save
from .phases import phase_table

# the paper's model (eqs. 4-7) and its numbers
Z0_PAPER = 5.22
ZC_PAPER = 4.27
ZC_BAND = (3.98, 4.51)
DEFAULTS = {"mu": 0.7, "fence_height": 0.17, "kn": 1.0e4, "theta": 20.0}


def n_c_model(n0, z0: float = Z0_PAPER, zc: float = ZC_PAPER):
    """n_c = ln(z_c / z0) / ln(1 - 2 / N0) (paper eq. 6)."""
    n0 = np.asarray(n0, dtype=float)
    return np.log(zc / z0) / np.log(1.0 - 2.0 / n0)


def _done(df):
    return df[df["status"] == "done"] if "status" in df.columns else df


def _near(series, value, tol=1e-9):
    return (series - value).abs() <= tol * max(1.0, abs(value))


def _no_data(ax, text="no runs in the catalog for this panel"):
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _stats(df, x: str, y: str):
    g = df.groupby(x)[y]
    out = g.agg(["mean", "std", "count"]).reset_index()
    out["std"] = out["std"].fillna(0.0)
    return out


# ---------------------------------------------------------------------- Figure 2
def figure2(df, out: str | Path, mu: float = DEFAULTS["mu"], width_c: float = 24.0, pdf: bool = False,
            panels: str = "abc") -> list[Path]:
    """Figure 2 of the paper from the runs in ``df``: (a) r_m vs theta for each W (at ``mu``);
    (b) the regimes in the (W/d, theta) plane (at ``mu``); (c) the regimes in the (mu, theta) plane
    for W = ``width_c`` d."""
    df = _done(df)
    panels = [p for p in "abc" if p in panels]
    fig, axes = figure(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    axes = dict(zip(panels, axes[0]))
    at_mu = df[_near(df["mu"], mu)] if not df.empty else df
    if "a" in axes:
        ax = axes["a"]
        if at_mu.empty:
            _no_data(ax)
        for w, g in at_mu.groupby("W_d"):
            s = _stats(g, "theta", "r_m")
            ax.errorbar(s["theta"], s["mean"], yerr=s["std"], marker="o", ms=4, capsize=2, label=f"W = {w:g} d")
        ax.axhline(0.8, color="0.5", ls="--", lw=1)
        ax.set(xlabel=r"$\theta$ [deg]", ylabel=r"$r_m$", ylim=(-0.05, 1.05),
               title=rf"(a) migration ratio, $\mu$ = {mu:g}")
        if not at_mu.empty:
            ax.legend(loc="center right")
    if "b" in axes:
        ax = axes["b"]
        _regime_plane(ax, phase_table(at_mu, by=("W_d", "theta")) if not at_mu.empty else None, "W_d", "theta")
        ax.set(xlabel=r"$W/d$", ylabel=r"$\theta$ [deg]", title=rf"(b) phase diagram, $\mu$ = {mu:g}")
    if "c" in axes:
        ax = axes["c"]
        at_w = df[_near(df["W_d"], width_c)] if not df.empty else df
        _regime_plane(ax, phase_table(at_w, by=("mu", "theta")) if not at_w.empty else None, "mu", "theta")
        ax.set(xlabel=r"$\mu$", ylabel=r"$\theta$ [deg]", title=f"(c) phase diagram, W = {width_c:g} d")
    fig.tight_layout()
    return save(fig, out, pdf=pdf)


def _regime_plane(ax, table, x: str, y: str) -> None:
    """The paper's markers at each point; a point whose seeds split shows each regime reached, the
    marker's size growing with its fraction of seeds."""
    if table is None or table.empty:
        _no_data(ax)
        return
    for regime, (marker, color, label) in REGIME_MARKERS.items():
        frac = table[f"frac_{regime}"]
        sel = frac > 0
        if sel.any():
            ax.scatter(table.loc[sel, x], table.loc[sel, y], s=10 + 50 * frac[sel], marker=marker, color=color,
                       label=label, linewidths=1.2, facecolors=color if marker != "o" else "none")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=3, fontsize=8, handletextpad=0.2,
              columnspacing=0.8)
    xs = np.sort(table[x].unique())
    span = xs[-1] - xs[0] if len(xs) > 1 else max(abs(xs[0]), 1.0)
    ax.set_xlim(xs[0] - 0.15 * span, xs[-1] + 0.15 * span)
    if x == "W_d":
        ax.set_xticks(xs)


# ---------------------------------------------------------------------- Figure 6
def figure6(df, out: str | Path, pdf: bool = False, z0: float = Z0_PAPER) -> list[Path]:
    """z_c (a) and n_c (b) against N0 for each theta: mean +- std over seeds, with the model's line
    (z_c = 4.27) and band (3.98-4.51)."""
    df = _done(df)
    fig, (ax_z, ax_n) = figure(1, 2, figsize=(8.6, 3.6))
    have = df[df["regime"] == "triggered"] if not df.empty else df  # the avalanches the model describes
    if have.empty:
        _no_data(ax_z)
        _no_data(ax_n)
    for theta, g in have.groupby("theta"):
        for ax, col in ((ax_z, "z_c"), (ax_n, "n_c")):
            s = _stats(g[g[col].notna()], "N0", col)
            ax.errorbar(s["N0"], s["mean"], yerr=s["std"], marker="o", ms=4, capsize=2, ls="none",
                        label=rf"$\theta$ = {theta:g}°")
    n0_max = max(2400.0, float(have["N0"].max()) if not have.empty else 0.0)
    n0 = np.linspace(60.0, n0_max, 300)
    ax_z.axhline(ZC_PAPER, color="k", ls="--", lw=1, label=r"model $\bar z_c$ = 4.27")
    ax_z.axhspan(*ZC_BAND, color="0.85", zorder=0)
    ax_n.plot(n0, n_c_model(n0, z0), "k--", lw=1, label="model")
    ax_n.fill_between(n0, n_c_model(n0, z0, ZC_BAND[1]), n_c_model(n0, z0, ZC_BAND[0]), color="0.85", zorder=0)
    ax_z.set(xlabel=r"$N_0$", ylabel=r"$\bar z_c$", title=r"(a) critical coordination")
    ax_n.set(xlabel=r"$N_0$", ylabel=r"$n_c$", title=r"(b) critical extractions")
    for ax in (ax_z, ax_n):
        ax.set_xlim(0, 1.04 * n0_max)
        ax.legend(loc="best", fontsize=8)
    _note_none(ax_n, df, regimes=("none", "instant"))
    fig.tight_layout()
    return save(fig, out, pdf=pdf)


def _note_none(ax, df, regimes=("none",)) -> None:
    if df.empty:
        return
    names = {"none": "without avalanche", "instant": "with instant avalanche"}
    parts = [f"{int((df['regime'] == r).sum())} {names[r]}" for r in regimes if (df["regime"] == r).any()]
    if parts:
        ax.text(0.02, 0.98, "left out: " + ", ".join(parts), transform=ax.transAxes, va="top", fontsize=8,
                color="0.4")


# ---------------------------------------------------------------------- Figures 7-9
VS = {
    "mu": (r"$\mu$", "friction", False),
    "fence_height": (r"$h/d$", "fence height", False),
    "kn_Pd": (r"$k_n/(P d)$", "stiffness", True),
}


def figure_vs(df, x: str, out: str | Path, pdf: bool = False, z0: float = Z0_PAPER, number: int | None = None) -> list[Path]:
    """z_c (a) and n_c (b) against ``x`` (``mu``, ``fence_height`` or ``kn_Pd``), mean +- std over
    seeds, with the model's z_c and n_c (for the N0 of the runs) as dashed lines and bands."""
    df = _done(df)
    xlabel, what, logx = VS[x]
    fig, (ax_z, ax_n) = figure(1, 2, figsize=(8.6, 3.6))
    have = df[df["n_c"].notna()] if not df.empty else df
    if have.empty:
        _no_data(ax_z)
        _no_data(ax_n)
    keyed = have.assign(_x=have[x].round(6)) if not have.empty else have
    for (n0, theta), g in (keyed.groupby(["N0", "theta"]) if not keyed.empty else []):
        label = rf"$N_0$ = {n0}, $\theta$ = {theta:g}°"
        for ax, col in ((ax_z, "z_c"), (ax_n, "n_c")):
            s = _stats(g[g[col].notna()], "_x", col)
            ax.errorbar(s["_x"], s["mean"], yerr=s["std"], marker="o", ms=4, capsize=2, label=label)
    ax_z.axhline(ZC_PAPER, color="k", ls="--", lw=1, label=r"model $\bar z_c$")
    ax_z.axhspan(*ZC_BAND, color="0.85", zorder=0)
    n0s = sorted(have["N0"].unique()) if not have.empty else []
    if len(n0s) == 1:
        n0 = n0s[0]
        ax_n.axhline(float(n_c_model(n0, z0)), color="k", ls="--", lw=1, label=rf"model, $N_0$ = {n0}")
        ax_n.axhspan(float(n_c_model(n0, z0, ZC_BAND[1])), float(n_c_model(n0, z0, ZC_BAND[0])), color="0.85", zorder=0)
    prefix = f"Fig. {number}: " if number else ""
    ax_z.set(xlabel=xlabel, ylabel=r"$\bar z_c$", title=f"{prefix}(a) " + r"$\bar z_c$ vs " + what)
    ax_n.set(xlabel=xlabel, ylabel=r"$n_c$", title=f"(b) $n_c$ vs {what}")
    for ax in (ax_z, ax_n):
        if logx:
            ax.set_xscale("log")
        ax.legend(loc="best", fontsize=8)
    _note_none(ax_n, df)
    fig.tight_layout()
    return save(fig, out, pdf=pdf)


def figure7(df, out, pdf=False):
    return figure_vs(df, "mu", out, pdf=pdf, number=7)


def figure8(df, out, pdf=False):
    return figure_vs(df, "fence_height", out, pdf=pdf, number=8)


def figure9(df, out, pdf=False):
    return figure_vs(df, "kn_Pd", out, pdf=pdf, number=9)


FIGURES = {"fig2": figure2, "fig6": figure6, "fig7": figure7, "fig8": figure8, "fig9": figure9}
