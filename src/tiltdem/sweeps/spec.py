"""Sweep files: a grid or list over run parameters, times seeds.

A sweep file is TOML::

    [sweep]
    name = "fig2b"                 # the sweep folder is runs/<name> unless `out` or --out says otherwise
    seeds = [1, 2]                 # every run is repeated for each seed
    out = "runs/fig2b"             # optional

    [base]                         # RunConfig fields shared by every run
    interval = 3.0

    [grid]                         # Cartesian product of these lists
    theta = [10, 15, 20, 25]
    scale = [1, 2]

    [[points]]                     # and/or explicit points (each merged over [base], times the grid)
    mu = 0.5

Sweeps run the adaptive interval with sleeping spheres unless the file says otherwise:
``SWEEP_DEFAULTS`` is applied under ``[base]``, so ``adaptive_interval = false`` in ``[base]`` (or a
grid or point) gives the paper's fixed interval, without sleeping, and ``sleeping = false`` the
adaptive interval alone (docs/sweeps.md, "Protocol"). A sweep whose ``interval`` is shorter than the
adaptive criterion's ``rest_min_time + rest_window`` must say which it wants.

``[[grid]]`` (an array of tables) gives a union of several grids. The runs are
``base | point | grid combination`` (a parameter may not be in both a point and a grid), for every
point (or none), every combination of every grid (or none) and every seed; duplicates (same full
config) are dropped. Every config is validated before anything runs: ``load_sweep`` raises
``ConfigError`` naming the bad parameter.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import RunConfig
from ..errors import ConfigError
from .keys import run_key

SWEEP_KEYS = {"name", "seeds", "out", "description", "retries"}
# what a sweep's runs get unless its file says otherwise; the single run's defaults (RunConfig) are
# the paper's. Why the adaptive interval: docs/performance.md, "The adaptive interval"; why sleeping
# spheres: docs/physics.md, "Sleeping spheres" (only with the adaptive interval: a sweep that asks
# for the paper's fixed interval gets the paper's protocol whole; never with the energy balance,
# which refuses it; ``sweep_defaults``).
SWEEP_DEFAULTS: dict[str, Any] = {"adaptive_interval": True, "sleeping": True}


BACKENDS = ("cpu", "gpu")
GPU_REFUSES = ("sleeping", "energy_balance")  # run fields the device does not do (its steps would all run on the CPU)


def sweep_defaults(given: dict[str, Any], backend: str = "cpu") -> dict[str, Any]:
    """The SWEEP_DEFAULTS a run whose file gives ``given`` gets: sleeping only with the adaptive
    interval and without the energy balance, and never on the GPU backend (``tiltdem.ensemble``
    steps every sphere: its sweeps run the adaptive interval alone)."""
    defaults = dict(SWEEP_DEFAULTS)
    if (backend == "gpu" or not given.get("adaptive_interval", defaults["adaptive_interval"])
            or given.get("energy_balance", False)):
        defaults.pop("sleeping", None)
    return defaults


def check_backend(given: dict[str, Any], backend: str) -> None:
    """Refuse what the GPU backend does not do: sleeping spheres and the energy balance (their steps
    would all run on the CPU)."""
    if backend not in BACKENDS:
        raise ConfigError("backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "gpu":
        for name in GPU_REFUSES:
            if given.get(name):
                raise ConfigError(name, f"the GPU backend does not do it (its steps would all run on the CPU): "
                                        f"remove {name} = true from the sweep file, or use --backend cpu")


@dataclass
class Sweep:
    """A validated sweep: its name, its runs (one RunConfig each, unique) and where it writes."""

    name: str
    runs: list[RunConfig]
    out: Path
    description: str = ""
    retries: int = 1
    varied: list[str] = field(default_factory=list)  # parameters that change across the runs
    source: str = ""  # the TOML text, kept in the sweep folder

    def __len__(self) -> int:
        return len(self.runs)


def _as_list(name: str, value: Any) -> list[Any]:
    if isinstance(value, list):
        if not value:
            raise ConfigError(name, "empty list")
        return value
    return [value]


def _seeds(table: dict[str, Any]) -> list[int]:
    raw = table.get("seeds", [1])
    if isinstance(raw, dict):  # seeds = {from = 1, count = 10}
        try:
            start, count = int(raw.get("from", 1)), int(raw["count"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError("seeds", "a table needs integer 'count' (and optional 'from')") from None
        raw = list(range(start, start + count))
    seeds = _as_list("seeds", raw)
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise ConfigError("seeds", f"must be non-negative integers, got {raw!r}")
    return seeds


def _check_fields(where: str, table: dict[str, Any]) -> None:
    for key in table:
        if key == "seed":
            raise ConfigError(f"{where}.seed", "give seeds in [sweep] seeds = [...]")
        if key not in RunConfig.model_fields:
            raise ConfigError(key, f"unknown run parameter in [{where}]")


def parse_sweep(data: dict[str, Any], name: str = "sweep", source: str = "", out: str | Path | None = None,
                backend: str = "cpu") -> Sweep:
    """Validate a sweep given as a dict (the parsed TOML), for the ``backend`` that will run it."""
    unknown = set(data) - {"sweep", "base", "grid", "points"}
    if unknown:
        raise ConfigError(sorted(unknown)[0], "unknown table in the sweep file (use [sweep], [base], [grid], [[points]])")
    head = data.get("sweep", {})
    for key in head:
        if key not in SWEEP_KEYS:
            raise ConfigError(f"sweep.{key}", f"unknown key (allowed: {', '.join(sorted(SWEEP_KEYS))})")
    name = str(head.get("name", name))
    seeds = _seeds(head)
    retries = head.get("retries", 1)
    if not isinstance(retries, int) or retries < 0:
        raise ConfigError("sweep.retries", f"must be an integer >= 0, got {retries!r}")
    base = data.get("base", {})
    _check_fields("base", base)
    grids = data.get("grid", [])
    grids = [grids] if isinstance(grids, dict) else grids
    points = data.get("points", [])
    if isinstance(points, dict):
        points = [points]
    for g in grids:
        _check_fields("grid", g)
    gridded = {k for g in grids for k in g}
    for p in points:
        _check_fields("points", p)
        both = sorted(gridded & set(p))
        if both:
            raise ConfigError(both[0], "given in both [grid] and [[points]]; put it in one of them")
    combos: list[dict[str, Any]] = []
    for g in grids or [{}]:
        keys = list(g)
        lists = [_as_list(k, g[k]) for k in keys]
        combos += [dict(zip(keys, vals)) for vals in itertools.product(*lists)]
    runs: list[RunConfig] = []
    seen: set[str] = set()
    for point in points or [{}]:
        for combo in combos:
            for seed in seeds:
                given = {**base, **point, **combo, "seed": seed}
                check_backend(given, backend)
                values = {**sweep_defaults(given, backend), **given}
                try:
                    cfg = RunConfig.build(**values)
                except ConfigError as exc:
                    shown = ", ".join(f"{k}={v}" for k, v in {**point, **combo}.items())
                    why = str(exc).split(': ', 1)[1]
                    if ("adaptive_interval" not in given and values.get("adaptive_interval")
                            and exc.parameter in ("interval", "rest_min_time", "rest_window")):
                        why += (" (sweeps use the adaptive interval unless the file says otherwise: set "
                                "adaptive_interval = false in [base] for the fixed interval)")
                    elif "sleeping" not in given and values.get("sleeping") and exc.parameter == "sleep_speed":
                        # a sleeper faster than the rest test allows (a tighter rest_speed, say)
                        why += (" (sweeps let spheres sleep unless the file says otherwise: set sleeping = false "
                                "in [base] to integrate every sphere)")
                    raise ConfigError(exc.parameter, f"{why} (in the run {shown or 'base'}, seed {seed})") from None
                h = run_key(cfg)
                if h not in seen:
                    seen.add(h)
                    runs.append(cfg)
    if not runs:
        raise ConfigError("grid", "the sweep has no runs")
    dumps = [r.model_dump() for r in runs]
    varied = [k for k in RunConfig.model_fields if len({repr(d[k]) for d in dumps}) > 1]
    folder = Path(out) if out is not None else Path(head.get("out", Path("runs") / name))
    return Sweep(name=name, runs=runs, out=folder, description=str(head.get("description", "")), retries=retries,
                 varied=varied, source=source)


def load_sweep(path: str | Path, out: str | Path | None = None, backend: str = "cpu") -> Sweep:
    """Read and validate a sweep file for ``backend`` (its defaults: ``sweep_defaults``); ``out``
    overrides its folder."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError("sweep", f"file not found: {path}") from None
    except OSError as exc:
        raise ConfigError("sweep", f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("sweep", f"{path} is not valid TOML: {exc}") from None
    return parse_sweep(data, name=path.stem, source=text, out=out, backend=backend)
