"""Command line: a thin layer over the Python API.

    tiltdem run [CONFIG.toml] [--theta 20] [--scale 1] [--seed 1] [--out runs/NAME] ...

Bad input gets a one-line error naming the parameter and its range, and exit status 2, before any
work starts. A run that blows up numerically exits with status 1; Ctrl-C with 130. Both keep the
partial results.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from . import __version__
from .errors import ConfigError, NumericalInstability
from .progress import RunProgress

# CLI flags of `tiltdem run`: RunConfig fields (help, default and range from the config model)
RUN_FLAGS = ("theta", "scale", "mu", "fence_height", "kn", "seed", "interval", "max_extractions", "dt", "threads")
FLAG_TYPES = {"scale": int, "seed": int, "max_extractions": int, "threads": int}

# below this many spheres the threaded step is slower than the serial one (benchmarks/bench_threads.py,
# docs/performance.md: 0.88x at 90 spheres, 1.30x at 372, 1.58x at 846 on 2 threads)
THREADS_PAY_FROM = 372


def _flag_help(name: str) -> str:
    from .config import describe_field

    text = describe_field(name)
    if name == "interval":
        text += "; or 'adaptive': the next extraction as soon as the pile is at rest (at most interval)"
    if name == "threads":
        text += f"; 2 threads pay from {THREADS_PAY_FROM} spheres (scale >= 2), slower below"
    return text.replace("%", "%%")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tiltdem", description="Tilted granular monolayer: DEM of the extraction experiment.")
    p.add_argument("--version", action="version", version=f"tiltdem {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    r = sub.add_parser("run", help="run the extraction protocol once",
                       description="Run the paper's protocol (settle, shake, rest, extractions until the avalanche) "
                                   "and write a run folder. Every parameter: docs/parameters.md; any of them can be "
                                   "set in a TOML file.")
    r.add_argument("config", nargs="?", help="optional TOML file of run parameters, at top level or under [run] "
                                             "(flags override it)")
    for name in RUN_FLAGS:
        conv = _interval if name == "interval" else _typed(name, FLAG_TYPES.get(name, float))
        r.add_argument("--" + name.replace("_", "-"), dest=name, type=conv, default=None, help=_flag_help(name))
    r.add_argument("--energy-balance", dest="energy_balance", action="store_const", const=True, default=None,
                   help=_flag_help("energy_balance"))
    r.add_argument("--extraction-order", metavar="FILE", default=None,
                   help="extract the spheres in this order instead of at random: one sphere id a line (ids as in "
                        "run.h5), or a run's extractions.csv (its extracted_id column); an id not inside at its "
                        "turn is an error, or is skipped with extraction_order_missing = 'skip' in the TOML")
    r.add_argument("--resume", metavar="RUN", default=None,
                   help="continue the interrupted run in folder RUN from its last checkpoint (bit for bit)")
    r.add_argument("--out", default=None,
                   help="run folder (default runs/s{scale}-theta{theta}-mu{mu}-seed{seed}, then -adaptive and a "
                        "short hash of any other parameter that is not the default); must not hold a run already")
    r.add_argument("--force", action="store_true", help="replace the run in --out (its whole folder is deleted first)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(handler=cmd_run)
    for register in _command_modules():
        register(sub)
    return p


def _command_modules():
    """``register(subparsers)`` of each command family; each sets ``handler`` on its parsers."""
    from .analysis import cli as analysis_cli
    from .sweeps import cli as sweeps_cli  # Dask is a dependency: an ImportError here is a bug to see

    yield analysis_cli.register
    yield sweeps_cli.register


def _typed(name: str, typ):
    def convert(text: str):
        try:
            v = typ(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {'an integer' if typ is int else 'a number'}, got {text!r}")
        if typ is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return v
    return convert


def _interval(text: str):
    if text.strip().lower() == "adaptive":
        return "adaptive"
    try:
        return _typed("interval", float)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"interval must be a number or 'adaptive', got {text!r}") from None


def _fail(message: str) -> int:
    print(f"tiltdem: error: {message}", file=sys.stderr)
    return 2


def cmd_run(args: argparse.Namespace) -> int:
    from .protocol.experiment import Experiment
    from .protocol.stages import ExtractionOrderError
    from .protocol.summary import outcome_line

    overrides = {name: getattr(args, name) for name in (*RUN_FLAGS, "energy_balance")}
    if overrides["interval"] == "adaptive":
        overrides["interval"] = None
        overrides["adaptive_interval"] = True
    try:
        if args.extraction_order:
            overrides["extraction_order"] = read_extraction_order(args.extraction_order)
        if args.resume:
            out, exp = _resume(args, overrides)
            cfg = exp.cfg
        else:
            cfg, out = _new_run(args, overrides)
            exp = None
    except ConfigError as exc:
        return _fail(str(exc))
    print(f"tiltdem {__version__}: N0 = {cfg.n0}, theta = {cfg.theta:g} deg, mu = {cfg.mu:g}, "
          f"h = {cfg.fence_height:g} d, kn = {cfg.kn:g} N/m, dt = {cfg.dt:g} s, "
          f"{'extraction order from file' if cfg.extraction_order is not None else f'seed = {cfg.seed}'}"
          f"{', adaptive interval' if cfg.adaptive_interval else ''} -> {out}")
    if exp is None:
        exp = Experiment(cfg)
    else:
        print(f"resuming after extraction {exp.resumed_after} (t = {exp.scene.time:.1f} s)")
    for text in exp.warnings:
        print(f"tiltdem: warning: {text}", file=sys.stderr)
    cached = kernels_cached()
    if cached is not True and args.quiet:
        print(("compiling" if cached is False else "loading or compiling") + " the kernels (compiling: the first run "
              "only, about 30-60 s, more for threads > 1)")
    bar = None if args.quiet else RunProgress(cfg, cached)
    try:
        try:
            result = exp.run(out, progress=bar)
        finally:
            if bar is not None:
                bar.close(finished=sys.exc_info()[0] is None)
    except KeyboardInterrupt:
        then = (f"continue with `tiltdem run --resume {out}`" if (out / "checkpoint.npz").exists() else
                "no checkpoint yet (the first comes after the initial stage): run it again with --force")
        print(f"\ninterrupted: partial results kept in {out}; {then}", file=sys.stderr)
        return 130
    except ExtractionOrderError as exc:
        print(f"tiltdem: error: extraction_order: {exc}. Partial results in {out}", file=sys.stderr)
        return 2
    except NumericalInstability as exc:
        print(f"tiltdem: error: {exc}. Partial results in {out}", file=sys.stderr)
        return 1
    print(outcome_line(result.summary))
    print(f"wrote {out}/summary.json, extractions.csv, run.h5, run.log")
    return 0


def read_extraction_order(path: str) -> tuple[int, ...]:
    """Sphere ids from a file, one a line (blank lines and # comments allowed), or from a run's
    extractions.csv (its extracted_id column, less the initial row's -1); ConfigError if unreadable."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise ConfigError("extraction_order", f"cannot read {path}: {exc.strerror or exc}") from None
    ids = []
    if lines and "extracted_id" in lines[0].split(","):
        import csv

        for k, row in enumerate(csv.DictReader(lines), 2):
            text = (row.get("extracted_id") or "").strip()
            try:
                i = int(text)
            except ValueError:
                raise ConfigError("extraction_order", f"{path}, line {k}: extracted_id {text!r} is not a sphere "
                                                      "id") from None
            if i >= 0:  # the initial row has -1
                ids.append(i)
        if not ids:
            raise ConfigError("extraction_order", f"{path} records no extraction")
        return tuple(ids)
    for k, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            ids.append(int(text))
        except ValueError:
            raise ConfigError("extraction_order", f"{path}, line {k}: {text!r} is not a sphere id "
                                                  "(one integer a line)") from None
    if not ids:
        raise ConfigError("extraction_order", f"{path} holds no sphere id")
    return tuple(ids)


def kernels_cached() -> bool | None:
    """True if the compiled kernels are in the package's disk cache, False if not (the run will
    compile them), None if this cannot be told (NUMBA_CACHE_DIR elsewhere, or a read-only install
    whose cache Numba keeps per user)."""
    import os

    engine = Path(__file__).resolve().parent / "engine"
    if os.environ.get("NUMBA_CACHE_DIR") or not os.access(engine, os.W_OK):
        return None
    return any((engine / "__pycache__").glob("loop.run_steps-*.nbi"))


def _new_run(args: argparse.Namespace, overrides: dict):
    """The config and the folder of a new run; ConfigError if the folder holds a run (without --force)."""
    from .config import RunConfig
    from .storage.output import check_writable, clear_run_folder, run_folder_state

    if args.config:
        cfg = RunConfig.from_toml(args.config, **overrides)
    else:
        cfg = RunConfig.build(**overrides)
    out = Path(args.out) if args.out else Path("runs") / cfg.run_name()
    state = run_folder_state(out)
    if state == "run" and not args.force:
        status = _run_status(out)
        resumable = status not in ("completed", "failed") and (out / "checkpoint.npz").exists()
        resume = f"continue it with `tiltdem run --resume {out}`, " if resumable else ""
        raise ConfigError("out", f"{out} holds a run already ({status}): {resume}replace it with --force, or "
                                 "choose another --out")
    if state == "other":
        raise ConfigError("out", f"{out} exists and is not a run folder: choose another --out")
    if args.force:
        clear_run_folder(out)
    check_writable(out)
    return cfg, out


def _run_status(folder: Path) -> str:
    import json

    try:
        return str(json.loads((folder / "summary.json").read_text()).get("status", "unknown status"))
    except (OSError, ValueError):
        return "no summary: killed, or still running"


def _resume(args: argparse.Namespace, overrides: dict):
    """The folder and an Experiment ready to continue it; ConfigError for anything that does not fit."""
    from .protocol.experiment import Experiment

    out = Path(args.resume)
    if args.out and Path(args.out) != out:
        raise ConfigError("out", "--resume continues the run in its own folder; drop --out")
    if args.force:
        raise ConfigError("force", "--force starts a run afresh, --resume continues one: give one of them")
    return out, Experiment.resume(out, args.config, overrides)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
