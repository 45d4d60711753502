"""Rough one-core wall time of a run and a sweep, before running it (``tiltdem sweep --dry-run``).

Cost = particle-steps / rate. The particle-steps follow the protocol: N0 spheres through settle,
shake and rest, then one interval per extraction with one sphere fewer each time. The number of
extractions is guessed from the paper: no avalanche below theta = 16 deg (every sphere extracted,
up to ``max_extractions``), else the avalanche at the model's n_c = ln(4.27/5.22)/ln(1 - 2/N0),
about N0/10. Instant avalanches (large theta, low mu, low fences) end much sooner, so for sweeps
with many of them the estimate is an upper bound. ``rate`` is the single-core speed of this build,
about 9e6 particle-steps/s for N0 >= 372 and 6e6 for N0 = 90 on our 2-core development machine
(README, docs/performance.md): rate(N0) = 9.5e6 N0 / (N0 + 45).
"""

from __future__ import annotations

import math

from ..config import RunConfig

LOWER_CRITICAL_ANGLE = 16.0  # deg, the paper's Fig. 2b at mu = 0.7


def rate(n0: int) -> float:
    """Particle-steps per second on one core (fit to the measured 90- and 846-sphere runs)."""
    return 9.5e6 * n0 / (n0 + 45.0)


def expected_extractions(cfg: RunConfig) -> int:
    n0 = cfg.n0
    if cfg.theta < LOWER_CRITICAL_ANGLE:
        n = n0
    else:
        n = int(math.ceil(math.log(4.27 / 5.22) / math.log(1.0 - 2.0 / n0))) if n0 > 2 else 1
    if cfg.max_extractions is not None:
        n = min(n, cfg.max_extractions)
    return n


def run_seconds(cfg: RunConfig) -> float:
    """Estimated wall time [s] of one run on one core."""
    n0 = cfg.n0
    per_interval = cfg.interval / cfg.dt
    stages = (cfg.settle_time + cfg.shake_time + cfg.rest_time) / cfg.dt * n0
    n = expected_extractions(cfg)
    extraction = per_interval * (n * n0 - 0.5 * n * (n + 1))
    return (stages + extraction) / rate(n0)


def sweep_seconds(runs) -> float:
    return sum(run_seconds(c) for c in runs)


def human(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
