"""Commands on sweeps: run one, query its catalog, classify phases, draw Figures 2, 6, 7, 8, 9.

    tiltdem sweep sweeps/fig2b.toml [--workers 2] [--scheduler tcp://host:8786] [--out FOLDER]
    tiltdem sweep sweeps/fig6.toml --backend gpu [--replicas 256]   # ensembles on an NVIDIA GPU
    tiltdem sweep sweeps/fig2c.toml --stages-only        # every point's stages: which are instant
    tiltdem catalog runs/fig2b [--status done] [--csv FILE]
    tiltdem calibrate [--scales 1 2 3 4 5]               # this machine's rates, for --dry-run estimates
    tiltdem phases runs/fig2b [--csv FILE]
    tiltdem fig2 runs/fig2b runs/fig2c [--out F.png] [--pdf]   # -> runs/fig2b/figures/fig2.png
    tiltdem fig6 runs/fig6 ...   (fig7, fig8, fig9 alike)

A catalog figure goes to the first sweep folder's figures/ folder unless --out says otherwise.

Exit status: 0 ok, 1 when some runs failed, 2 bad input (one line naming the parameter), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError
from ..sweeps.spec import BACKENDS
from ..sweeps.sweep import ORDERS
from .errors import fail


def _positive_int(name: str):
    def convert(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v
    return convert


def register(sub: argparse._SubParsersAction) -> None:
    """Add the sweep commands to ``tiltdem``'s parser."""
    s = sub.add_parser("sweep", help="run (or resume) a sweep of many runs on Dask",
                       description="Run every run of a sweep file on Dask; finished runs are skipped, "
                                   "interrupted ones resumed, failures recorded and retried once.")
    s.add_argument("sweep", help="sweep TOML file ([sweep], [base], [grid], [[points]]; docs/sweeps.md)")
    s.add_argument("--out", default=None, help="sweep folder (default: [sweep] out, or runs/<name>)")
    s.add_argument("--workers", type=_positive_int("workers"), default=None,
                   help="local worker processes (default: one per core)")
    s.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    s.add_argument("--retry-failed", action="store_true", help="run the runs recorded as failed again")
    s.add_argument("--order", choices=ORDERS, default="cheap",
                   help="cheap: smallest estimated cost first (default; most results soonest), "
                        "long: largest first (shortest total on many workers), file: the file's order")
    s.add_argument("--backend", choices=BACKENDS, default="cpu",
                   help="cpu: Dask workers (default); gpu: ensembles of runs of one N0 stepped together on an "
                        "NVIDIA GPU (pip install \".[gpu]\"; the adaptive interval without sleeping spheres)")
    s.add_argument("--replicas", type=_positive_int("replicas"), default=None,
                   help="gpu: runs stepped together (default 256)")
    s.add_argument("--reuse", action="append", default=None, metavar="FOLDER",
                   help="copy the runs (and initial states) that this sweep folder has done under this engine "
                        "instead of running them; repeatable (default: every other sweep folder beside --out)")
    s.add_argument("--no-reuse", action="store_true", help="run every run here, copying none from other sweep folders")
    s.add_argument("--dry-run", action="store_true", help="validate and list the runs; run nothing")
    s.add_argument("--stages-only", action="store_true",
                   help="compute and store every point's initial state (settle, shake, rest; --workers "
                        "processes), list which points avalanche instantly, and run nothing else: the "
                        "sweep's runs then start from them")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(handler=cmd_sweep)

    c = sub.add_parser("catalog", help="show a sweep's catalog", description="Counts and table of a sweep's runs.")
    c.add_argument("folders", nargs="+", help="sweep folders (or catalog.sqlite files)")
    c.add_argument("--status", choices=("pending", "running", "done", "failed"), default=None,
                   help="list only the runs with this status (default all)")
    c.add_argument("--csv", default=None, help="write the table as CSV here")
    c.set_defaults(handler=cmd_catalog)

    k = sub.add_parser("calibrate", help="measure this build's speed on this machine, for sweep estimates",
                       description="Time a short protocol at each scale on one core and store the rates in the "
                                   "user cache (sweeps.estimate.calibration_path()); `tiltdem sweep --dry-run` and "
                                   "the sweep's ETA use them. Under a minute; run it on an idle machine.")
    k.add_argument("--scales", type=int, nargs="+", default=[1, 2, 3, 4, 5],
                   help="scales to time (default 1 2 3 4 5; between them the rate is interpolated in log N0, "
                        "outside them held at the nearest)")
    k.set_defaults(handler=cmd_calibrate)

    p = sub.add_parser("phases", help="regime of each (theta, W/d, mu) point of sweeps",
                       description="Phase classification: (theta, W/d, mu) -> regime and fraction of seeds per regime.")
    p.add_argument("folders", nargs="+", help="sweep folders (or catalog.sqlite files)")
    p.add_argument("--by", default="theta,W_d,mu", help="columns that define a point (default theta,W_d,mu)")
    p.add_argument("--csv", default=None, help="write the table as CSV here")
    p.add_argument("--protocol", default=None, help=PROTOCOL_HELP)
    p.set_defaults(handler=cmd_phases)

    helps = {"fig2": "Figure 2: r_m vs theta, phase diagrams theta-W/d and theta-mu",
             "fig6": "Figure 6: z_c and n_c vs N0 for several theta, with the model",
             "fig7": "Figure 7: z_c and n_c vs mu",
             "fig8": "Figure 8: z_c and n_c vs fence height h/d",
             "fig9": "Figure 9: z_c and n_c vs stiffness kn/(P d)"}
    for name, help_ in helps.items():
        f = sub.add_parser(name, help=help_ + " (from sweep catalogs)",
                           description=f"{help_}, from the done runs of one or more sweep catalogs (docs/sweeps.md). "
                                       f"Written to FOLDER/figures/{name}.png of the first folder unless --out.")
        f.add_argument("folders", nargs="+", help="sweep folders (or their catalog.sqlite files); the runs of all are drawn")
        f.add_argument("--out", default=None,
                       help=f"PNG to write (default FOLDER/figures/{name}.png, FOLDER the first sweep folder)")
        f.add_argument("--pdf", action="store_true", help="also write a PDF beside the PNG (default: PNG only)")
        f.add_argument("--protocol", default=None, help=PROTOCOL_HELP)
        if name == "fig2":
            f.add_argument("--panels", default=None,
                           help="which panels, e.g. 'b' or 'ab' (default: those the catalog has runs for: a and b "
                                "with runs at --mu, c with two or more mu at W = --width d)")
            f.add_argument("--mu", type=float, default=0.7, help="mu of panels a and b (default 0.7)")
            f.add_argument("--width", type=float, default=24.0, help="W/d of panel c (default 24)")
        f.set_defaults(handler=cmd_figure, figure=name)


PROTOCOL_HELP = ("only the runs of this protocol (the catalog's `protocol` column: fixed, adaptive, adaptive+sleeping, "
                 "...); default: every run, with a warning when the done runs mix protocols")


def one_protocol(df, wanted: str | None):
    """The runs of protocol ``wanted`` (``catalog.protocol_names``), or all of them when None, with a
    warning on stderr if the done ones mix protocols (e.g. a sweep folder resumed after the sweep
    defaults changed, whose points would pool both)."""
    from ..sweeps.catalog import protocol_names

    names = protocol_names(df) if not df.empty else None
    if names is None:
        if wanted is not None:
            raise ConfigError("protocol", "these catalogs record no protocol (no adaptive_interval column)")
        return df
    if wanted is not None:
        if not (names == wanted).any():
            known = ", ".join(sorted(set(names))) or "none"
            raise ConfigError("protocol", f"no run has protocol {wanted!r} (these catalogs have: {known})")
        return df[names == wanted]
    counts = names[df["status"] == "done"].value_counts()
    if len(counts) > 1:
        mix = ", ".join(f"{k}: {v} runs" for k, v in sorted(counts.items()))
        print(f"warning: the done runs mix protocols ({mix}); each point pools them. --protocol NAME keeps one",
              file=sys.stderr)
    return df


def figure_out(folders, name: str) -> Path:
    """Where a catalog figure goes by default: ``figures/<name>.png`` in the first sweep folder."""
    from ..sweeps.catalog import catalog_path

    return catalog_path(folders[0]).parent / "figures" / f"{name}.png"


def _frames(folders):
    from ..sweeps.catalog import open_frames

    try:
        return open_frames(folders, status=None)
    except FileNotFoundError as exc:
        raise ConfigError("folders", str(exc)) from None


def _resumed(sweep) -> tuple[set[str], set[str], dict]:
    """What the sweep's folder already holds, if it exists: the done runs' keys, the stored initial
    states' keys, and the outcomes by point (``sweeps.estimate.known_outcomes``) its done runs and its
    stored stages (instant avalanches, ``sweeps.stages.stored_outcomes``) tell."""
    from ..sweeps.catalog import Catalog, catalog_path
    from ..sweeps.estimate import catalog_outcomes
    from ..sweeps.runner import INITIAL_STATES
    from ..sweeps.stages import stored_keys, stored_outcomes

    states = Path(sweep.out) / INITIAL_STATES
    stored = stored_keys(states)
    done, outcomes = set(), {}
    if catalog_path(sweep.out).exists():
        with Catalog(sweep.out, create=False) as catalog:
            done, outcomes = set(catalog.hashes(status="done")), catalog_outcomes(catalog)
    return done, stored, {**outcomes, **stored_outcomes(sweep.runs, states)}


def _stages_only(sweep, workers: int | None, sources: list[Path]) -> int:
    """``tiltdem sweep FILE --stages-only``: every point's stages stored (those that the ``sources``
    have stored are copied), and a table of what they left."""
    from ..protocol.initial_states import initial_state_key
    from ..sweeps.reuse import copy_states
    from ..sweeps.runner import INITIAL_STATES
    from ..sweeps.stages import run_stages

    copied = copy_states({initial_state_key(c) for c in sweep.runs}, sources, Path(sweep.out) / INITIAL_STATES)
    if copied:
        print(f"reuse: {copied} initial state(s) copied from other sweep folders", file=sys.stderr)
    table, failed = run_stages(sweep, workers, log=lambda m: print(m, file=sys.stderr))
    varied = [k for k in sweep.varied if k != "seed"]
    print("  " + "  ".join(f"{k:>12}" for k in varied) + "      N0      z0  N_out(0)  instant")
    for row in table:
        d = row["config"].model_dump()
        z0 = f"{row['z0']:.3f}" if row["z0"] is not None else "-"
        instant = {True: "yes", False: "no", None: "?"}[row["instant"]]
        print("  " + "  ".join(f"{d[k]!s:>12}" for k in varied)
              + f"  {row['N0']:>6}  {z0:>6}  {row['N_out0'] if row['N_out0'] is not None else '-':>8}  {instant:>7}")
    n_instant = sum(1 for r in table if r["instant"])
    print(f"{len(table)} point(s) with stored stages in {sweep.out}, {n_instant} of them instant avalanches "
          "(every seed's: their runs only read the stored state)")
    return 1 if failed else 0


def _stages_dry_run(sweep, sources: list[Path]) -> int:
    """``tiltdem sweep FILE --stages-only --dry-run``: the points whose stages would be computed (or
    copied from the ``sources``), and their estimated cost; nothing is computed or written."""
    from ..protocol.initial_states import initial_state_key
    from ..sweeps.estimate import human, load_calibration, stage_seconds
    from ..sweeps.reuse import stored_in
    from ..sweeps.runner import INITIAL_STATES
    from ..sweeps.stages import stored_keys

    cal = load_calibration()
    states = Path(sweep.out) / INITIAL_STATES
    points: dict[str, object] = {}
    for cfg in sweep.runs:
        points.setdefault(initial_state_key(cfg), cfg)
    stored = stored_keys(states) & set(points)
    copied = (stored_in(sources) & set(points)) - stored
    left = [c for k, c in points.items() if k not in stored and k not in copied]
    print(f"sweep {sweep.name}: {len(points)} point(s) ({len(sweep)} runs) -> {states}; {len(stored)} stored, "
          + (f"{len(copied)} to copy from other sweep folders, " if copied else "")
          + f"{len(left)} to compute, estimated {human(sum(stage_seconds(c, cal) for c in left))} on one core")
    print(f"  ({cal.describe()})")
    varied = [k for k in sweep.varied if k != "seed"]
    for key, cfg in points.items():
        d = cfg.model_dump()
        cost = "stored" if key in stored else "copied" if key in copied else f"~{human(stage_seconds(cfg, cal))}"
        print(f"  {key}  " + ", ".join(f"{k}={d[k]}" for k in varied) + f"  (N0 = {cfg.n0}, {cost})")
    return 0


def _dry_run(sweep, backend: str, sources: list[Path]) -> int:
    """``tiltdem sweep FILE --dry-run``: every run listed with its estimated cost (done here, copied
    from another sweep folder, or to run), and the total; nothing is computed or written."""
    from ..protocol.initial_states import initial_state_key
    from ..sweeps.estimate import human, known_outcomes, load_calibration, run_seconds, stage_seconds, sweep_seconds
    from ..sweeps.keys import run_key
    from ..sweeps.reuse import find_runs, stored_in
    from ..sweeps.runner import INITIAL_STATES
    from ..sweeps.stages import stored_outcomes

    cal = load_calibration()
    done, stored, outcomes = _resumed(sweep)
    configs = {run_key(c): c for c in sweep.runs}
    reusable = find_runs(set(configs) - done, sources, backend)
    stored = stored | stored_in(sources)  # the sources' states would be copied, and tell their instant points
    for source in sources:
        outcomes = {**stored_outcomes(sweep.runs, source / INITIAL_STATES), **outcomes}
    copied = known_outcomes([(configs[h], s.get("regime"), s.get("n_extractions"), s.get("sim_time"))
                             for h, (_, _, s) in reusable.items()])
    for point, found in copied.items():  # what the copied runs did costs the other seeds of their points
        outcomes = {**outcomes, point: [*outcomes.get(point, []), *found]}
    left = [c for c in sweep.runs if run_key(c) not in done and run_key(c) not in reusable]
    cost = human(sweep_seconds(left, cal, stored, outcomes))
    copies = (f"{len(reusable)} done in other sweep folders (copied, not run: "
              f"{', '.join(sorted({str(src) for src, _, _ in reusable.values()}))}), ") if reusable else ""
    if not left:
        progress = f"all done in {sweep.out}" if not reusable else copies + "none left to run"
    elif len(left) < len(sweep):
        here = f"{len(done & set(configs))} done in {sweep.out}, " if done & set(configs) else ""
        progress = (f"{here}{copies}estimated {cost} on one core for the {len(left)} left (points with done "
                    "runs costed by what those did)")
    else:
        progress = f"estimated {cost} on one core"
    print(f"sweep {sweep.name}: {len(sweep)} runs -> {sweep.out}; varied: {', '.join(sweep.varied) or 'nothing'}; "
          + progress)
    print(f"  ({cal.describe()}{'; ' + '; '.join(cal.notes) if cal.notes else ''}; each run's time below "
          "counts its stages unless they are stored, the total counts them once per point)")
    if backend == "gpu":
        print("  (--backend gpu: the GPU has no measured rate yet, so these are one CPU core's times; "
              "benchmarks/bench_gpu.py measures it)")
    for h, cfg in configs.items():
        d = cfg.model_dump()
        if h in done:
            cost = "done"
        elif h in reusable:
            cost = f"done in {reusable[h][0]}: copied"
        else:
            stages = stage_seconds(cfg, cal) if initial_state_key(cfg) in stored else 0.0
            cost = f"~{human(run_seconds(cfg, cal, outcomes) - stages)}"
        print(f"  {h}  " + ", ".join(f"{k}={d[k]}" for k in sweep.varied) + f"  (N0 = {cfg.n0}, {cfg.protocol_label()}, "
              f"{cost})")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..sweeps.spec import load_sweep
    from ..sweeps.sweep import run_sweep

    try:
        sweep = load_sweep(args.sweep, out=args.out, backend=args.backend)
    except ConfigError as exc:
        return fail(str(exc))
    from ..sweeps.reuse import is_source, reuse_sources

    if args.no_reuse and args.reuse:
        return fail("--reuse and --no-reuse: give one of them")
    reuse = False if args.no_reuse else (args.reuse or True)
    for folder in args.reuse or []:
        if not is_source(Path(folder)):
            return fail(f"--reuse {folder}: not a sweep folder (no catalog.sqlite or initial-states/ in it)")
        if Path(folder).resolve() == Path(sweep.out).resolve():
            return fail(f"--reuse {folder}: that is this sweep's own folder (--out)")
    sources = reuse_sources(Path(sweep.out), reuse)
    if args.stages_only:
        if args.dry_run:
            return _stages_dry_run(sweep, sources)
        try:
            return _stages_only(sweep, args.workers, sources)
        except ConfigError as exc:
            return fail(str(exc))
        except KeyboardInterrupt:
            print("interrupted: the stored initial states are kept", file=sys.stderr)
            return 130
    if args.dry_run:
        return _dry_run(sweep, args.backend, sources)
    try:
        report = run_sweep(sweep, workers=args.workers, scheduler=args.scheduler, retry_failed=args.retry_failed,
                           progress=not args.quiet, order=args.order, backend=args.backend, replicas=args.replicas,
                           reuse=sources)
    except ConfigError as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        print("interrupted: finished runs are in the catalog; run the same command to resume", file=sys.stderr)
        return 130
    c = report.counts
    print(f"sweep done in {report.elapsed:.1f} s: {report.done} run(s) finished now, {report.skipped} were already "
          f"done, " + (f"{report.reused} copied from other sweep folders, " if report.reused else "")
          + f"{report.failed} failed; catalog: {c.get('done', 0)} done, {c.get('failed', 0)} failed, "
          f"{c.get('pending', 0)} pending -> {report.catalog}")
    if report.times:
        print(report.times)
    return 1 if c.get("failed", 0) else 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from ..sweeps.estimate import calibrate, calibration_path

    bad = [s for s in args.scales if not 1 <= s <= 50]
    if bad:
        return fail(f"scales: {bad[0]} is not a scale in [1, 50]")
    print(f"timing a short protocol on one core at scale(s) {' '.join(map(str, args.scales))}:")
    try:
        cal = calibrate(tuple(args.scales))
    except OSError as exc:
        return fail(f"calibration: cannot write {calibration_path()}: {exc.strerror or exc}")
    for note in cal.notes:
        print(f"warning: {note}", file=sys.stderr)
    print(f"wrote {calibration_path()} ({cal.describe()})")
    return 0


def cmd_catalog(args: argparse.Namespace) -> int:
    from ..sweeps.catalog import shown_table, status_counts, time_summary, time_table

    try:
        df = _frames(args.folders)
    except ConfigError as exc:
        return fail(str(exc))
    print(", ".join(f"{k}: {v}" for k, v in status_counts(df).items()))
    if "reused_from" in df and (n_copied := int(df["reused_from"].notna().sum())):
        print(f"({n_copied} of them copied from other sweep folders: the column reused_from says from where)")
    if args.status:
        df = df[df["status"] == args.status]
    if args.csv:
        df.to_csv(args.csv, index=False)
        print(f"wrote {args.csv}")
    else:
        import pandas as pd

        with pd.option_context("display.max_rows", 500, "display.width", 200, "display.max_colwidth", 60):
            print(shown_table(df).to_string(index=False) if not df.empty else "(no runs)")
            times = time_table(df)
            if not times.empty:
                print("\none-core time, estimated (at submission) against measured, done runs:")
                print(times.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
                print(time_summary(times))
    return 0


def cmd_phases(args: argparse.Namespace) -> int:
    from ..sweeps.phases import phase_table

    try:
        df = one_protocol(_frames(args.folders), args.protocol)
        by = tuple(c.strip() for c in args.by.split(",") if c.strip())
        bad = [c for c in by if c not in df.columns]
        if bad or not by:
            raise ConfigError("by", f"unknown column {bad[0] if bad else '(none)'}")
    except ConfigError as exc:
        return fail(str(exc))
    table = phase_table(df, by=by)
    if args.csv:
        table.to_csv(args.csv, index=False)
        print(f"wrote {args.csv}")
    else:
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}") if not table.empty else "(no done runs)")
    return 0


def cmd_figure(args: argparse.Namespace) -> int:
    from ..sweeps import figures

    try:
        df = one_protocol(_frames(args.folders), args.protocol)
    except ConfigError as exc:
        return fail(str(exc))
    out = Path(args.out) if args.out else figure_out(args.folders, args.figure)
    try:
        if args.figure == "fig2":
            written = figures.figure2(df, out, mu=args.mu, width_c=args.width, pdf=args.pdf, panels=args.panels)
        else:
            written = figures.FIGURES[args.figure](df, out, pdf=args.pdf)
    except figures.FigureDataError as exc:
        return fail(str(exc))
    done = int((df["status"] == "done").sum()) if not df.empty else 0
    print(f"{args.figure}: {done} done run(s) -> " + ", ".join(str(p) for p in written))
    return 0
