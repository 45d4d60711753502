"""Rough one-core wall time of a run and a sweep, before running it (``tiltdem sweep --dry-run``).

Cost = particle-steps / rate. The particle-steps follow the protocol: N0 spheres through settle,
shake and rest, then one interval per extraction with one sphere fewer each time. The number of
extractions is guessed from the paper: no avalanche below its lower critical angle (16 deg; every
sphere extracted, up to ``max_extractions``), else the avalanche at eq. 6's n_c for the paper's z_0
and z_c (``model.paper_n_c``), about N0/10. Instant avalanches (large theta, low mu, low fences) end much sooner, so for sweeps
with many of them the estimate is an upper bound. With the adaptive interval an extraction's
interval lasts about ``rest_min_time`` + 0.15 s (measured with rest_min_time = 0.3 s: 0.39 s a
quiet interval at 90 spheres, 0.46 s at 846), but the avalanche's runs to the cap (``interval``).
``rate`` is the single-core speed of this build,
about 9e6 particle-steps/s for N0 >= 372 and 6e6 for N0 = 90 on our 2-core development machine
(README, docs/performance.md): rate(N0) = 9.5e6 N0 / (N0 + 45). A sweep computes the stages once
per initial state (the seeds of a point share them: ``protocol.initial_states``), so
``sweep_seconds`` counts them once per key.
"""

from __future__ import annotations

from ..config import RunConfig
from ..model import PAPER_LOWER_CRITICAL_ANGLE, paper_n_c

ADAPTIVE_EXTRA = 0.15  # s: an adaptive interval's mean length past rest_min_time (measured, docstring)


def rate(n0: int) -> float:
    """Particle-steps per second on one core (fit to the measured 90- and 846-sphere runs)."""
    return 9.5e6 * n0 / (n0 + 45.0)


def expected_extractions(cfg: RunConfig) -> int:
    n0 = cfg.n0
    if cfg.theta < PAPER_LOWER_CRITICAL_ANGLE:
        n = n0
    else:
        n = paper_n_c(n0)
    if cfg.max_extractions is not None:
        n = min(n, cfg.max_extractions)
    return n


def stage_seconds(cfg: RunConfig) -> float:
    """Estimated wall time [s] of the stages (settle, shake, rest) on one core."""
    return (cfg.settle_time + cfg.shake_time + cfg.rest_time) / cfg.dt * cfg.n0 / rate(cfg.n0)


def run_seconds(cfg: RunConfig) -> float:
    """Estimated wall time [s] of one run on one core, its stages computed."""
    n0 = cfg.n0
    stages = (cfg.settle_time + cfg.shake_time + cfg.rest_time) / cfg.dt * n0
    n = expected_extractions(cfg)
    if cfg.adaptive_interval:
        per = min(cfg.interval, cfg.rest_min_time + ADAPTIVE_EXTRA)
        avalanche = (cfg.interval - per) / cfg.dt * (n0 - n) if cfg.theta >= PAPER_LOWER_CRITICAL_ANGLE else 0.0
    else:
        per, avalanche = cfg.interval, 0.0
    extraction = per / cfg.dt * (n * n0 - 0.5 * n * (n + 1)) + avalanche
    return (stages + extraction) / rate(n0)


def sweep_seconds(runs) -> float:
    """Estimated one-core wall time [s] of ``runs``, the stages of each initial state computed once."""
    from ..protocol.initial_states import initial_state_key

    seen: set[str] = set()
    total = 0.0
    for c in runs:
        key = initial_state_key(c)
        total += run_seconds(c) - (stage_seconds(c) if key in seen else 0.0)
        seen.add(key)
    return total


def human(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
