"""The paper's figures that need many runs, drawn from one or more sweep catalogs.

* Figure 2: (a) r_m vs theta for each W; (b) phase diagram theta vs W/d; (c) theta vs mu at one W.
* Figure 6: z_c and n_c vs N0 for each theta, mean +- standard deviation over seeds, with the model.
* Figures 7-9: z_c and n_c vs mu, vs h/d and vs kn/(P d), with the model's value and band.

Every function takes a catalog frame (``Catalog(...).frame()`` or ``open_frames([...])``) of done runs
and writes a PNG (and a PDF if asked) with ``tiltdem.figures.style``. Means and standard deviations
are over the seeds of each point; runs without an avalanche (n_c -> N0, z_c undefined) are left out
of the z_c and n_c panels and counted in the panel's note; Figure 6 shows only the avalanches
triggered by extraction (the model's regime), Figures 7-9 the instant ones too (n_c = 0).

Undecided runs (regime NULL in the catalog: stopped by ``max_extractions`` before any avalanche with
spheres still to extract) have their own marker in Figure 2 (b, c), are left out of its r_m panel
(their r_m is only a lower bound) and are counted as "undecided" in the notes, never as "none".
Points of different groups (W, or N0 and theta) at the same x are set slightly apart so that none
hides another.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import default_values
from ..figures.style import REGIME_MARKERS, UNDECIDED, figure, regime_name, save
from ..model import PAPER_Z0, PAPER_ZC, PAPER_ZC_MAX, PAPER_ZC_MIN, n_c_predicted


def n_c_model(n0, z0: float = PAPER_Z0, zc: float = PAPER_ZC) -> np.ndarray:
    """eq. 6 (``model.n_c_predicted``) for each N0 of ``n0`` (whole numbers of spheres)."""
    return np.array([n_c_predicted(z0, zc, int(n)) for n in np.atleast_1d(n0)])


class FigureDataError(ValueError):
    """The catalog has no runs for the figure asked for: says which parameter to change."""


MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">")
DODGE = 0.012  # offset between groups at the same x, as a fraction of the x span (of its log if log x)


def _done(df):
    df = df[df["status"] == "done"] if "status" in df.columns else df
    if "regime" in df.columns:  # NULL/None/NaN: undecided
        df = df.assign(regime=[regime_name(r) for r in df["regime"]])
    return df


def _dodged(x, k: int, groups: int, span: float, log: bool = False):
    """x of group ``k`` of ``groups`` moved by DODGE of the span so that groups at one x sit side by side."""
    shift = (k - (groups - 1) / 2) * DODGE * span
    x = np.asarray(x, dtype=float)
    return x * 10.0 ** shift if log else x + shift


def _span(values, log: bool = False) -> float:
    v = np.asarray(values, dtype=float)
    v = np.log10(v[v > 0]) if log else v
    return float(np.ptp(v)) if v.size > 1 and np.ptp(v) > 0 else 1.0


def point_fractions(df, by: tuple[str, ...]):
    """One row per point of ``by``: ``runs`` and ``frac_<regime>`` for every regime (undecided
    included), from the done runs of ``df`` (``phases.phase_table``'s counting)."""
    from .phases import phase_table

    return phase_table(df, by=by)[list(by) + ["runs"] + [f"frac_{r}" for r in REGIME_MARKERS]]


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
def figure2_panels(df, mu: float | None = None, width_c: float = 24.0) -> str:
    """The panels of Figure 2 the catalog supports: a and b with done runs at ``mu`` (default: the
    run's default mu), c with two or more values of mu at W = ``width_c`` d."""
    mu = default_values()["mu"] if mu is None else mu
    df = _done(df)
    if df.empty:
        return ""
    at_mu = df[_near(df["mu"], mu)]
    at_w = df[_near(df["W_d"], width_c)]
    return ("ab" if not at_mu.empty else "") + ("c" if at_w["mu"].round(6).nunique() > 1 else "")


def figure2(df, out: str | Path, mu: float | None = None, width_c: float = 24.0, pdf: bool = False,
            panels: str | None = None) -> list[Path]:
    """Figure 2 of the paper from the runs in ``df``: (a) r_m vs theta for each W (at ``mu``, default
    the run's default mu); (b) the regimes in the (W/d, theta) plane (at ``mu``); (c) the regimes in
    the (mu, theta) plane for W = ``width_c`` d. ``panels`` None: those the data supports
    (``figure2_panels``)."""
    mu = default_values()["mu"] if mu is None else mu
    df = _done(df)
    if panels is None:
        panels = figure2_panels(df, mu, width_c)
        if not panels:
            raise FigureDataError(f"no done runs at mu = {mu:g} (--mu) and no mu variation at W = {width_c:g} d "
                                  "(--width) in the catalog: no panel of Figure 2 to draw")
    panels = [p for p in "abc" if p in panels]
    if not panels:
        raise FigureDataError("panels must name at least one of a, b, c")
    fig, axes = figure(1, len(panels), figsize=(4.2 * len(panels), 3.8), squeeze=False)
    axes = dict(zip(panels, axes[0]))
    at_mu = df[_near(df["mu"], mu)] if not df.empty else df
    if "a" in axes:
        ax = axes["a"]
        decided = at_mu[at_mu["regime"] != UNDECIDED] if not at_mu.empty else at_mu
        if decided.empty:
            _no_data(ax, f"no decided runs at μ = {mu:g}")
        widths = sorted(decided["W_d"].unique()) if not decided.empty else []
        span = _span(decided["theta"]) if not decided.empty else 1.0
        for k, w in enumerate(widths):
            s = _stats(decided[_near(decided["W_d"], w)], "theta", "r_m")
            ax.errorbar(_dodged(s["theta"], k, len(widths), span), s["mean"], yerr=s["std"],
                        marker=MARKERS[k % len(MARKERS)], ms=4, capsize=2, label=f"W = {w:g} d")
        ax.axhline(0.8, color="0.5", ls="--", lw=1)
        ax.set(xlabel=r"$\theta$ [deg]", ylabel=r"$r_m$", ylim=(-0.05, 1.05),
               title=rf"(a) migration ratio, $\mu$ = {mu:g}")
        _legend(ax, _left_out(at_mu, regimes=(UNDECIDED,)), loc="lower right")
    if "b" in axes:
        ax = axes["b"]
        _regime_plane(ax, point_fractions(at_mu, by=("W_d", "theta")) if not at_mu.empty else None, "W_d", "theta")
        ax.set(xlabel=r"$W/d$", ylabel=r"$\theta$ [deg]", title=rf"(b) phase diagram, $\mu$ = {mu:g}")
    if "c" in axes:
        ax = axes["c"]
        at_w = df[_near(df["W_d"], width_c)] if not df.empty else df
        _regime_plane(ax, point_fractions(at_w, by=("mu", "theta")) if not at_w.empty else None, "mu", "theta")
        ax.set(xlabel=r"$\mu$", ylabel=r"$\theta$ [deg]", title=f"(c) phase diagram, W = {width_c:g} d")
    fig.tight_layout()
    return save(fig, out, pdf=pdf)


def _regime_plane(ax, table, x: str, y: str) -> None:
    """The paper's markers at each point (diamonds for undecided runs); a point whose seeds split
    shows each regime reached, the marker's size growing with its fraction of seeds. Only the
    regimes present are in the legend."""
    if table is None or table.empty:
        _no_data(ax)
        return
    for regime, (marker, color, label) in REGIME_MARKERS.items():
        frac = table[f"frac_{regime}"]
        sel = frac > 0
        if sel.any():
            ax.scatter(table.loc[sel, x], table.loc[sel, y], s=10 + 50 * frac[sel], marker=marker, color=color,
                       label=label, linewidths=1.2, facecolors=color if marker not in ("o", "d") else "none")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, fontsize=8, handletextpad=0.2,
              columnspacing=0.8)
    xs = np.sort(table[x].unique())
    span = xs[-1] - xs[0] if len(xs) > 1 else max(abs(xs[0]), 1.0)
    ax.set_xlim(xs[0] - 0.15 * span, xs[-1] + 0.15 * span)
    if x == "W_d":
        ax.set_xticks(xs)


# ---------------------------------------------------------------------- Figure 6
def figure6(df, out: str | Path, pdf: bool = False, z0: float = PAPER_Z0) -> list[Path]:
    """z_c (a) and n_c (b) against N0 for each theta: mean +- std over seeds, with the model's line
    (the paper's z_0 and z_c) and band (its z_c min-max), ``model.PAPER_*``; and, open markers, eq. 6
    for each point's own mean z_0 with the paper's z_c (z_0 moves with theta and N0)."""
    df = _done(df)
    fig, (ax_z, ax_n) = figure(1, 2, figsize=(8.6, 3.6))
    have = df[df["regime"] == "triggered"] if not df.empty else df  # the avalanches the model describes
    if have.empty:
        _no_data(ax_z)
        _no_data(ax_n)
    thetas = sorted(have["theta"].unique()) if not have.empty else []
    span = max(_span(have["N0"]), 2400.0) if not have.empty else 1.0
    for k, theta in enumerate(thetas):
        g = have[_near(have["theta"], theta)]
        for ax, col in ((ax_z, "z_c"), (ax_n, "n_c")):
            s = _stats(g[g[col].notna()], "N0", col)
            bars = ax.errorbar(_dodged(s["N0"], k, len(thetas), span), s["mean"], yerr=s["std"],
                               marker=MARKERS[k % len(MARKERS)], ms=4, capsize=2, ls="none",
                               label=rf"$\theta$ = {theta:g}°")
        own = _stats(g[g["z0"].notna()], "N0", "z0")
        if not own.empty:
            predicted = [n_c_predicted(z, PAPER_ZC, int(n)) for n, z in zip(own["N0"], own["mean"])]
            ax_n.plot(_dodged(own["N0"], k, len(thetas), span), predicted, ls="none", marker=MARKERS[k % len(MARKERS)],
                      ms=6, mfc="none", color=bars[0].get_color())
    if thetas and have["z0"].notna().any():  # one legend entry for the open markers of every theta
        ax_n.plot([], [], ls="none", marker="o", ms=6, mfc="none", color="0.4",
                  label=r"eq. 6, the point's own $\bar z_0$")
    n0_max = max(2400.0, float(have["N0"].max()) if not have.empty else 0.0)
    n0 = np.unique(np.linspace(60.0, n0_max, 300).astype(int))
    ax_z.axhline(PAPER_ZC, color="k", ls="--", lw=1, label=rf"model $\bar z_c$ = {PAPER_ZC:g}")
    ax_z.axhspan(PAPER_ZC_MIN, PAPER_ZC_MAX, color="0.85", zorder=0)
    ax_n.plot(n0, n_c_model(n0, z0), "k--", lw=1, label="model")
    ax_n.fill_between(n0, n_c_model(n0, z0, PAPER_ZC_MAX), n_c_model(n0, z0, PAPER_ZC_MIN), color="0.85", zorder=0)
    ax_z.set(xlabel=r"$N_0$", ylabel=r"$\bar z_c$", title=r"(a) critical coordination")
    ax_n.set(xlabel=r"$N_0$", ylabel=r"$n_c$", title=r"(b) critical extractions")
    ax_z.set_xlim(0, 1.04 * n0_max)
    ax_n.set_xlim(0, 1.04 * n0_max)
    _legend(ax_z)
    _legend(ax_n, _left_out(df, regimes=("none", UNDECIDED, "instant")))
    fig.tight_layout()
    return save(fig, out, pdf=pdf)


def _left_out(df, regimes=("none", UNDECIDED)) -> str | None:
    """"left out: 3 no avalanche, 2 undecided": how many runs of each of ``regimes``; None if none."""
    if df.empty:
        return None
    names = {"none": "no avalanche", UNDECIDED: UNDECIDED, "instant": "instant"}
    parts = [f"{int((df['regime'] == r).sum())} {names[r]}" for r in regimes if (df["regime"] == r).any()]
    return "left out: " + ", ".join(parts) if parts else None


def _legend(ax, note: str | None = None, loc: str = "best") -> None:
    """The panel's legend, with ``note`` (runs left out) as its title; the note alone if nothing is labelled."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc=loc, fontsize=8, title=note, title_fontsize=8)
    elif note:
        ax.text(0.02, 0.98, note, transform=ax.transAxes, va="top", fontsize=8, color="0.4")


# ---------------------------------------------------------------------- Figures 7-9
VS = {
    "mu": (r"$\mu$", "friction", False),
    "fence_height": (r"$h/d$", "fence height", False),
    "kn_Pd": (r"$k_n/(P d)$", "stiffness", True),
}


def figure_vs(df, x: str, out: str | Path, pdf: bool = False, z0: float = PAPER_Z0, number: int | None = None) -> list[Path]:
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
    groups = list(keyed.groupby(["N0", "theta"])) if not keyed.empty else []
    span = _span(keyed["_x"], logx) if not keyed.empty else 1.0
    for k, ((n0, theta), g) in enumerate(groups):
        label = rf"$N_0$ = {n0}, $\theta$ = {theta:g}°"
        for ax, col in ((ax_z, "z_c"), (ax_n, "n_c")):
            s = _stats(g[g[col].notna()], "_x", col)
            ax.errorbar(_dodged(s["_x"], k, len(groups), span, logx), s["mean"], yerr=s["std"],
                        marker=MARKERS[k % len(MARKERS)], ms=4, capsize=2, label=label)
    ax_z.axhline(PAPER_ZC, color="k", ls="--", lw=1, label=r"model $\bar z_c$")
    ax_z.axhspan(PAPER_ZC_MIN, PAPER_ZC_MAX, color="0.85", zorder=0)
    n0s = sorted(have["N0"].unique()) if not have.empty else []
    if len(n0s) == 1:
        n0 = n0s[0]
        ax_n.axhline(n_c_predicted(z0, PAPER_ZC, int(n0)), color="k", ls="--", lw=1, label=rf"model, $N_0$ = {n0}")
        ax_n.axhspan(n_c_predicted(z0, PAPER_ZC_MAX, int(n0)), n_c_predicted(z0, PAPER_ZC_MIN, int(n0)), color="0.85",
                     zorder=0)
    prefix = f"Fig. {number}: " if number else ""
    ax_z.set(xlabel=xlabel, ylabel=r"$\bar z_c$", title=f"{prefix}(a) " + r"$\bar z_c$ vs " + what)
    ax_n.set(xlabel=xlabel, ylabel=r"$n_c$", title=f"(b) $n_c$ vs {what}")
    if logx:
        ax_z.set_xscale("log")
        ax_n.set_xscale("log")
    _legend(ax_z)
    _legend(ax_n, _left_out(df))
    fig.tight_layout()
    return save(fig, out, pdf=pdf)


def figure7(df, out, pdf=False):
    return figure_vs(df, "mu", out, pdf=pdf, number=7)


def figure8(df, out, pdf=False):
    return figure_vs(df, "fence_height", out, pdf=pdf, number=8)


def figure9(df, out, pdf=False):
    return figure_vs(df, "kn_Pd", out, pdf=pdf, number=9)


FIGURES = {"fig2": figure2, "fig6": figure6, "fig7": figure7, "fig8": figure8, "fig9": figure9}
