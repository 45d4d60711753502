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
import time
from pathlib import Path

from . import __version__
from .errors import ConfigError, NumericalInstability

# CLI flag -> RunConfig field
RUN_FLAGS = {
    "theta": (float, "tilt angle theta [deg], in (0, 90)"),
    "scale": (int, "system scale s >= 1 (N0 = 90, 372, 846, 1512, 2370 for s = 1..5)"),
    "mu": (float, "friction coefficient mu >= 0"),
    "fence_height": (float, "fence height h/d in (0, 1]"),
    "kn": (float, "normal contact stiffness kn [N/m] > 0"),
    "seed": (int, "seed of the extraction order >= 0"),
    "interval": (float, "time between extractions [s] > 0, or 'adaptive': as soon as the pile is at rest "
                        "(at most the config's interval, 3 s by default)"),
    "max_extractions": (int, "stop after this many extractions"),
    "dt": (float, "time step [s]"),
    "threads": (int, "Numba threads for the time step (default 1; 2 is 1.4-1.6x faster from ~800 spheres; same results)"),
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tiltdem", description="Tilted granular monolayer: DEM of the extraction experiment.")
    p.add_argument("--version", action="version", version=f"tiltdem {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the extraction protocol once",
                       description="Run the paper's protocol (settle, shake, rest, extractions until the avalanche).")
    r.add_argument("config", nargs="?", help="optional TOML file of run parameters (flags override it)")
    for name, (typ, help_) in RUN_FLAGS.items():
        conv = _interval if name == "interval" else _typed(name, typ)
        r.add_argument("--" + name.replace("_", "-"), dest=name, type=conv, default=None, help=help_)
    r.add_argument("--resume", metavar="RUN", default=None,
                   help="continue the interrupted run in folder RUN from its last checkpoint (bit for bit)")
    r.add_argument("--out", default=None, help="run folder (default runs/s{scale}-theta{theta}-mu{mu}-seed{seed})")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(handler=cmd_run)
    for register in _command_modules():
        register(sub)
    return p


def _command_modules():
    """``register(subparsers)`` of each command family; each sets ``handler`` on its parsers."""
    from .analysis import cli as analysis_cli

    yield analysis_cli.register
    try:
        from .sweeps import cli as sweeps_cli
    except ImportError:  # sweeps need the optional Dask stack
        return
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
    from .config import RunConfig
    from .protocol.experiment import Experiment
    from .storage.output import check_writable

    overrides = {name: getattr(args, name) for name in RUN_FLAGS}
    if overrides["interval"] == "adaptive":
        overrides["interval"] = None
        overrides["adaptive_interval"] = True
    try:
        if args.resume:
            out, exp = _resume(args, overrides)
            cfg = exp.cfg
        else:
            if args.config:
                cfg = RunConfig.from_toml(args.config, **overrides)
            else:
                cfg = RunConfig.build(**overrides)
            out = Path(args.out) if args.out else Path("runs") / f"s{cfg.scale}-theta{cfg.theta:g}-mu{cfg.mu:g}-seed{cfg.seed}"
            check_writable(out)
            exp = None
    except ConfigError as exc:
        return _fail(str(exc))
    print(f"tiltdem {__version__}: N0 = {cfg.n0}, theta = {cfg.theta:g} deg, mu = {cfg.mu:g}, "
          f"h = {cfg.fence_height:g} d, kn = {cfg.kn:g} N/m, dt = {cfg.dt:g} s, seed = {cfg.seed}"
          f"{', adaptive interval' if cfg.adaptive_interval else ''} -> {out}")
    if exp is None:
        exp = Experiment(cfg)
    else:
        print(f"resuming after extraction {exp._resume['n']} (t = {exp.scene.time:.1f} s)")
    bar = None if args.quiet else _ProgressBar(cfg)
    try:
        result = exp.run(out, progress=None if bar is None else bar.update)
    except KeyboardInterrupt:
        if bar:
            bar.close()
        print(f"interrupted: partial results kept in {out}", file=sys.stderr)
        return 130
    except NumericalInstability as exc:
        if bar:
            bar.close()
        print(f"tiltdem: error: {exc}. Partial results in {out}", file=sys.stderr)
        return 1
    if bar:
        bar.close()
    s = result.summary
    n_c = "none" if s["n_c"] is None else s["n_c"]
    n_s = "-" if s["n_s"] is None else s["n_s"]
    z0, z_c = (_fmt3(s[k]) for k in ("z0", "z_c"))
    print(f"regime = {s['regime']}, n_c = {n_c}, n_s = {n_s}, z0 = {z0}, z_c = {z_c}, "
          f"r_m = {s['r_m']:.3f}, extractions = {s['n_extractions']}, sim time = {s['sim_time']:.1f} s, "
          f"wall time = {s['wall_time']:.1f} s")
    print(f"wrote {out}/summary.json, extractions.csv, run.h5")
    return 0


def _resume(args: argparse.Namespace, overrides: dict):
    """The folder and an Experiment ready to continue it; ConfigError for anything that does not fit."""
    import json

    from .config import RunConfig
    from .protocol.experiment import Experiment
    from .storage.checkpoint import CheckpointError

    out = Path(args.resume)
    if args.out and Path(args.out) != out:
        raise ConfigError("out", "--resume continues the run in its own folder; drop --out")
    summary = out / "summary.json"
    if summary.exists():
        try:
            status = json.loads(summary.read_text()).get("status")
        except json.JSONDecodeError:
            status = None
        if status == "completed":
            raise ConfigError("resume", f"{out} is a completed run: nothing to resume")
    given = {k: v for k, v in overrides.items() if v is not None}
    config = None
    try:
        if args.config or given:
            import h5py

            with h5py.File(out / "run.h5", "r") as h5:
                stored = json.loads(h5.attrs["config"])
            base = RunConfig.from_toml(args.config).model_dump() if args.config else stored
            config = RunConfig.build(**{**base, **given})
        exp = Experiment.resume(out, config)
    except CheckpointError as exc:
        raise ConfigError("resume", str(exc)) from None
    except (OSError, KeyError) as exc:
        raise ConfigError("resume", f"{out}: not a readable run folder ({exc})") from None
    return out, exp


def _fmt3(x) -> str:
    """Three decimals, or '-' for a value that is undefined (None or NaN: no sphere left inside)."""
    return "-" if x is None or not math.isfinite(x) else f"{x:.3f}"


class _ProgressBar:
    """tqdm bar over simulated time. Without --max-extractions the total assumes the model's n_c
    (z0 = 5.22, z_c = 4.27) and grows when the run goes past it."""

    def __init__(self, cfg):
        from tqdm import tqdm

        self.cfg = cfg
        self.t_stages = cfg.settle_time + cfg.shake_time + cfg.rest_time
        n0 = cfg.n0
        n_est = math.log(4.27 / 5.22) / math.log(1.0 - 2.0 / n0) if n0 > 2 else 1.0
        self.fixed = cfg.max_extractions is not None
        self.n_est = cfg.max_extractions if self.fixed else int(math.ceil(n_est))
        self.bar = tqdm(total=self._total(self.n_est), unit="s", unit_scale=False, dynamic_ncols=True,
                        bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s sim "
                                   "[{elapsed}<{remaining}{postfix}]")
        self.t_last = 0.0
        self.w0 = time.perf_counter()

    def _total(self, n: int) -> float:
        # adaptive: most intervals end at rest_min_time on a pile at rest
        per = self.cfg.rest_min_time if self.cfg.adaptive_interval else self.cfg.interval
        return self.t_stages + per * n

    def update(self, info: dict) -> None:
        t, n = info["t"], info["n"]
        if n >= self.n_est and not self.fixed:
            self.n_est = n + max(1, n // 10)
            self.bar.total = self._total(self.n_est)
        self.bar.update(t - self.t_last)
        self.t_last = t
        rate = info["step"] / max(time.perf_counter() - self.w0, 1e-9)
        self.bar.set_description(f"{info['stage']:>7} n={n}", refresh=False)
        eta = "" if self.fixed else f", ETA assumes n_c ~ {self.n_est}"
        self.bar.set_postfix_str(f"{rate:,.0f} steps/s{eta}", refresh=False)

    def close(self) -> None:
        self.bar.total = self.bar.n  # the run is over, whatever the estimate said
        self.bar.refresh()
        self.bar.close()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
