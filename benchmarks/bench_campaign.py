"""The whole shipped campaign's one-core time, old path against new defaults, extrapolated from a
measured sample, lever by lever.

    python benchmarks/bench_campaign.py [--extractions 4] [--seeds 2] [--workers 1] [--out benchmarks/results/campaign.md]

The sample (fixed): every scale 1-5, theta = 12 deg (no avalanche) and 20 deg (triggered), mu = 0.7,
``--seeds`` seeds, each run stopped after ``--extractions`` extractions (a whole no-avalanche run at
2370 spheres takes hours on the old path); instant avalanches cost their stages only, which the
sample measures at every scale. Three paths, run side by side, alternating per run:

* **old**: the paper's fixed 3 s interval, every run computing its own stages;
* **new**: the adaptive interval, the stages computed once per point and shared
  (``protocol.initial_states``);
* **sleeping**: new, with sleeping spheres too: the sweep defaults (``sweeps.spec.SWEEP_DEFAULTS``).

From the sample: the measured one-core rate per N0 (particle-steps per wall second, both paths'
runs) becomes a ``sweeps.estimate.Calibration``, with which the shipped sweeps' runs are costed
(``sweeps.estimate``: stages, the interval's simulated length, the number of extractions by regime),
one lever at a time: old; + shared initial states; + the adaptive interval; + sleeping spheres
(``sweeps.estimate.SLEEPING_WALL``, from the equivalence study's whole runs); + runs shared between
sweep folders (``sweeps.reuse``: a run that several files ask for is run once, a point's stages once). The sample's own
measured times are printed beside their estimates, so the calibration can be judged.
"""

from __future__ import annotations

import argparse
import glob
import multiprocessing
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.model import PAPER_LOWER_CRITICAL_ANGLE  # noqa: E402
from tiltdem.sweeps.estimate import SLEEPING_WALL, SLEEPING_WALL_NO_AVALANCHE, Calibration, human, run_seconds, sweep_seconds  # noqa: E402
from tiltdem.sweeps.keys import run_key  # noqa: E402
from tiltdem.sweeps.spec import SWEEP_DEFAULTS, load_sweep  # noqa: E402
from tiltdem.sweeps.stages import stored_outcomes  # noqa: E402

SCALES = (1, 2, 3, 4, 5)
THETAS = (12.0, 20.0)
BAR_HOURS = 12.0


def one_run(values: dict, store: str | None) -> dict:
    """Run one config (``store``: the shared initial states, or None to compute the stages); its
    measured wall time without compiling, steps and simulated time."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from tiltdem.protocol.experiment import run_experiment
    from tiltdem.protocol.initial_states import InitialStates

    cfg = RunConfig.build(**values)
    res = run_experiment(cfg, initial_state=InitialStates(store) if store else None)
    s = res.summary
    return {"values": values, "wall": s["wall_time"], "steps": s["steps"],  # wall_time leaves compiling out
            "sim_time": s["sim_time"], "n_extractions": s["n_extractions"], "n0": cfg.n0,
            "shared": bool(store), "adaptive": cfg.adaptive_interval, "sleeping": cfg.sleeping}


def shipped_sweeps():
    """The shipped campaign: every sweep file but the demo ones, as shipped (``Sweep``s)."""
    files = sorted(glob.glob(str(HERE.parent / "sweeps" / "*.toml")))
    return [load_sweep(f) for f in files if not Path(f).stem.startswith(("quick", "fig2b-small"))]


def known_instant(sweeps) -> tuple[dict, int, int]:
    """The instant avalanches the sweeps' folders have stored stages of (``tiltdem sweep FILE
    --stages-only``; ``sweeps.stages.stored_outcomes``, keyed by point): (outcomes, points with
    stored stages, points in all). A stored state serves every sweep with a point of the same stage
    fields (its key is their hash), so each folder is read for every sweep's points: fig2b's states
    tell fig2a's and fig6's points too."""
    from tiltdem.protocol.initial_states import initial_state_key
    from tiltdem.sweeps.runner import INITIAL_STATES
    from tiltdem.sweeps.stages import stored_keys

    runs = [c for sw in sweeps for c in sw.runs]
    points = {initial_state_key(c) for c in runs}
    outcomes, stored = {}, set()
    for sw in sweeps:
        folder = Path(sw.out) if Path(sw.out).is_absolute() else HERE.parent / sw.out
        outcomes.update(stored_outcomes(runs, folder / INITIAL_STATES))
        stored |= stored_keys(folder / INITIAL_STATES) & points
    return outcomes, len(stored), len(points)


def with_fields(cfg: RunConfig, **fields) -> RunConfig:
    """``cfg`` with ``fields`` changed, validated."""
    return RunConfig.build(**{**cfg.model_dump(), **fields})


def as_old(cfg: RunConfig) -> RunConfig:
    return with_fields(cfg, adaptive_interval=False, sleeping=False)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--extractions", type=int, default=4, help="extractions per sample run (default 4)")
    ap.add_argument("--seeds", type=int, default=2, help="seeds per sample point (default 2)")
    ap.add_argument("--scales", type=int, nargs="+", default=list(SCALES))
    ap.add_argument("--workers", type=int, default=1, help="sample runs at once (default 1: one core each)")
    ap.add_argument("--out", default=None, help="also write the report here (Markdown)")
    ap.add_argument("--rates", default=None,
                    help="N0:M,N0:M,... measured rates [M particle-steps/s] of an earlier sample: skip the sample "
                         "and only extrapolate the shipped campaign with them (e.g. after sweeps.estimate changed)")
    args = ap.parse_args(argv)
    if args.rates:
        rates = {int(k): float(v) * 1e6 for k, v in (item.split(":") for item in args.rates.split(","))}
        cal = Calibration(rates=rates, machine="the rates given", date=time.strftime("%Y-%m-%d"), source="measured")
        return emit(extrapolate(cal), args.out)

    store = tempfile.mkdtemp(prefix="tiltdem-campaign-states-")
    jobs = []  # alternating old and new per run, so that machine load hits both alike
    for scale in args.scales:
        for theta in THETAS:
            for seed in range(1, args.seeds + 1):
                base = {"scale": scale, "theta": theta, "seed": seed, "max_extractions": args.extractions}
                jobs.append(({**base, "adaptive_interval": False}, None))
                jobs.append(({**base, "adaptive_interval": True}, store))
                jobs.append(({**base, **SWEEP_DEFAULTS}, store))
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
        # the new path's stages, once per point, before its seeds (as a sweep orders them)
        firsts = [(v, s) for v, s in jobs if s and v["seed"] == 1 and not v.get("sleeping")]
        stage_rows = list(pool.map(one_run, *zip(*[({**v, "max_extractions": 0}, s) for v, s in firsts])))
        rows = list(pool.map(one_run, *zip(*jobs)))
    elapsed = time.perf_counter() - t0

    lines = [f"# Campaign benchmark ({time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, "
             f"load {os.getloadavg()[0]:.1f} at the end; sample took {human(elapsed)} on {args.workers} worker(s))", ""]
    lines.append(f"Sample: scales {args.scales}, theta {list(THETAS)} deg, {args.seeds} seed(s), "
                 f"{args.extractions} extractions each; new path = the adaptive interval + shared initial states; "
                 f"sleeping = the sweep defaults {SWEEP_DEFAULTS}.")
    lines.append("")
    lines.append("| N0 | old: wall [s] | new: wall [s] (stages once per point) | old/new | new + sleeping: wall [s] "
                 "| new/sleeping (extractions) | rate [M particle-steps/s] |")
    lines.append("|---|---|---|---|---|---|---|")
    rates = {}
    for scale in args.scales:
        n0 = RunConfig.build(scale=scale).n0
        old = [r for r in rows if r["n0"] == n0 and not r["shared"]]
        new = [r for r in rows if r["n0"] == n0 and r["shared"] and not r["sleeping"]]
        sleepy = [r for r in rows if r["n0"] == n0 and r["sleeping"]]
        stages = [r for r in stage_rows if r["n0"] == n0]
        w_old = sum(r["wall"] for r in old)
        w_new = sum(r["wall"] for r in new) + sum(r["wall"] for r in stages)
        w_sleepy = sum(r["wall"] for r in sleepy)  # from the stored stages: the extractions alone
        # the rate from the runs that computed every step they count (a shared run's steps include
        # the stored stages' steps, which it did not compute)
        every = old + stages
        rates[n0] = sum(r["steps"] * r["n0"] for r in every) / sum(r["wall"] for r in every)
        w_extr = sum(r["wall"] for r in new)
        lines.append(f"| {n0} | {w_old:.1f} | {w_new:.1f} | {w_old / w_new:.2f}x | {w_sleepy:.1f} | "
                     f"{w_extr / w_sleepy:.2f}x | {rates[n0] / 1e6:.2f} |")
    cal = Calibration(rates=rates, machine=f"this machine, {os.cpu_count()} cores", date=time.strftime("%Y-%m-%d"),
                      source="measured")
    est_old = sum(run_seconds(RunConfig.build(**r["values"]), cal) for r in rows if not r["shared"])
    meas_old = sum(r["wall"] for r in rows if not r["shared"])
    sample_new = [RunConfig.build(**r["values"]) for r in rows if r["shared"] and not r["sleeping"]]
    est_new = sweep_seconds(sample_new, cal)
    meas_new = sum(r["wall"] for r in rows if r["shared"] and not r["sleeping"]) + sum(r["wall"] for r in stage_rows)
    lines.append("")
    lines.append(f"The sample against its estimate (this calibration): old path estimated {est_old:.0f} s, measured "
                 f"{meas_old:.0f} s (x{meas_old / est_old:.2f}); new path estimated {est_new:.0f} s, measured "
                 f"{meas_new:.0f} s (x{meas_new / est_new:.2f}). The estimate takes the adaptive interval's whole-run "
                 "mean length (about 0.9 s), longer than these first intervals (0.3-0.5 s in the studies), and counts "
                 "no fixed cost per run (reading or storing the initial state), which weighs most in such short runs.")

    return emit(lines + extrapolate(cal), args.out)


def emit(lines: list[str], out: str | None) -> int:
    """Print the report, and write it to ``out`` too (Markdown); the exit status."""
    report = "\n".join(lines)
    print(report)
    if out:
        Path(out).write_text(report + "\n")
    return 0


def extrapolate(cal: Calibration) -> list[str]:
    """The shipped campaign's one-core hours with ``cal``, lever by lever (report lines)."""
    lines = []
    shipped = shipped_sweeps()
    sweeps = [sw.runs for sw in shipped]  # the runs, one list per file
    everything = [c for runs in sweeps for c in runs]
    old = sum(run_seconds(as_old(c), cal) for c in everything) / 3600
    shared = sum(sweep_seconds([as_old(c) for c in runs], cal) for runs in sweeps) / 3600
    adaptive = sum(sweep_seconds([with_fields(c, sleeping=False) for c in runs], cal) for runs in sweeps) / 3600
    # the shipped runs as loaded: sweep defaults applied (the file's own settings win)
    sleeping = sum(sweep_seconds(runs, cal) for runs in sweeps) / 3600
    lines.append("")
    lines.append(f"## The shipped campaign ({len(everything)} runs in {len(sweeps)} sweep files), one core, "
                 f"extrapolated with the sample's rates")
    lines.append("")
    lines.append("| path | one-core hours | gain of this lever | gain so far |")
    lines.append("|---|---|---|---|")
    lines.append(f"| old: fixed 3 s, stages per run | {old:.1f} | - | 1x |")
    lines.append(f"| + shared initial states | {shared:.1f} | {old / shared:.2f}x | {old / shared:.2f}x |")
    lines.append(f"| + the adaptive interval | {adaptive:.1f} | {shared / adaptive:.2f}x | {old / adaptive:.2f}x |")
    lines.append(f"| + sleeping spheres (the sweep defaults) | {sleeping:.1f} | {adaptive / sleeping:.2f}x | "
                 f"{old / sleeping:.2f}x |")
    # sweeps.reuse: a run that several files ask for is run once, and a point's stages computed once
    distinct = list({run_key(c): c for c in everything}.values())
    shared_runs = sweep_seconds(distinct, cal) / 3600
    lines.append(f"| + runs shared between sweep folders ({len(everything) - len(distinct)} of the {len(everything)} "
                 f"runs are another file's too) | {shared_runs:.1f} | {sleeping / shared_runs:.2f}x | "
                 f"{old / shared_runs:.2f}x |")
    lines.append("")
    verdict = "met" if shared_runs <= BAR_HOURS else "not met"
    lines.append(f"Bar: {BAR_HOURS:g} one-core hours. The sweep defaults give {shared_runs:.1f} h: the bar is {verdict} "
                 f"({sleeping:.1f} h with every file's runs made in its own folder; the adaptive interval alone "
                 f"{adaptive:.1f} h).")
    no_av = [c for c in distinct if c.theta < PAPER_LOWER_CRITICAL_ANGLE]
    share = sum(run_seconds(c, cal) for c in no_av) / 3600  # as loaded: the sweep defaults
    lines.append(f"Of the new total, the {len(no_av)} runs expected not to avalanche (theta < "
                 f"{PAPER_LOWER_CRITICAL_ANGLE:g} deg: every sphere extracted) are {share:.1f} h, their stages included.")
    instant, n_stored, n_points = known_instant(shipped)
    if n_stored:
        known = sweep_seconds(distinct, cal, outcomes=instant) / 3600
        known_adaptive = sweep_seconds([with_fields(c, sleeping=False) for c in distinct], cal, outcomes=instant) / 3600
        apart = sum(sweep_seconds(runs, cal, outcomes=instant) for runs in sweeps) / 3600
        lines.append(f"Knowing the instant points: the stages of {n_stored} of the campaign's {n_points} points are "
                     f"stored in the sweep folders (`tiltdem sweep FILE --stages-only`), {len(instant)} of them "
                     f"instant avalanches, whose runs cost only their stages: the sweep defaults {known:.1f} h "
                     f"({apart:.1f} h with every file's runs made in its own folder), the adaptive interval alone "
                     f"{known_adaptive:.1f} h.")
    lines.append(f"Sleeping is costed with sweeps.estimate.SLEEPING_WALL = {SLEEPING_WALL} and, below "
                 f"{PAPER_LOWER_CRITICAL_ANGLE:g} deg, SLEEPING_WALL_NO_AVALANCHE = {SLEEPING_WALL_NO_AVALANCHE} "
                 "(whole runs; short sample runs, whose intervals are mostly the ringing every extraction wakes, gain less).")
    return lines


if __name__ == "__main__":
    sys.exit(main())
