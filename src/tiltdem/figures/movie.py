"""A movie of a whole run: one frame per extraction (the state at the end of its interval), then the
collapse frame by frame (every ``frame_interval``), coloured by z_i, E_i or a random colour per sphere.

Written as H.264 MP4 through imageio-ffmpeg (which ships its own ffmpeg). The figure is drawn once;
each frame only replaces the discs and the caption, so a 2370-sphere run of a few hundred
extractions renders in a few minutes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..analysis.run import Run, State
from . import draw

Colouring = Literal["z", "E", "random"]


def _even(pixels: float, block: int = 16) -> int:
    return max(block, int(round(pixels / block)) * block)


class MovieFigure:
    """The movie's figure, drawn once; ``show(state)`` replaces the discs and the caption and returns
    the frame as an (h, w, 3) uint8 array. ``fig`` is the matplotlib Figure (closed by ``close``)."""

    def __init__(self, run: Run, states: list[State], colour: Colouring = "z", dpi: int = 100, width_px: int = 800):
        import matplotlib

        from .style import RC, new_figure

        if colour not in ("z", "E", "random"):
            raise ValueError(f"colour must be 'z', 'E' or 'random', got {colour!r}")
        self.run, self.colour = run, colour
        cfg = run.config
        d, fence = cfg.diameter, run.fence
        span_x = (fence.x_max - fence.x_min) / d + 4
        span_y = (fence.y_max - fence.y_min) / d + 4
        self.size = (_even(width_px), _even(_even(width_px) * (span_y / span_x) * 0.86 + 90))
        w_px, h_px = self.size
        self.e_norm = draw.energy_norm([s.E for s in states[:: max(1, len(states) // 50)]])
        with matplotlib.rc_context(RC):
            self.fig = fig = new_figure(figsize=(w_px / dpi, h_px / dpi), dpi=dpi)
            self.ax = ax = fig.add_axes((0.02, 0.02, 0.80, 0.86))
            cax = fig.add_axes((0.85, 0.15, 0.03, 0.6))
            draw.fence_top(ax, fence, d)
            draw.frame_axes(ax, fence, d, margin=2.0)
            ax.set_xticks([])
            ax.set_yticks([])
            if colour == "z":
                sm = matplotlib.cm.ScalarMappable(norm=draw.Z_NORM, cmap=draw.Z_CMAP)
                cb = fig.colorbar(sm, cax=cax, ticks=range(7))
                cb.set_label("z_i (lateral contacts)")
            elif colour == "E":
                sm = matplotlib.cm.ScalarMappable(norm=self.e_norm, cmap="viridis")
                cb = fig.colorbar(sm, cax=cax)
                cb.set_label("E_i [J]")
            else:
                cax.set_axis_off()
            self.title = fig.text(0.02, 0.975, "", va="top", ha="left", fontsize=11, family="monospace")
            fig.text(0.02, 0.925, f"N0 = {cfg.n0}, θ = {cfg.theta:g}°, μ = {cfg.mu:g}, seed {cfg.seed}"
                     "   (downhill at the bottom)", fontsize=9, va="top")
        self.coll = None

    def show(self, st: State) -> np.ndarray:
        """Draw state ``st``; the frame's RGB pixels."""
        run, ax, d = self.run, self.ax, self.run.config.diameter
        if self.coll is not None:
            self.coll.remove()
        if self.colour == "z":
            self.coll = draw.spheres_top(ax, st.position, d, values=st.z, cmap=draw.Z_CMAP, norm=draw.Z_NORM, edge=0.1)
        elif self.colour == "E":
            self.coll = draw.spheres_top(ax, st.position, d, values=np.maximum(st.E, self.e_norm.vmin), cmap="viridis",
                                         norm=self.e_norm, edge=0.1)
        else:
            self.coll = draw.spheres_top(ax, st.position, d, colours=draw.random_colours(st.id), edge=0.1)
        table = run.table
        n_in = int(table.loc[st.n, "N_in"]) if st.n in table.index else len(st.id)
        in_box = int(run.fence.inside(st.position).sum())
        tag = "  collapse" if st.kind == "frame" and run.n_s is not None and st.n >= run.n_s else ""
        self.title.set_text(f"n = {st.n:4d}   N_in = {n_in:5d}   in box = {in_box:5d}   t = {st.t:7.1f} s{tag}")
        self.fig.canvas.draw()
        return np.ascontiguousarray(np.asarray(self.fig.canvas.buffer_rgba())[:, :, :3])

    def close(self) -> None:
        self.fig.clear()


def write_movie(run: Run, out: str | Path, colour: Colouring = "z", fps: float = 10.0, dpi: int = 100,
                width_px: int = 800, progress: Callable[[int, int], None] | None = None) -> Path:
    """Render the run to ``out`` (MP4). ``progress(done, total)`` is called after each frame."""
    import imageio_ffmpeg

    if colour not in ("z", "E", "random"):
        raise ValueError(f"colour must be 'z', 'E' or 'random', got {colour!r}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    states = run.states()
    if not states:
        raise ValueError(f"{run.folder}: no snapshots or frames stored: nothing to show")
    out = Path(out).with_suffix(".mp4")
    out.parent.mkdir(parents=True, exist_ok=True)
    movie = MovieFigure(run, states, colour, dpi, width_px)
    writer = imageio_ffmpeg.write_frames(str(out), movie.size, fps=fps, codec="libx264", quality=7,
                                         pix_fmt_out="yuv420p", macro_block_size=16)
    writer.send(None)
    try:
        for k, st in enumerate(states):
            writer.send(movie.show(st).tobytes())
            if progress is not None:
                progress(k + 1, len(states))
    finally:
        writer.close()
        movie.close()
    return out
