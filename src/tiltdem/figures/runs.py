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
from ..measure.regime import NOTABLE_MIGRATION
from ..model import z_mean_model
from . import draw
from .style import UNDECIDED, figure, regime_name, save

PAPER_FIG3_N = (0, 60, 120, 180, 190)
MIGRATION_NOTE = NOTABLE_MIGRATION  # r_m above which a run without avalanche names its largest migration
ENERGY_FLOOR = 1e-9  # the kinetic-energy axis starts at ENERGY_FLOOR m g d (below: the pile at rest, round-off)
STOPS = {"max_extractions": "stopped at max_extractions", "order_exhausted": "the extraction order ran out",
         "interrupted": "interrupted", "failed": "failed"}


class FigureError(ValueError):
    """A figure that cannot be drawn from the given run(s): says which and why."""


def deg(theta: float) -> str:
    return f"θ = {theta:g}°"


def regime_of(run: Run) -> str:
    """'triggered', 'instant', 'none' or 'undecided' (summary regime null: stopped before any
    avalanche with spheres left to extract, or incomplete)."""
    return regime_name(run.summary.get("regime"))


def largest_migration(run: Run) -> tuple[float, int | None]:
    """(r_m, the n at which it was reached): the summary's ``r_m`` and ``n_at_r_m``, or, in run folders
    written before ``n_at_r_m`` existed, the first maximum of the table's r = N_out/N_in."""
    s, tab = run.summary, run.table
    r_m, n_m = s.get("r_m"), s.get("n_at_r_m")
    if (r_m is None or n_m is None) and len(tab) and "r" in tab:
        k = int(np.argmax(tab["r"].to_numpy()))
        r_m = float(tab["r"].iloc[k]) if r_m is None else r_m
        n_m = int(tab["n"].iloc[k]) if n_m is None else n_m
    return float(r_m or 0.0), n_m


def outcome_text(run: Run) -> str:
    """How the run ended, in words: the avalanche, "no avalanche in N extractions", or "undecided"
    with what stopped it; without an avalanche, the largest migration when r_m > MIGRATION_NOTE."""
    regime = regime_of(run)
    n_last = int(run.table["n"].iloc[-1]) if len(run.table) else 0
    if regime == "triggered":
        return f"avalanche at n_c = {run.n_c}"
    if regime == "instant":
        return "instant avalanche (n_c = 0)"
    if regime == UNDECIDED:
        why = STOPS.get(run.summary.get("stopped_by"), "run incomplete")
        text = f"undecided: no avalanche yet, {why} after n = {n_last}"
    else:
        text = f"no avalanche in {n_last} extractions"
    r_m, n_m = largest_migration(run)
    if r_m > MIGRATION_NOTE:
        text += f"; largest migration r_m = {r_m:.2f} at n = {n_m}"
    return text


def _title_state(st: State) -> str:
    if st.kind == "frame":
        return f"n = {st.n}, t = {st.t:.1f} s (collapse)"
    return f"n = {st.n}"


def figure1(run: Run, out: str | Path, pdf: bool = False) -> list[Path]:
    """Figure 1 (b-e): global tilted view at n = 0, after the first and second extraction, and at
    the avalanche; spheres randomly coloured (fixed per sphere). The title says how the run ended."""
    import matplotlib

    from .style import RC, new_figure

    cfg = run.config
    d, fence = cfg.diameter, run.fence
    panels: list[tuple[str, State]] = [("(b) global view", run.snapshot(0))]
    for n, label in ((1, "(c) first extraction"), (2, "(d) second extraction")):
        if n in run.snapshot_numbers:
            panels.append((label, run.snapshot(n)))
    if run.n_c is not None and run.n_c > 0:
        st = run.state_at(run.n_c)
        panels.append((f"(e) avalanche after n = {run.n_c} extractions", st))
    with matplotlib.rc_context(RC):
        widths = [1.7] + [1.0] * (len(panels) - 1)
        fig = new_figure(figsize=(4.0 * sum(widths), 4.6))
        grid = fig.add_gridspec(1, len(panels), width_ratios=widths, wspace=0.3)
        for k, (label, st) in enumerate(panels):
            if k == 0:
                ax = fig.add_subplot(grid[0, 0], projection="3d")
                draw.tilted_view(ax, st.position, st.id, fence, d, cfg.theta)
                ax.set_title(f"{label}, {deg(cfg.theta)}", pad=0)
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
            ax.set_title(f"{label}\n{_title_state(st)}")
        fig.suptitle(f"Figure 1: N0 = {cfg.n0} spheres, {deg(cfg.theta)}, seed {cfg.seed}\n{outcome_text(run)}",
                     y=1.06)
    return save(fig, out, pdf)


def _in_box(run: Run, st: State) -> int:
    """Spheres of ``st`` whose centre is within the fence's footprint."""
    return int(run.fence.inside(st.position).sum()) if len(st.id) else 0


def default_fig3_numbers(run: Run) -> list[int]:
    """The paper's n = 0, 60, 120, 180, 190 where the run reached them; else five values from 0 to
    n_c (or to the last extraction), leaving out states with no sphere left in the box."""
    last = run.n_c if run.n_c is not None else int(run.table["n"].iloc[-1])
    if last >= max(PAPER_FIG3_N) and all(n in run.snapshot_numbers for n in PAPER_FIG3_N):
        return list(PAPER_FIG3_N)
    numbers = sorted({int(round(x)) for x in np.linspace(0, last, 5)})
    return [n for n in numbers if n == 0 or _in_box(run, run.state_at(n)) > 0]


def _states(run: Run, numbers: Sequence[int]) -> list[State]:
    out = []
    for n in numbers:
        try:
            out.append(run.state_at(int(n)))
        except KeyError as exc:
            raise FigureError(str(exc).strip("'\"")) from None
    return out


def scale_length(width_d: float) -> int:
    """A round length [d] for the scale bar: about a quarter of the box width W/d."""
    for length in (50, 20, 10, 5, 2, 1):
        if length <= width_d / 3:
            return length
    return 1


def _scale_and_downhill(ax, fence, d: float) -> None:
    """Under the panel ``ax`` (a top view): a scale bar of a round number of d, and an arrow pointing
    downhill (-y)."""
    length = scale_length((fence.x_max - fence.x_min) / d)
    x0, y_lo = ax.get_xlim()[0], ax.get_ylim()[0]
    y = y_lo - 1.2
    ax.plot([x0 + 0.5, x0 + 0.5 + length], [y, y], color="k", lw=2.5, clip_on=False, solid_capstyle="butt")
    ax.text(x0 + 0.5 + length / 2, y - 0.4, f"{length} d", ha="center", va="top", fontsize=8)
    xa = x0 + 0.5 + length + 2.5
    ax.annotate("", xy=(xa, y - 1.6), xytext=(xa, y + 0.6), annotation_clip=False,
                arrowprops=dict(arrowstyle="-|>", lw=1.2, color="k"))
    ax.text(xa + 0.5, y - 0.5, "downhill", ha="left", va="center", fontsize=8)


def field_maps(run: Run, states: Sequence[State], title: str, out: str | Path, pdf: bool = False,
               labels: Sequence[str] | None = None) -> list[Path]:
    """Two rows of maps: (a) z_i, (b) E_i [J] (log scale shared by the panels); a scale bar and the
    downhill direction under the first panel of row (b)."""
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
            if len(st.id) == 0:
                ax.text(0.5, 0.5, "no sphere left", transform=ax.transAxes, ha="center", va="center",
                        fontsize=8, color="0.4")
            if row == 0:
                ax.set_title(labels[col] if labels else _title_state(st), fontsize=9)
            if col == k - 1:
                cb = fig.colorbar(coll, ax=axes[row, :].tolist(), fraction=0.02, pad=0.01)
                cb.set_label("z_i" if row == 0 else "E_i [J]")
                if row == 0:
                    cb.set_ticks(range(7))
        axes[0, 0].set_ylabel("(a) z_i")
        axes[1, 0].set_ylabel("(b) E_i")
    _scale_and_downhill(axes[1, 0], fence, d)
    fig.suptitle(title)
    return save(fig, out, pdf)


def figure3(run: Run, out: str | Path, numbers: Sequence[int] | None = None, pdf: bool = False) -> list[Path]:
    """Figure 3: z_i and E_i at extraction numbers ``numbers`` (default ``default_fig3_numbers``)."""
    cfg = run.config
    numbers = list(numbers) if numbers else default_fig3_numbers(run)
    states = _states(run, numbers)
    title = (f"Figure 3: coordination number z_i and elastic energy E_i, N0 = {cfg.n0} (W = {8 * cfg.scale} d), "
             f"{deg(cfg.theta)}, seed {cfg.seed}\n{outcome_text(run)}")
    return field_maps(run, states, title, out, pdf)


def collapse_pick(ke: Sequence[float], count: int) -> list[int]:
    """Indices of at most ``count`` frames at equal steps, ending at the peak of the kinetic energy
    ``ke`` and reaching back towards the last quiet frame before it (ke below 1e-3 of the peak)."""
    ke = np.asarray(ke, dtype=float)
    peak = int(ke.argmax())
    quiet = np.flatnonzero(ke[: peak + 1] < 1e-3 * ke[peak])
    start = int(quiet[-1]) if quiet.size else 0
    stride = max(1, int(round((peak - start) / max(count - 1, 1))))
    return list(range(peak, start - 1, -stride))[:count][::-1]


def figure4(run: Run, out: str | Path, count: int = 6, pdf: bool = False) -> list[Path]:
    """Figure 4: ``count`` frames of the collapse at equal time steps, from about the last quiet frame
    after the critical extraction n_s (kinetic energy below 1e-3 of its peak) to the peak of the
    kinetic energy; each labelled with its time after the start t_s of extraction n_s."""
    if count < 1:
        raise FigureError(f"frames must be >= 1, got {count}")
    if run.n_c is None:
        raise FigureError(f"{run.folder}: no avalanche in this run ({outcome_text(run)}), nothing to show")
    frames = run.collapse_frames()
    if not frames:
        raise FigureError(f"{run.folder}: no collapse frames stored (run made with collapse_intervals = 0, or "
                          "by a tiltdem that did not store them)")
    ke = [float((f.velocity ** 2).sum()) for f in frames]
    states = [frames[k] for k in collapse_pick(ke, count)]
    t0 = run.t_onset or 0.0
    labels = [f"t − t_s = {st.t - t0:.2f} s" for st in states]
    step = f"; frames {states[1].t - states[0].t:.2f} s apart" if len(states) > 1 else ""
    cfg = run.config
    title = (f"Figure 4: the collapse after extraction n_s = {run.n_s} (started at t_s = {t0:.2f} s; n_c = {run.n_c})"
             f"{step}\nN0 = {cfg.n0}, {deg(cfg.theta)}, seed {cfg.seed}")
    return field_maps(run, states, title, out, pdf, labels)


def run_label(run: Run) -> str:
    """A run in a legend: W, N0, theta, seed and how it ended."""
    cfg = run.config
    regime = regime_of(run)
    end = {"triggered": f"n_c = {run.n_c}", "instant": "instant", "none": "no avalanche"}.get(regime, UNDECIDED)
    label = f"W = {8 * cfg.scale} d (N0 = {cfg.n0}), {deg(cfg.theta)}, seed {cfg.seed}: {end}"
    return label + (", adaptive" if cfg.adaptive_interval else "") + (", sleeping" if cfg.sleeping else "")


def figure5(runs: Sequence[Run], out: str | Path, pdf: bool = False) -> list[Path]:
    """Figure 5: (a) z_mean vs n for each run, with z_c starred, (b) vs n/N0; the model (eq. 5 from
    the run's z_0) dashed in the run's colour, one black curve for runs whose N0 and z_0 (to 0.01) agree."""
    from matplotlib.ticker import MaxNLocator

    if not runs:
        raise FigureError("give at least one run folder")
    fig, (ax_a, ax_b) = figure(1, 2, figsize=(10, 4.2), layout="constrained")
    z_low, z_high = [], []
    models: dict[tuple[int, float], list] = {}  # (N0, z0 to 0.01) -> [colour, n_max]
    starred = False
    for k, run in enumerate(sorted(runs, key=lambda r: (r.n0, r.config.theta, r.config.seed))):
        tab = run.table
        cfg = run.config
        n = tab["n"].to_numpy()
        z = tab["z_mean"].to_numpy()
        colour = f"C{k % 10}"
        label = run_label(run)
        ax_a.plot(n, z, "o-", ms=2.5, color=colour, label=label)
        ax_b.plot(n / cfg.n0, z, "o-", ms=2.5, color=colour)
        key = (cfg.n0, round(float(z[0]), 2))
        if key in models:  # shared by several runs: drawn once, in black
            models[key] = ["k", max(models[key][1], int(n.max()))]
        else:
            models[key] = [colour, int(n.max())]
        before = z[: run.n_s] if run.n_s else z  # up to the collapse onset
        z_low.append(np.nanmin(before))
        z_high.append(np.nanmax(z))
        if run.n_c is not None and run.n_s is not None and run.n_s >= 1:
            ax_a.plot([run.n_s - 1], [z[run.n_s - 1]], "*", color=colour, ms=10, mec="k", mew=0.5)
            starred = True
    for (n0, z0), (colour, n_max) in models.items():
        n_model = np.arange(0, n_max + 1)
        z_model = z_mean_model(z0, n0, n_model)
        ax_a.plot(n_model, z_model, "--", color=colour, lw=1.0, label=f"eq. 5, N0 = {n0}, z_0 = {z0:.2f}")
        ax_b.plot(n_model / n0, z_model, "--", color=colour, lw=1.0)
    ax_a.set_xlabel("extractions n")
    ax_a.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_b.set_xlabel("n / N0")
    ax_a.set_title("(a) dashed: model eq. 5" + ("; star: z_c" if starred else ""))
    ax_b.set_title("(b) against the fraction extracted; dashed: eq. 5")
    for ax in (ax_a, ax_b):
        ax.set_ylabel("mean coordination number z")
        ax.set_ylim(min(z_low) - 0.3, max(z_high) + 0.1)  # the collapse itself drops off the bottom
    handles, labels = ax_a.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8)
    fig.suptitle("Figure 5: mean coordination number during the extractions")
    return save(fig, out, pdf)


def energy_trace(run: Run, out: str | Path, pdf: bool = False) -> list[Path]:
    """The kinetic-energy trace [J]: (a) the whole run (log scale, extractions marked), (b) around the
    collapse, with the number of spheres left in the scene (only with an avalanche). The axis starts
    at ENERGY_FLOOR m g d: below it the pile is at rest and the trace is round-off."""
    tr = run.trace
    if tr.empty:
        raise FigureError(f"{run.folder}: no kinetic-energy trace stored")
    cfg = run.config
    near = run.trace_around_collapse(before=3.0)
    panels = 1 if near.empty else 2
    fig, axes = figure(1, panels, figsize=(5.5 * panels if panels == 2 else 8.5, 4.2), layout="constrained",
                       squeeze=False)
    ax_a = axes[0, 0]
    floor = ENERGY_FLOOR * cfg.mass * cfg.gravity * cfg.diameter
    top = max(float(tr["E_kinetic"].max()), floor) * 3
    ax_a.semilogy(tr["t"], np.maximum(tr["E_kinetic"], floor), lw=0.8)
    for t in run.table["t"].iloc[:-1]:
        ax_a.axvline(t, color="0.85", lw=0.5, zorder=0)
    ax_a.set_xlabel("t [s]")
    ax_a.set_ylabel("kinetic energy [J]")
    ax_a.set_ylim(floor / 2, top)
    ax_a.set_title("(a) the whole run; grey: the extractions" if panels == 2 else
                   f"the whole run; grey: the extractions\n{outcome_text(run)}")
    if panels == 2:
        ax_b = axes[0, 1]
        ax_b.semilogy(near["t"], np.maximum(near["E_kinetic"], floor), lw=1.0, label="kinetic energy")
        ax_b.set_ylim(floor / 2, top)
        ax_b.set_xlabel("t [s]")
        ax_b.set_ylabel("kinetic energy [J]")
        twin = ax_b.twinx()
        twin.plot(near["t"], near["N_active"], color="C1", lw=1.0, label="spheres in the scene")
        twin.set_ylabel("spheres in the scene", color="C1")
        ax_b.axvline(run.t_onset or 0.0, color="k", ls="--", lw=0.8)
        ax_b.set_title(f"(b) the collapse; dashed: extraction n_s = {run.n_s}")
    fig.suptitle(f"Kinetic energy, N0 = {cfg.n0}, {deg(cfg.theta)}, seed {cfg.seed} (axis floored at "
                 f"{ENERGY_FLOOR:g} m g d = {floor:.1e} J: below, the pile is at rest)")
    return save(fig, out, pdf)
