"""The paper's single-run figures (1, 3, 4, 5) from run folders written by ``tiltdem run``.

* Figure 1: a 90-sphere run in views: the tilted box (3-D), after extractions 1 and 2, at the avalanche.
* Figure 3: maps of z_i and E_i at chosen extraction numbers.
* Figure 4: consecutive frames of the collapse after the critical extraction n_s.
* Figure 5: z_mean vs n for several runs, and vs n/N0, with the model (eq. 5) dashed.

"At the avalanche" (n = n_c) shows the stored frame of largest kinetic energy during the collapse:
by the end of the avalanche's interval the spheres have left the box.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..analysis.run import Run, State
from ..model import z_mean_model
from . import draw
from .style import figure, save

PAPER_FIG3_N = (0, 60, 120, 180, 190)


class FigureError(ValueError):
    """A figure that cannot be drawn from the given run(s): says which and why."""


def _title_state(run: Run, st: State) -> str:
    if st.kind == "frame":
        return f"n = {st.n}, t = {st.t:.1f} s (collapse)"
    return f"n = {st.n}"


def figure1(run: Run, out: str | Path, pdf: bool = False) -> list[Path]:
    """Figure 1 (b-e): global tilted view at n = 0, after the first and second extraction, and at
    the avalanche; spheres randomly coloured (fixed per sphere)."""
    import matplotlib.pyplot as plt

    from .style import RC

    cfg = run.config
    d, fence = cfg.diameter, run.fence
    panels: list[tuple[str, State]] = [("(b) global view", run.snapshot(0))]
    for n, label in ((1, "(c) first extraction"), (2, "(d) second extraction")):
        if n in run.snapshot_numbers:
            panels.append((label, run.snapshot(n)))
    if run.n_c is not None and run.n_c > 0:
        st = run.state_at(run.n_c)
        panels.append((f"(e) avalanche after n = {run.n_c} extractions", st))
    with plt.rc_context(RC):
        widths = [1.7] + [1.0] * (len(panels) - 1)
        fig = plt.figure(figsize=(4.0 * sum(widths), 4.6))
        grid = fig.add_gridspec(1, len(panels), width_ratios=widths, wspace=0.25)
        for k, (label, st) in enumerate(panels):
            if k == 0:
                ax = fig.add_subplot(grid[0, 0], projection="3d")
                draw.tilted_view(ax, st.position, st.id, fence, d, cfg.theta)
                ax.set_title(f"{label}, theta = {cfg.theta:g} deg", pad=0)
                continue
            ax = fig.add_subplot(grid[0, k])
            draw.fence_top(ax, fence, d)
            draw.spheres_top(ax, st.position, d, colours=draw.random_colours(st.id))
            if k in (1, 2) and st.n >= 1:
                gone = int(run.table.loc[st.n, "extracted_id"])
                p0 = run.snapshot(st.n - 1)
                where = np.flatnonzero(p0.id == gone)
                if where.size:
                    x, y = p0.position[where[0], :2] / d
                    ax.plot([x], [y], marker="o", ms=9, mfc="none", mec="k", mew=1.5, ls="none")
                    ax.annotate("extracted", (x, y), xytext=(x + 1.5, y + 1.5), fontsize=8,
                                arrowprops=dict(arrowstyle="->", lw=0.8))
            draw.frame_axes(ax, fence, d)
            ax.set_xlabel("x / d (across the slope)")
            ax.set_ylabel("y / d (up the slope)")
            ax.set_title(f"{label}\n{_title_state(run, st)}")
        fig.suptitle(f"Figure 1: N0 = {cfg.n0} spheres, theta = {cfg.theta:g} deg, seed {cfg.seed}", y=1.04)
    return save(fig, out, pdf)


def default_fig3_numbers(run: Run) -> list[int]:
    """The paper's n = 0, 60, 120, 180, 190 where the run reached them; else five values from 0 to
    n_c (or to the last extraction)."""
    last = run.n_c if run.n_c is not None else int(run.table["n"].iloc[-1])
    if last >= max(PAPER_FIG3_N) and all(n in run.snapshot_numbers for n in PAPER_FIG3_N):
        return list(PAPER_FIG3_N)
    return sorted({int(round(x)) for x in np.linspace(0, last, 5)})


def _states(run: Run, numbers: Sequence[int]) -> list[State]:
    out = []
    for n in numbers:
        try:
            out.append(run.state_at(int(n)))
        except KeyError as exc:
            raise FigureError(str(exc).strip("'\"")) from None
    return out


def field_maps(run: Run, states: Sequence[State], title: str, out: str | Path, pdf: bool = False,
               labels: Sequence[str] | None = None) -> list[Path]:
    """Two rows of maps: (a) z_i, (b) E_i [J] (log scale shared by the panels)."""
    cfg = run.config
    d, fence = cfg.diameter, run.fence
    k = len(states)
    span_x = (fence.x_max - fence.x_min) / d + 3
    span_y = (fence.y_max - fence.y_min) / d + 3
    w = 2.6
    fig, axes = figure(2, k, figsize=(w * k + 1.4, 2 * w * span_y / span_x + 0.9), squeeze=False)
    e_norm = draw.energy_norm([s.E for s in states])
    for col, st in enumerate(states):
        for row, (values, cmap, norm) in enumerate(((st.z, draw.Z_CMAP, draw.Z_NORM),
                                                    (np.maximum(st.E, e_norm.vmin), "viridis", e_norm))):
            ax = axes[row, col]
            draw.fence_top(ax, fence, d)
            coll = draw.spheres_top(ax, st.position, d, values=values, cmap=cmap, norm=norm, edge=0.05)
            draw.frame_axes(ax, fence, d, margin=1.0)
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(labels[col] if labels else _title_state(run, st), fontsize=9)
            if col == k - 1:
                cb = fig.colorbar(coll, ax=axes[row, :].tolist(), fraction=0.02, pad=0.01)
                cb.set_label("z_i" if row == 0 else "E_i [J]")
                if row == 0:
                    cb.set_ticks(range(7))
        axes[0, 0].set_ylabel("(a) z_i")
        axes[1, 0].set_ylabel("(b) E_i")
    fig.suptitle(title)
    return save(fig, out, pdf)


def figure3(run: Run, out: str | Path, numbers: Sequence[int] | None = None, pdf: bool = False) -> list[Path]:
    """Figure 3: z_i and E_i at extraction numbers ``numbers`` (default ``default_fig3_numbers``)."""
    cfg = run.config
    numbers = list(numbers) if numbers else default_fig3_numbers(run)
    states = _states(run, numbers)
    title = (f"Figure 3: coordination number z_i and elastic energy E_i, N0 = {cfg.n0} (W = {8 * cfg.scale} d), "
             f"theta = {cfg.theta:g} deg, seed {cfg.seed}")
    return field_maps(run, states, title, out, pdf)


def figure4(run: Run, out: str | Path, count: int = 6, pdf: bool = False) -> list[Path]:
    """Figure 4: ``count`` frames of the collapse, evenly spread from the last quiet frame after the
    critical extraction n_s (kinetic energy below 1e-3 of its peak) to the peak of the kinetic energy."""
    if count < 1:
        raise FigureError(f"frames must be >= 1, got {count}")
    if run.n_c is None:
        raise FigureError(f"{run.folder}: no avalanche in this run (regime {run.summary.get('regime')}), nothing to show")
    frames = run.collapse_frames()
    if not frames:
        raise FigureError(f"{run.folder}: no collapse frames stored (run made with collapse_intervals = 0 or "
                          "by tiltdem < 0.2)")
    # from the last quiet frame (kinetic energy below 1e-3 of its peak) to the peak: the failure spreading
    ke = np.array([float((f.velocity ** 2).sum()) for f in frames])
    peak = int(ke.argmax())
    quiet = np.flatnonzero(ke[: peak + 1] < 1e-3 * ke[peak])
    start = int(quiet[-1]) if quiet.size else 0
    pick = np.unique(np.linspace(start, peak, min(count, peak - start + 1)).round().astype(int))
    states = [frames[k] for k in pick]
    t0 = run.t_onset or 0.0
    labels = [f"t - t(n_s) = {st.t - t0:.1f} s" for st in states]
    cfg = run.config
    title = (f"Figure 4: the collapse after extraction n_s = {run.n_s} (n_c = {run.n_c}), N0 = {cfg.n0}, "
             f"theta = {cfg.theta:g} deg, seed {cfg.seed}")
    return field_maps(run, states, title, out, pdf, labels)


def figure5(runs: Sequence[Run], out: str | Path, pdf: bool = False) -> list[Path]:
    """Figure 5: (a) z_mean vs n for each run, (b) vs n/N0; the model (eq. 5 from each run's z_0)
    dashed. The runs are labelled by W."""
    if not runs:
        raise FigureError("give at least one run folder")
    fig, (ax_a, ax_b) = figure(1, 2, figsize=(10, 4))
    z_low, z_high = [], []
    for k, run in enumerate(sorted(runs, key=lambda r: (r.n0, r.config.seed))):
        tab = run.table
        cfg = run.config
        n = tab["n"].to_numpy()
        z = tab["z_mean"].to_numpy()
        colour = f"C{k % 10}"
        label = f"W = {8 * cfg.scale} d (N0 = {cfg.n0}), theta = {cfg.theta:g}, seed {cfg.seed}"
        if cfg.adaptive_interval:
            label += ", adaptive"
        ax_a.plot(n, z, "o-", ms=2.5, color=colour, label=label)
        ax_b.plot(n / cfg.n0, z, "o-", ms=2.5, color=colour, label=label)
        n_model = np.arange(0, int(n.max()) + 1)
        z_model = z_mean_model(float(z[0]), cfg.n0, n_model)
        ax_a.plot(n_model, z_model, "--", color=colour, lw=1.0)
        ax_b.plot(n_model / cfg.n0, z_model, "--", color=colour, lw=1.0)
        before = z[: run.n_s] if run.n_s else z  # up to the collapse onset
        z_low.append(np.nanmin(before))
        z_high.append(np.nanmax(z))
        if run.n_c is not None and run.n_s is not None and run.n_s >= 1:
            ax_a.plot([run.n_s - 1], [z[run.n_s - 1]], "*", color=colour, ms=10, mec="k", mew=0.5)
    ax_a.set_xlabel("extractions n")
    ax_b.set_xlabel("n / N0")
    for ax, tag in ((ax_a, "(a)"), (ax_b, "(b)")):
        ax.set_ylabel("mean coordination number z")
        ax.set_title(f"{tag} dashed: model eq. 5; star: z_c")
        ax.set_ylim(min(z_low) - 0.3, max(z_high) + 0.1)  # the collapse itself drops off the bottom
    handles, labels = ax_a.get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=2, fontsize=8, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle("Figure 5: mean coordination number during the extractions")
    return save(fig, out, pdf)


def energy_trace(run: Run, out: str | Path, pdf: bool = False) -> list[Path]:
    """The kinetic-energy trace: (a) the whole run (log scale, extractions marked), (b) around the
    collapse, with the number of spheres left in the scene."""
    tr = run.trace
    if tr.empty:
        raise FigureError(f"{run.folder}: no kinetic-energy trace stored")
    cfg = run.config
    fig, (ax_a, ax_b) = figure(1, 2, figsize=(11, 4))
    floor = max(float(tr["E_kinetic"][tr["E_kinetic"] > 0].min()) if (tr["E_kinetic"] > 0).any() else 1e-30, 1e-30)
    ax_a.semilogy(tr["t"], np.maximum(tr["E_kinetic"], floor), lw=0.8)
    for t in run.table["t"].iloc[:-1]:
        ax_a.axvline(t, color="0.85", lw=0.5, zorder=0)
    ax_a.set_xlabel("t [s]")
    ax_a.set_ylabel("kinetic energy [J]")
    ax_a.set_title("(a) whole run; grey: extractions (the plateaus at 4e-4 J\nare the extracted sphere rising)")
    near = run.trace_around_collapse(before=3.0)
    if near.empty:
        ax_b.text(0.5, 0.5, "no avalanche in this run", ha="center", va="center", transform=ax_b.transAxes)
        ax_b.set_axis_off()
    else:
        ax_b.semilogy(near["t"], np.maximum(near["E_kinetic"], floor), lw=1.0, label="kinetic energy")
        ax_b.set_xlabel("t [s]")
        ax_b.set_ylabel("kinetic energy [J]")
        twin = ax_b.twinx()
        twin.plot(near["t"], near["N_active"], color="C1", lw=1.0, label="spheres in the scene")
        twin.set_ylabel("spheres in the scene", color="C1")
        t_s = run.t_onset or 0.0
        ax_b.axvline(t_s, color="k", ls="--", lw=0.8)
        ax_b.set_title(f"(b) the collapse; dashed: extraction n_s = {run.n_s}")
    fig.suptitle(f"Kinetic energy, N0 = {cfg.n0}, theta = {cfg.theta:g} deg, seed {cfg.seed}")
    return save(fig, out, pdf)
