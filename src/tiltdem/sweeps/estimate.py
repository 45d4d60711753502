"""One-core wall time of a run and a sweep before running it (``tiltdem sweep --dry-run``), from a
calibration of this build.

Cost = particle-steps / rate(N0). The particle-steps follow the protocol: N0 spheres through settle,
shake and rest (once per initial state in a sweep: ``protocol.initial_states``), then one interval per
extraction with one sphere fewer each time. Three inputs, each measured:

* **rate(N0)** [particle-steps/s on one core, whole-protocol]: ``tiltdem calibrate`` times a short
  protocol (settle, two extractions) of this build at each scale on this machine and stores it in
  the user cache (``calibration_path()``), keyed by the engine; without one, the reference
  calibration below (measured on the development machine, its date and load stated) is used, and
  the dry-run says so. Between measured N0 the rate is interpolated in log N0.
* **the interval's simulated length**: the fixed protocol's ``interval``; the adaptive interval's
  mean quiet interval per N0, measured in the equivalence studies (``ADAPTIVE_QUIET``), and the
  avalanche's interval up to the cap.
* **sleeping spheres** (``sleeping = true``): the extraction intervals' wall time is scaled by the
  measured ratio of sleeping to plain runs per N0 (``SLEEPING_WALL``, and ``SLEEPING_WALL_NO_AVALANCHE``
  below 16 deg, side by side in the equivalence studies), held beyond the measured sizes (the gain
  grows with N0, so an upper bound).
* **the number of extractions**, by the predicted regime: none below the paper's lower critical
  angle (16 deg: every sphere, up to ``max_extractions``; such a run's adaptive intervals are the
  measured ``NO_AVALANCHE_INTERVAL``, longer than quiet ones, and migrations empty it a little
  sooner, ``NO_AVALANCHE_EMPTYING``), else a
  triggered avalanche at eq. 6's n_c for the paper's z_0 and z_c (``model.paper_n_c``, about
  N0/10). This is the weakest input: instant avalanches (large theta, low mu, low fences) end at
  n = 0, and high fences keep every sphere at any theta. So once a point has done runs (a sweep
  resumed, or its first seed finished), its other seeds are costed by what those did instead
  (``known_outcomes``: their regimes, numbers of extractions and simulated time, through the same
  model): the dry-run of a resumed sweep and the progress bar's ETA use them. A done run's
  simulated time replaces the measured mean interval, which was measured at the default stiffness,
  friction and fence: a soft pile (Figure 9's kn = 86.55 N/m) rings for the whole 3 s cap. ``tiltdem catalog`` shows each
  sweep's estimate against its measured time, per scale and regime.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..config import RunConfig
from ..model import PAPER_LOWER_CRITICAL_ANGLE, paper_n_c

# Mean simulated length [s] of an adaptive interval that is not the avalanche's, per N0, for the
# criteria measured: (sim_time - the 4 s of stages - the avalanche's 3 s) / (n - 1) over the
# equivalence studies' runs at theta = 20 deg. Key: (rest_speed, rest_min_time, rest_window).
# * the default criterion (1e-8 m/s, 0.15 s, 0.1 s): benchmarks/results/still_s1.jsonl (60 seeds at
#   90), still_s2.jsonl (10 at 372), adaptive_s3_paired.jsonl (10 at 846): most intervals end within
#   0.5-0.7 s, creeping piles take up to the cap;
# * the first criterion (1e-3 m/s, 0.3 s, 0.3 s): adaptive_min0.3.jsonl (30 at 90, 10 at 372) and
#   adaptive_s3_paired.jsonl (10 at 846).
# Another criterion is estimated with the default's lengths, and never shorter than it can end.
ADAPTIVE_QUIET = {
    (1e-8, 0.15, 0.1): {90: 0.913, 372: 0.884, 846: 0.911},
    (1e-3, 0.3, 0.3): {90: 0.396, 372: 0.567, 846: 0.544},
}
DEFAULT_CRITERION = (1e-8, 0.15, 0.1)

# Wall time per simulated second of a run's extractions with sleeping spheres, over the same without,
# per N0 (the adaptive interval, the default sleep thresholds): whole runs, paired seeds, two workers
# on two cores with the variants alike (per simulated second, because the two runs of a seed part
# after a few extractions and then simulate different lengths):
# * SLEEPING_WALL, runs that avalanche: 846 spheres at mu = 0.6, 0.61 over 40 seeds (0.54 over the
#   first 20; benchmarks/results/sleeping_boundary_s3b.md, seeds 21-40 run beside other jobs); 372
#   spheres at theta = 18 deg, 0.71 over 10 seeds (sleeping_boundary_s2_18.md); 1512 spheres at
#   theta = 20 deg, 0.59 over 9 seeds (sleeping_s4.md, partly beside a CI run); 90 spheres, no gain
#   (whole-run wall 1.05 at 16 deg, 0.95 at 18 deg), taken as 1. Used at 16 deg and above.
# * SLEEPING_WALL_NO_AVALANCHE, runs below 16 deg: sleeping saves less on their creeping piles.
#   Measured at 16 deg, where most piles do not avalanche: 0.82 at 372 spheres (18 of 20 runs
#   without an avalanche; sleeping_boundary_s2_16.md), nothing at 90 (sleeping_boundary_s1.md);
#   at 846 spheres, theta = 12 deg, the first 250 extractions of 2 seeds: 0.74 (0.70 and 0.77;
#   no_avalanche_sleeping_s3.md, 2026-12-21, beside other jobs; their intervals 1.9 s on average).
# Held beyond the measured sizes (the gain grows with N0, so an upper bound). Used for every sleeping
# run, fixed interval too, where the pile sleeps through most of the 3 s: an upper bound there too.
SLEEPING_WALL = {90: 1.0, 372: 0.71, 846: 0.61, 1512: 0.59}
SLEEPING_WALL_NO_AVALANCHE = {90: 1.0, 372: 0.82, 846: 0.74}

# Runs below the lower critical angle (no avalanche), measured at N0 = 90, theta = 10, 12 and 14 deg,
# 5 seeds each, adaptive interval with the default criterion (benchmarks/results/no_avalanche_s1.md,
# 2026-12-21). Such piles are not the quiet piles of theta = 20 deg: once the pile has holes a sphere
# rolls along the fence, undamped, and most intervals run to the 3 s cap (pooled medians 2.9-3.0 s).
# * NO_AVALANCHE_INTERVAL [s]: their adaptive intervals' mean, weighted by the spheres left (the
#   runs' sphere-steps over the sum of the spheres left after each extraction): 2.00 s, against
#   0.91 s for quiet piles; used for every adaptive extraction below 16 deg (never above the cap).
# * NO_AVALANCHE_EMPTYING: the sum of the spheres left after each extraction, over the model's
#   (every sphere extracted one at a time): 0.83 (migrations empty the pile sooner: 80-90
#   extractions at 10-12 deg, 55-59 at 14 deg), for a run that goes to its end, either protocol
#   (at 16 deg the fixed and adaptive runs that did not avalanche emptied after 32.6 and 34.9
#   extractions, boundary_s1.jsonl: the protocol hardly changes it).
# Together they give 1.83 +- 0.12 times the quiet model with the adaptive interval (2.16, 2.06, 1.25
# at 10, 12, 14 deg). Held at every N0: not measured beyond 90 spheres.
NO_AVALANCHE_INTERVAL = 2.00
NO_AVALANCHE_EMPTYING = 0.83


def interpolate_log_n0(table: dict[int, float], n0: int) -> float:
    """``table`` (N0 -> value) at ``n0``: linear in log N0 between its sizes, the nearest one's outside them."""
    known = sorted(table)
    n0 = min(max(n0, known[0]), known[-1])
    lo = max(k for k in known if k <= n0)
    hi = min(k for k in known if k >= n0)
    w = 0.0 if hi == lo else (math.log(n0) - math.log(lo)) / (math.log(hi) - math.log(lo))
    return table[lo] * (1 - w) + table[hi] * w


@dataclass
class Calibration:
    """Measured whole-protocol rates of one build on one machine."""

    rates: dict[int, float]  # N0 -> particle-steps per second on one core
    machine: str
    date: str
    engine: str | None = None  # the engine fingerprint it was measured with (None: the reference)
    load: float | None = None  # the machine's 1-minute load average when it was measured
    source: str = "measured"
    notes: list[str] = field(default_factory=list)

    def rate(self, n0: int) -> float:
        """Particle-steps per second at ``n0`` spheres: interpolated in log N0 between the measured
        sizes, the nearest one's outside them."""
        return interpolate_log_n0(self.rates, n0)

    def describe(self) -> str:
        where = "this machine" if self.source == "measured" else "the reference machine"
        load = f", load {self.load:.1f}" if self.load is not None else ""
        return f"calibration of {where} ({self.machine}, {self.date}{load})"


# Measured with `tiltdem calibrate` on the development machine (2 shared cores), 2026-12-15 20:25,
# engine 14f53f2a9b21, right after a two-worker study (the load average, 2.3, still counted it).
# Whole equivalence-study runs two at a time on the same machine gave 11.2 M particle-steps/s at
# 846 spheres: the rates hold for one run per core.
REFERENCE = Calibration(
    rates={90: 10.4e6, 372: 10.9e6, 846: 10.9e6, 1512: 11.4e6, 2370: 11.1e6},
    machine="development VM, 2 shared cores", date="2026-12-15", source="reference",
    notes=["used when this machine has no calibration: run `tiltdem calibrate`"])


def calibration_path() -> Path:
    """Where ``tiltdem calibrate`` stores this machine's calibration: ``$TILTDEM_CALIBRATION``, else
    ``$XDG_CACHE_HOME/tiltdem/calibration.json`` (``~/.cache/...``)."""
    if os.environ.get("TILTDEM_CALIBRATION"):
        return Path(os.environ["TILTDEM_CALIBRATION"])
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "tiltdem" / "calibration.json"


def load_calibration() -> Calibration:
    """This machine's calibration when one was measured with this engine, else ``REFERENCE`` (with a
    note saying why when there is a file)."""
    from ..numerics import engine_fingerprint

    path = calibration_path()
    if not path.exists():
        return REFERENCE
    try:
        data = json.loads(path.read_text())
        rates = {int(k): float(v) for k, v in data["rates"].items()}
        if not rates or not all(math.isfinite(v) and v > 0 for v in rates.values()) or min(rates) < 1:
            raise ValueError("rates must be positive numbers per N0 >= 1")
        cal = Calibration(**{**data, "rates": rates})
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
        return _reference_because(f"{path} is unreadable ({type(exc).__name__}: {exc}): run `tiltdem calibrate` again")
    if cal.engine != engine_fingerprint():
        return _reference_because(f"{path} was measured with another engine: run `tiltdem calibrate` again")
    return cal


def _reference_because(note: str) -> Calibration:
    return Calibration(**{**asdict(REFERENCE), "notes": [note]})


def measure_rate(scale: int, particle_steps: float = 2e7) -> tuple[int, float]:
    """(N0, particle-steps/s) of this build on one core at ``scale``: a short protocol (settling for
    about ``particle_steps``, at least 0.6 s of simulated time, no shake, two extractions of 0.1 s),
    timed without compiling."""
    from ..protocol.experiment import run_experiment

    n0 = RunConfig.build(scale=scale).n0
    dt = RunConfig.model_fields["dt"].default
    seconds = min(5.0, max(0.6, particle_steps * dt / n0))
    cfg = RunConfig.build(scale=scale, settle_time=seconds, shake_time=0.0, rest_time=0.0, interval=0.1,
                          max_extractions=2, threads=1)
    s = run_experiment(cfg).summary
    return cfg.n0, cfg.n0 * s["steps"] / s["wall_time"]  # wall_time leaves compiling out; N0 is within 0.3 %


def calibrate(scales=(1, 2, 3, 4, 5), report=print) -> Calibration:
    """Measure this build's rates at ``scales`` on this machine and store them (``calibration_path``)."""
    from ..numerics import engine_fingerprint
    from ..protocol.setup import warm_up_kernels

    load = os.getloadavg()[0]  # before this process's own work (compiling, timing) counts in it
    warm_up_kernels(RunConfig.build(scale=1))
    rates = {}
    for scale in scales:
        t0 = time.perf_counter()
        n0, r = measure_rate(scale)
        rates[n0] = r
        report(f"  N0 = {n0:5d}: {r / 1e6:.2f} M particle-steps/s ({time.perf_counter() - t0:.1f} s)")
    notes = []
    if load > (os.cpu_count() or 1) - 0.5:
        notes.append(f"measured on a busy machine (load {load:.1f} on {os.cpu_count()} cores): the rates may be low")
    machine = f"{platform.node()}, {os.cpu_count()} cores, {platform.processor() or platform.machine()}"
    cal = Calibration(rates=rates, machine=machine,
                      date=datetime.date.today().isoformat(), engine=engine_fingerprint(), load=round(load, 2),
                      notes=notes)
    path = calibration_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(asdict(cal), indent=1))
    os.replace(tmp, path)
    return cal


def expected_extractions(cfg: RunConfig) -> int:
    """Extractions the run is expected to make, by the paper's regimes (module docstring)."""
    n0 = cfg.n0
    n = n0 if cfg.theta < PAPER_LOWER_CRITICAL_ANGLE else paper_n_c(n0)
    if cfg.max_extractions is not None:
        n = min(n, cfg.max_extractions)
    return n


def adaptive_quiet_interval(cfg: RunConfig) -> float:
    """Mean simulated length [s] of a quiet adaptive interval at cfg's N0 and criterion
    (``ADAPTIVE_QUIET``, interpolated in log N0, held outside the measured sizes)."""
    table = ADAPTIVE_QUIET.get((cfg.rest_speed, cfg.rest_min_time, cfg.rest_window), ADAPTIVE_QUIET[DEFAULT_CRITERION])
    measured = interpolate_log_n0(table, cfg.n0)
    earliest = max(cfg.rest_min_time, cfg.rest_check_every + cfg.rest_window)
    return min(cfg.interval, max(measured, earliest))


def stage_particle_steps(cfg: RunConfig) -> float:
    return cfg.stage_time / cfg.dt * cfg.n0


# What a done run did, as its point's other seeds are costed: (regime, extractions), or (regime,
# extractions, simulated seconds of its extraction intervals) when that was recorded
Outcome = tuple[str, int] | tuple[str, int, float]


def run_particle_steps(cfg: RunConfig, outcome: Outcome | None = None) -> float:
    """Expected particle-steps of one run, its stages included (with sleeping spheres: as many plain
    particle-steps as cost the same wall time). ``outcome``: (regime, extractions[, simulated
    seconds of the extraction intervals]) the run is known to make (another seed's of its point,
    ``known_outcomes``); None: the paper's regimes predict it."""
    n0 = cfg.n0
    measured = None  # the simulated seconds of the extraction intervals, if a done run says
    if outcome is None:
        n = expected_extractions(cfg)
        # an avalanche is expected unless below the lower critical angle or max_extractions stops it first
        triggered = cfg.theta >= PAPER_LOWER_CRITICAL_ANGLE and n == paper_n_c(n0)
        below = cfg.theta < PAPER_LOWER_CRITICAL_ANGLE  # no avalanche expected
    else:
        regime, n = outcome[0], outcome[1]
        capped = cfg.max_extractions is not None and int(n) > cfg.max_extractions
        n = min(int(n), cfg.max_extractions) if cfg.max_extractions is not None else int(n)
        triggered = regime == "triggered"
        below = regime == "none"
        if len(outcome) > 2 and outcome[2] is not None and math.isfinite(outcome[2]) and n > 0 and not capped:
            measured = max(0.0, float(outcome[2]))
    sphere_intervals = n * n0 - 0.5 * n * (n + 1)  # sum over k = 1..n of N0 - k
    if measured is not None:  # the done run's own mean interval, its avalanche's and migrations included
        extraction = measured / n / cfg.dt * sphere_intervals
    else:
        per = adaptive_quiet_interval(cfg) if cfg.adaptive_interval else cfg.interval
        if cfg.adaptive_interval and below:  # piles that do not avalanche are seldom quiet (measured)
            per = min(cfg.interval, max(per, NO_AVALANCHE_INTERVAL))
        extraction = per / cfg.dt * sphere_intervals
        if cfg.adaptive_interval and triggered:  # the avalanche's interval runs to the cap
            extraction += (cfg.interval - per) / cfg.dt * (n0 - n)
        if below and n == n0:  # run to its end: migrations empty it a little sooner (measured)
            extraction *= NO_AVALANCHE_EMPTYING
    if cfg.sleeping:  # in plain-step equivalents: what the calibration's rate prices
        extraction *= interpolate_log_n0(SLEEPING_WALL_NO_AVALANCHE if below else SLEEPING_WALL, n0)
    return stage_particle_steps(cfg) + extraction


# What the done runs of a point did: initial-state key -> [Outcome, ...] (known_outcomes)
Outcomes = dict[str, list[Outcome]]


def extraction_time(cfg: RunConfig, sim_time) -> float | None:
    """The simulated seconds a run spent in its extraction intervals: its ``sim_time`` (which counts
    the stages, stored or not) less the stages'; None if unknown."""
    if sim_time is None or not math.isfinite(sim_time):
        return None
    return max(0.0, float(sim_time) - cfg.stage_time)


def known_outcomes(rows) -> Outcomes:
    """The outcomes of done runs, by point: ``rows`` are (config, regime, extractions) or (config,
    regime, extractions, sim_time [s]) of done runs (a catalog's). The seeds of a point start from
    the same initial state, so an instant avalanche is every seed's, and a point that kept every
    sphere for one seed mostly does for the others; with sim_time, its mean interval is theirs too."""
    from ..protocol.initial_states import initial_state_key

    out: Outcomes = {}
    for cfg, regime, n, *more in rows:
        if regime in ("none", "triggered", "instant") and n is not None and n == n:  # n == n: not NaN
            seconds = extraction_time(cfg, more[0]) if more else None
            outcome = (regime, int(n)) if seconds is None or int(n) == 0 else (regime, int(n), seconds)
            out.setdefault(initial_state_key(cfg), []).append(outcome)
    return out


def catalog_outcomes(catalog) -> Outcomes:
    """``known_outcomes`` of a sweep catalog's done runs (``sweeps.catalog.Catalog``)."""
    rows = []
    for h in catalog.hashes(status="done"):
        row = catalog.row(h)
        rows.append((catalog.config(h), row.get("regime"), row.get("n_extractions"), row.get("sim_time")))
    return known_outcomes(rows)


def run_seconds(cfg: RunConfig, calibration: Calibration | None = None, outcomes: Outcomes | None = None) -> float:
    """Estimated wall time [s] of one run on one core, its stages computed: the mean cost of the
    outcomes its point's done runs had, if ``outcomes`` knows any, else by the paper's regimes."""
    from ..protocol.initial_states import initial_state_key

    cal = calibration or load_calibration()
    known = outcomes.get(initial_state_key(cfg)) if outcomes else None
    if known:
        return sum(run_particle_steps(cfg, o) for o in known) / len(known) / cal.rate(cfg.n0)
    return run_particle_steps(cfg) / cal.rate(cfg.n0)


def stage_seconds(cfg: RunConfig, calibration: Calibration | None = None) -> float:
    """Estimated wall time [s] of the stages (settle, shake, rest) on one core."""
    cal = calibration or load_calibration()
    return stage_particle_steps(cfg) / cal.rate(cfg.n0)


def run_estimates(runs, calibration: Calibration | None = None, stored=(), outcomes: Outcomes | None = None
                  ) -> list[float]:
    """Estimated one-core wall time [s] of each of ``runs``, in order: the stages are paid by the
    first run of each initial state not in ``stored`` (keys), the others start from them; a point
    with done runs in ``outcomes`` is costed by what they did (``run_seconds``)."""
    from ..protocol.initial_states import initial_state_key

    cal = calibration or load_calibration()
    computed = set(stored)
    out = []
    for c in runs:
        key = initial_state_key(c)
        out.append(run_seconds(c, cal, outcomes) - (stage_seconds(c, cal) if key in computed else 0.0))
        computed.add(key)
    return out


def sweep_seconds(runs, calibration: Calibration | None = None, stored=(), outcomes: Outcomes | None = None) -> float:
    """Estimated one-core wall time [s] of ``runs``, the stages of each initial state computed once
    (not at all for the keys in ``stored``)."""
    return sum(run_estimates(runs, calibration, stored, outcomes))


def human(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
