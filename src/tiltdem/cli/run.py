"""``tiltdem run``: one run of the extraction protocol (``protocol.experiment.Experiment``).

Bad input gets a one-line error naming the parameter and its range, and exit status 2, before any
work starts. A run that blows up numerically exits with status 1; Ctrl-C with 130. Both keep the
partial results.
"""

from __future__ import annotations

import argparse
import math
import sys

from .. import __version__
from ..errors import ConfigError, NumericalInstability
from .errors import fail, warn

# CLI flags of `tiltdem run`: RunConfig fields (help, default and range from the config model)
RUN_FLAGS = ("theta", "scale", "mu", "fence_height", "kn", "seed", "interval", "max_extractions", "dt", "threads")
FLAG_TYPES = {"scale": int, "seed": int, "max_extractions": int, "threads": int}


def _flag_help(name: str) -> str:
    from ..config import changes_results, describe_field
    from ..protocol.setup import THREADS_PAY_FROM

    text = describe_field(name)
    if not changes_results(name):
        text += "; does not change the results"
    if name == "interval":
        text += "; or 'adaptive': the next extraction as soon as the pile is at rest (at most interval)"
    if name == "threads":
        text += f"; 2 threads pay from {THREADS_PAY_FROM} spheres (scale >= 2), slower below"
    return text.replace("%", "%%")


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


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``tiltdem run`` to the parser."""
    from ..config import SECTIONS, section_of

    r = sub.add_parser("run", help="run the extraction protocol once",
                       description="Run the paper's protocol (settle, shake, rest, extractions until the avalanche) "
                                   "and write a run folder. Every parameter: docs/parameters.md; any of them can be "
                                   "set in a TOML file.")
    r.add_argument("config", nargs="?", help="optional TOML file of run parameters, at top level, under [run] or "
                                             "under their section's table, e.g. [physics] (flags override it)")
    groups = {section: r.add_argument_group(f"[{section}]: {what}") for section, what in SECTIONS.items()}
    for name in RUN_FLAGS:
        conv = _interval if name == "interval" else _typed(name, FLAG_TYPES.get(name, float))
        groups[section_of(name)].add_argument("--" + name.replace("_", "-"), dest=name, type=conv, default=None,
                                              help=_flag_help(name))
    groups[section_of("energy_balance")].add_argument(
        "--energy-balance", dest="energy_balance", action="store_const", const=True, default=None,
        help=_flag_help("energy_balance"))
    groups[section_of("sleeping")].add_argument(
        "--sleeping", dest="sleeping", action="store_const", const=True, default=None,
        help=_flag_help("sleeping") + "; the thresholds (sleep_speed, sleep_time, sleep_imbalance, wake_imbalance) "
             "in the TOML")
    groups[section_of("extraction_order")].add_argument(
        "--extraction-order", metavar="FILE", default=None,
        help="extract the spheres in this order instead of at random: one sphere id a line (ids as in run.h5), or a "
             "run's extractions.csv (its extracted_id column); an id not inside at its turn is an error, or is skipped "
             "with extraction_order_missing = 'skip' in the TOML")
    r.add_argument("--resume", metavar="RUN", default=None,
                   help="continue the interrupted run in folder RUN from its last checkpoint (bit for bit); flags "
                        "may change only what does not change the results, e.g. --threads")
    r.add_argument("--out", default=None,
                   help="run folder (default runs/s{scale}-theta{theta}-mu{mu}-seed{seed}, then -adaptive, -sleeping "
                        "and a short hash of any other parameter that is not the default); must not hold a run already")
    r.add_argument("--initial-state", metavar="DIR", default=None,
                   help="start from the initial state (after settle, shake and rest) stored in DIR for this run's "
                        "stage parameters, the same bits as computing it; if DIR has none, compute the stages and "
                        "store them there for the next seeds (default: off, every run computes its stages)")
    r.add_argument("--force", action="store_true", help="replace the run in --out (its whole folder is deleted first)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(handler=cmd_run)


def _overrides(args: argparse.Namespace) -> dict:
    """The RunConfig fields the flags give (None: not given)."""
    from ..storage.order import read_extraction_order

    overrides = {name: getattr(args, name) for name in (*RUN_FLAGS, "energy_balance", "sleeping")}
    if overrides["interval"] == "adaptive":
        overrides["interval"] = None
        overrides["adaptive_interval"] = True
    if args.extraction_order:
        overrides["extraction_order"] = read_extraction_order(args.extraction_order)
    return overrides


def _experiment(args: argparse.Namespace):
    """(the run folder, the Experiment to run in it): a new run, or one to resume."""
    from pathlib import Path

    from ..protocol.experiment import Experiment
    from ..protocol.initial_states import InitialStates
    from ..protocol.runfolder import new_run

    overrides = _overrides(args)
    if not args.resume:
        cfg, out = new_run(args.config, overrides, args.out, args.force)
        return out, Experiment(cfg, InitialStates(args.initial_state) if args.initial_state else None)
    out = Path(args.resume)
    if args.initial_state:
        raise ConfigError("initial_state", "--resume continues from the run's own checkpoint; drop --initial-state")
    if args.out and Path(args.out) != out:
        raise ConfigError("out", "--resume continues the run in its own folder; drop --out")
    if args.force:
        raise ConfigError("force", "--force starts a run afresh, --resume continues one: give one of them")
    return out, Experiment.resume(out, args.config, overrides)


def cmd_run(args: argparse.Namespace) -> int:
    from ..progress import RunProgress
    from ..protocol.setup import kernels_cached
    from ..protocol.stages import ExtractionOrderError
    from ..protocol.summary import outcome_line
    from ..storage.checkpoint import has_checkpoint

    try:
        out, exp = _experiment(args)
    except ConfigError as exc:
        return fail(str(exc))
    cfg = exp.cfg
    print(f"tiltdem {__version__}: N0 = {cfg.n0}, theta = {cfg.theta:g} deg, mu = {cfg.mu:g}, "
          f"h = {cfg.fence_height:g} d, kn = {cfg.kn:g} N/m, dt = {cfg.dt:g} s, "
          f"{'extraction order from file' if cfg.extraction_order is not None else f'seed = {cfg.seed}'}"
          f"{', adaptive interval' if cfg.adaptive_interval else ''}{', sleeping spheres' if cfg.sleeping else ''}"
          f" -> {out}")
    if exp.from_store is not None:
        print(f"initial state {exp.initial_state} from {exp.from_store.folder.parent} (t = {exp.scene.time:.1f} s): "
              "the stages are not computed again")
    elif exp.resumed is not None:
        print(f"resuming after extraction {exp.resumed_after} (t = {exp.scene.time:.1f} s)")
    for text in exp.warnings:
        warn(text)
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
        then = (f"continue with `tiltdem run --resume {out}`" if has_checkpoint(out) else
                "no checkpoint yet (the first comes after the initial stage): run it again with --force")
        print(f"\ninterrupted: partial results kept in {out}; {then}", file=sys.stderr)
        return 130
    except ExtractionOrderError as exc:
        return fail(f"extraction_order: {exc}. Partial results in {out}")
    except NumericalInstability as exc:
        return fail(f"{exc}. Partial results in {out}", status=1)
    print(outcome_line(result.summary))
    print(f"wrote {out}/summary.json, extractions.csv, run.h5, run.log")
    return 0
