"""Commands on finished runs: the model, figures 1, 3, 4, 5, per-sphere fields, movies, ParaView export.

    tiltdem model --z0 5.22 --zc 4.27 --n0 846          # eq. 6 and eq. 7
    tiltdem model runs/*                                 # z0, z_c, n_c estimated from runs, per N0
    tiltdem fig1 RUN | fig3 RUN [--n 0 60 120] | fig4 RUN | fig5 RUN [RUN ...]   [--out F.png] [--pdf]
    tiltdem energy RUN                                   # kinetic-energy trace, whole run and collapse
    tiltdem fields RUN --n 0                             # per-sphere z_i, E_i, psi6, contact split (CSV)
    tiltdem movie RUN [--colour z|E|random] [--fps 10]
    tiltdem export RUN --vtk [--ascii] [--float64] [--frame world|plane] [--no-frames]

Figures and movies go to RUN/figures/ (fig5: the first RUN's) unless --out says otherwise. Bad input:
one line naming the problem, exit 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .errors import fail


def _open_runs(folders):
    from ..analysis.run import Run

    return [Run(f) for f in folders]


def _guarded(func):
    """Turn the readable errors of reading runs and drawing into a one-line message and exit 2."""
    def wrapper(args: argparse.Namespace) -> int:
        from ..analysis.run import RunFileError
        from ..figures.runs import FigureError

        try:
            return func(args)
        except (RunFileError, FigureError, ValueError) as exc:
            return fail(str(exc))
        except KeyError as exc:
            return fail(str(exc.args[0]) if exc.args else str(exc))
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
    return wrapper


def _out(args, run, default_name: str, suffix: str = ".png") -> Path:
    return Path(args.out) if args.out else Path(run.folder) / "figures" / (default_name + suffix)


def _print_written(paths) -> None:
    for p in paths:
        print(f"wrote {p}")


# ---------------------------------------------------------------------- model
@_guarded
def cmd_model(args: argparse.Namespace) -> int:
    from .. import model as M

    if args.runs:
        for fit in M.fit_runs_per_n0([r.summary for r in _open_runs(args.runs)]):
            print(fit.report())
        return 0
    missing = [name for name in ("z0", "zc", "n0") if getattr(args, name) is None]
    if missing:
        return fail(f"give run folders, or --z0, --zc and --n0 (missing: {', '.join('--' + m for m in missing)})")
    if args.n0 <= 2:
        return fail(f"n0 must be > 2, got {args.n0}")
    for name in ("z0", "zc"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 < v <= 12):
            return fail(f"{name} must be in (0, 12], got {v:g}")
    n_c = M.n_c_predicted(args.z0, args.zc, args.n0)
    print(f"n_c = {n_c:.1f}   (eq. 6: ln(zc/z0) / ln(1 - 2/N0), z0 = {args.z0:g}, zc = {args.zc:g}, N0 = {args.n0})")
    print(f"phi_c = {M.phi_c(n_c, args.n0):.3f}   (eq. 7: phi_HE (1 - n_c/N0), phi_HE = {M.PHI_HE:.4f})")
    exact = M.n_c_exact(args.z0, args.zc, args.n0)
    print(f"first n with eq. 5 <= zc: {exact if exact is not None else 'never'}   (no small-i approximation)")
    if args.zc_min is not None and args.zc_max is not None:
        _, lo, hi = M.n_c_band(args.z0, (args.zc, args.zc_min, args.zc_max), args.n0)
        print(f"n_c band = [{lo:.1f}, {hi:.1f}] for zc in [{args.zc_min:g}, {args.zc_max:g}]")
    return 0


# ---------------------------------------------------------------------- figures
def _single_run_figure(name: str, draw: str, options=lambda args: {}):
    """A handler drawing ``figures.runs.<draw>`` from one run folder into RUN/figures/<name>.png."""
    @_guarded
    def handler(args: argparse.Namespace) -> int:
        from ..figures import runs as figures

        run = _open_runs([args.run])[0]
        _print_written(getattr(figures, draw)(run, _out(args, run, name), pdf=args.pdf, **options(args)))
        return 0
    return handler


cmd_fig1 = _single_run_figure("fig1", "figure1")
cmd_fig3 = _single_run_figure("fig3", "figure3", lambda args: {"numbers": args.n})
cmd_fig4 = _single_run_figure("fig4", "figure4", lambda args: {"count": args.frames})


@_guarded
def cmd_fig5(args):
    from ..figures.runs import figure5

    runs = _open_runs(args.runs)
    out = _out(args, runs[0], "fig5")
    _print_written(figure5(runs, out, args.pdf))
    return 0


cmd_energy = _single_run_figure("energy", "energy_trace")


# ---------------------------------------------------------------------- fields, movie, export
@_guarded
def cmd_fields(args):
    from ..analysis.fields import sphere_fields

    run = _open_runs([args.run])[0]
    fields = sphere_fields(run, args.n)
    out = Path(args.out) if args.out else Path(run.folder) / f"fields_n{fields.n:05d}.csv"
    fields.table.to_csv(out, index=False)
    print(fields.report())
    print(f"wrote {out}")
    return 0


class _Bar:
    def __init__(self, desc: str):
        from tqdm import tqdm

        self.tqdm = tqdm
        self.desc = desc
        self.bar = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = self.tqdm(total=total, desc=self.desc, unit="frame", dynamic_ncols=True)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@_guarded
def cmd_movie(args):
    from ..figures.movie import write_movie

    run = _open_runs([args.run])[0]
    out = _out(args, run, f"movie_{args.colour}", ".mp4")
    bar = None if args.quiet else _Bar("rendering")
    try:
        path = write_movie(run, out, colour=args.colour, fps=args.fps, width_px=args.width, progress=bar)
    finally:
        if bar:
            bar.close()
    print(f"wrote {path}")
    return 0


@_guarded
def cmd_export(args):
    from ..storage.vtk import export_run

    if not args.vtk:
        return fail("say which format: --vtk (ParaView PVD + VTU) is the one there is")
    run = _open_runs([args.run])[0]
    out = Path(args.out) if args.out else Path(run.folder) / "paraview"
    bar = None if args.quiet else _Bar("exporting")
    try:
        done = export_run(run, out, frame=args.frame, include_frames=not args.no_frames, progress=bar,
                          binary=not args.ascii, float32=not args.float64)
    finally:
        if bar:
            bar.close()
    if done.note:
        print(f"note: {done.note}")
    print(f"wrote {done.pvd} (spheres: Glyph > Sphere, scale array 'radius', factor 2)")
    if done.contacts_pvd is not None:
        print(f"wrote {done.contacts_pvd} (contacts as lines: Extract Surface, then Tube)")
    kind = f"{'ASCII' if args.ascii else 'binary'}, {'double' if args.float64 else 'single'} precision"
    print(f"wrote {done.walls}; {done.states} states, {done.bytes / 1e6:.1f} MB ({kind})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this family's sub-commands to ``tiltdem``'s parser."""
    m = sub.add_parser("model", help="the statistical model: n_c (eq. 6), phi_c (eq. 7), or estimates from runs",
                       description="Predict n_c and phi_c from z0, zc, N0; or estimate z0, z_c, n_c from run folders.")
    m.add_argument("runs", nargs="*", help="run folders (estimates per N0: mean, std, min-max band)")
    m.add_argument("--z0", type=float, help="initial mean coordination number")
    m.add_argument("--zc", type=float, help="critical mean coordination number")
    m.add_argument("--n0", type=int, help="initial number of spheres N0")
    m.add_argument("--zc-min", dest="zc_min", type=float, help="low end of the zc band (with --zc-max)")
    m.add_argument("--zc-max", dest="zc_max", type=float, help="high end of the zc band")
    m.set_defaults(handler=cmd_model)

    def fig(name, helptext, func, description, multi=False):
        p = sub.add_parser(name, help=helptext, description=f"{helptext}. {description}")
        if multi:
            p.add_argument("runs", nargs="+", help="run folders written by `tiltdem run` (one or more)")
            where = "FIRST_RUN/figures"
        else:
            p.add_argument("run", help="run folder written by `tiltdem run`")
            where = "RUN/figures"
        p.add_argument("--out", help=f"output PNG (default {where}/{name}.png)")
        p.add_argument("--pdf", action="store_true", help="also write a PDF beside the PNG (default: PNG only)")
        p.set_defaults(handler=func)
        return p

    fig("fig1", "Figure 1: tilted view, first and second extraction, the avalanche (a 90-sphere run)", cmd_fig1,
        "Spheres randomly coloured (the same colour per sphere in every panel), the extracted sphere ringed; "
        "the title says how the run ended.")
    p3 = fig("fig3", "Figure 3: maps of z_i and E_i at chosen extraction numbers", cmd_fig3,
             "Top views coloured by the lateral contacts z_i and by the elastic energy E_i (log scale), with a "
             "length scale and the downhill direction.")
    p3.add_argument("--n", type=int, nargs="+", help="extraction numbers (default 0 60 120 180 190 where reached, "
                                                     "else five from 0 to n_c or the last, with spheres left)")
    p4 = fig("fig4", "Figure 4: consecutive frames of the collapse after the critical extraction", cmd_fig4,
             "Frames at equal time steps up to the peak of the kinetic energy, each with its time after the start "
             "of extraction n_s; needs a run with an avalanche.")
    p4.add_argument("--frames", type=int, default=6, help="number of frames (default 6)")
    fig("fig5", "Figure 5: z_mean vs n and vs n/N0 for several runs, with the model (eq. 5)", cmd_fig5,
        "One curve per run, its end (n_c, no avalanche, undecided) in the legend; the model dashed, one curve "
        "per N0 and z_0.", multi=True)
    fig("energy", "the kinetic-energy trace of a run, and around its collapse", cmd_energy,
        "Log scale floored at 1e-9 m g d (below it the pile is at rest); the collapse panel only with an "
        "avalanche.")

    f = sub.add_parser("fields", help="per-sphere z_i, E_i, psi6 and contact split at a snapshot, as CSV",
                       description="Per-sphere fields of one snapshot of a run, as CSV: z_i, E_i [J], psi6, and the "
                                   "lateral contacts split into in-row, inter-row and fence contacts.")
    f.add_argument("run", help="run folder written by `tiltdem run`")
    f.add_argument("--n", type=int, help="extraction number (default the last stored)")
    f.add_argument("--out", help="CSV path (default RUN/fields_nXXXXX.csv)")
    f.set_defaults(handler=cmd_fields)

    mv = sub.add_parser("movie", help="MP4 of the whole run (one frame per extraction, then the collapse)",
                        description="MP4 of the whole run: one frame per extraction (the state at the end of its "
                                    "interval), then the stored collapse frames, coloured by z_i, E_i or at random.")
    mv.add_argument("run", help="run folder written by `tiltdem run`")
    mv.add_argument("--colour", "--color", dest="colour", choices=("z", "E", "random"), default="z",
                    help="colour by z_i (default), E_i or a random colour per sphere")
    mv.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    mv.add_argument("--width", type=int, default=800, help="width in pixels (default 800)")
    mv.add_argument("--out", help="MP4 path (default RUN/figures/movie_COLOUR.mp4)")
    mv.add_argument("--quiet", action="store_true", help="no progress bar (default: a progress bar)")
    mv.set_defaults(handler=cmd_movie)

    ex = sub.add_parser("export", help="ParaView export: PVD collections of VTU files (spheres, contacts, walls)",
                        description="ParaView files of a run: RUN/paraview/run.pvd (the spheres of every snapshot "
                                    "and collapse frame), contacts.pvd (the contact network as lines) and walls.vtu "
                                    "(fence and floor); docs/analysis.md says how to open them.")
    ex.add_argument("run", help="run folder written by `tiltdem run`")
    ex.add_argument("--vtk", action="store_true", help="write VTK XML (PVD + VTU)")
    ex.add_argument("--ascii", action="store_true", help="ASCII data arrays (default: zlib-compressed binary, "
                                                         "3-4 times smaller)")
    ex.add_argument("--float64", action="store_true", help="floats in double precision (up to twice the size; "
                                                           "default single: 7 digits, as ParaView draws them)")
    ex.add_argument("--frame", choices=("world", "plane"), default="world",
                    help="world (z up, floor tilted; default) or plane frame coordinates")
    ex.add_argument("--no-frames", action="store_true", help="snapshots only, not the collapse frames")
    ex.add_argument("--out", help="folder (default RUN/paraview)")
    ex.add_argument("--quiet", action="store_true", help="no progress bar")
    ex.set_defaults(handler=cmd_export)
