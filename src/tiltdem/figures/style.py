"""Shared look of tiltdem's figures and how they are saved (PNG, and PDF on request).

Figures are ``matplotlib.figure.Figure`` objects drawn on their own Agg canvas, never through
pyplot's figure manager: no backend is chosen at import or at use, so importing tiltdem keeps a
notebook's inline plots, and a figure needs no screen. In a notebook, ``display(fig)`` shows one.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

RC = {
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "font.size": 10,
    "axes.labelsize": 11,
    "axes.titlesize": 11,
    "legend.fontsize": 9,
    "legend.frameon": False,
    "axes.spines.top": True,
    "axes.spines.right": True,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "lines.linewidth": 1.4,
}

# regime markers of the paper's Fig. 2: no avalanche (crosses), instant (triangles), triggered (circles);
# and tiltdem's "undecided" (diamonds): a run stopped (by max_extractions, or interrupted) before any
# avalanche with spheres still to extract, whose regime is not known (regime null in its summary)
REGIME_MARKERS = {"none": ("x", "tab:gray", "no avalanche"), "instant": ("^", "tab:red", "instant avalanche"),
                  "triggered": ("o", "tab:blue", "triggered avalanche"),
                  "undecided": ("d", "tab:orange", "undecided (stopped first)")}
UNDECIDED = "undecided"


def regime_name(regime) -> str:
    """The regime as the figures name it: "none", "instant", "triggered", or "undecided" for a null
    regime (None, or NaN/None in a catalog frame)."""
    if regime is None or (isinstance(regime, float) and regime != regime):
        return UNDECIDED
    return str(regime)


SUBPLOT_KEYS = ("sharex", "sharey", "squeeze", "width_ratios", "height_ratios", "subplot_kw", "gridspec_kw")


def new_figure(**kwargs) -> Figure:
    """A Figure with tiltdem's style on its own Agg canvas (``kwargs``: Figure's, e.g. figsize, dpi)."""
    with matplotlib.rc_context(RC):
        fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def figure(nrows: int = 1, ncols: int = 1, **kwargs):
    """(figure, axes) as ``plt.subplots`` gives them, with tiltdem's style, without pyplot."""
    sub = {k: kwargs.pop(k) for k in SUBPLOT_KEYS if k in kwargs}
    with matplotlib.rc_context(RC):
        fig = new_figure(**kwargs)
        return fig, fig.subplots(nrows, ncols, **sub)


def save(fig, out: str | Path, pdf: bool = False) -> list[Path]:
    """Write ``out`` as PNG (suffix forced to .png), and a PDF beside it if ``pdf``; close the figure."""
    out = Path(out).with_suffix(".png")
    out.parent.mkdir(parents=True, exist_ok=True)
    written = [out]
    with matplotlib.rc_context(RC):
        fig.savefig(out, bbox_inches="tight")
        if pdf:
            fig.savefig(out.with_suffix(".pdf"), bbox_inches="tight")
            written.append(out.with_suffix(".pdf"))
    return written
