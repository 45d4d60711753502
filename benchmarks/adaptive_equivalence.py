"""Is the adaptive interval the same physics as the paper's fixed 3 s? And how much faster is it?

Runs the paper's fixed interval and one or more adaptive variants for the same seeds (the same seed
draws the same extraction order while the same spheres are inside) at one or more points (scale, θ,
μ), and compares each variant's distributions with the fixed one's: n_c, z_c, z_0, n_s and r_m
(means with standard errors, a two-sample permutation test on the means, a Kolmogorov-Smirnov
statistic with its permutation p-value, the paired per-seed differences with a sign-flip
permutation test) and the regime fractions.
Speed-up = sum of fixed times / sum of the variant's, in simulated and in wall time, and in
integrated sphere-steps (what sleeping spheres save). ``--baseline`` compares against another
variant than the fixed interval: sleeping spheres against the adaptive interval without them,

    python benchmarks/adaptive_equivalence.py --runs 1:30 2:10 3:10 --workers 2 --baseline adaptive \
        --variant sleeping:sleeping=true --out benchmarks/results/sleeping.json

Every run of a point starts from one shared initial state (``--initial-states``; the same bits as
computing the stages, ``protocol/initial_states.py``), computed once per point before the seeds.
Each run's per-extraction z_mean, t, r and extracted sphere are kept, so that a difference can be
traced to the extraction where the two runs part.

    python benchmarks/adaptive_equivalence.py --runs 1:30 2:10 --theta 20 --out benchmarks/results/adaptive.json
    python benchmarks/adaptive_equivalence.py --runs 3:10 --workers 2 \\
        --variant tight:rest_speed=1e-5,rest_kinetic_energy=1e-14 --out benchmarks/results/adaptive_s3_10.json
    python benchmarks/adaptive_equivalence.py --runs 1:20 --theta 16 18 28 30 --out benchmarks/results/boundary_s1.json

Results are appended to ``OUT.jsonl`` as each run finishes, so an interrupted study resumes.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.protocol.experiment import run_experiment  # noqa: E402
from tiltdem.protocol.initial_states import InitialStates  # noqa: E402

KEYS = ("n_c", "z_c", "z0", "n_s", "r_m", "regime", "sim_time", "wall_time", "n_extractions", "stopped_by")
COMPARED = ("n_c", "z_c", "z0", "n_s", "r_m")
MU_DEFAULT = RunConfig.model_fields["mu"].default


def parse_fields(text: str) -> dict:
    """``a=1,b=x`` -> {"a": 1, "b": "x"} (numbers, booleans and JSON parsed)."""
    out = {}
    for item in filter(None, text.split(",")):
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def run_config(scale: int, seed: int, theta: float, mu: float, fields: dict) -> RunConfig:
    return RunConfig.build(scale=scale, seed=seed, theta=theta, mu=mu, **fields)


def one_run(scale: int, seed: int, theta: float, mu: float, variant: str, fields: dict, states: str) -> dict:
    cfg = run_config(scale, seed, theta, mu, fields)
    res = run_experiment(cfg, initial_state=InitialStates(states))  # no run folder: only the summaries
    s = {k: res.summary.get(k) for k in KEYS}  # wall_time: the run's, without compiling
    s.update(scale=scale, seed=seed, theta=theta, mu=mu, variant=variant,
             protocol=cfg.protocol_label(), fields=fields)
    s["rows"] = {"n": [r["n"] for r in res.rows], "t": [r["t"] for r in res.rows],
                 "z": [round(r["z_mean"], 6) for r in res.rows], "r": [round(r["r"], 6) for r in res.rows],
                 "id": [r["extracted_id"] for r in res.rows], "step": [r["step"] for r in res.rows],
                 "sphere_steps": [r["sphere_steps"] for r in res.rows], "N_active": [r["N_active"] for r in res.rows],
                 "N_asleep": [r["N_asleep"] for r in res.rows]}
    # the extractions' integrated sphere-steps (the stages, shared, left out)
    s["sphere_steps"] = res.rows[-1]["sphere_steps"] - res.rows[0]["sphere_steps"] if res.rows else None
    return s


def stages_only(scale: int, theta: float, mu: float, fields: dict, states: str) -> float:
    """Compute (or find) the point's initial state: a run stopped after the stages [wall s]."""
    t0 = time.perf_counter()
    run_experiment(run_config(scale, 1, theta, mu, {**fields, "max_extractions": 0}),
                   initial_state=InitialStates(states))
    return time.perf_counter() - t0


def permutation_tests(a: np.ndarray, b: np.ndarray, rounds: int = 20000, seed: int = 0) -> tuple[float, float, float]:
    """(p of |mean difference|, KS statistic, p of KS) under random relabelling of the pooled values."""
    rng = np.random.default_rng(seed)
    pooled = np.concatenate([a, b])
    na = len(a)

    def ks(x, y):
        grid = np.sort(np.concatenate([x, y]))
        fx = np.searchsorted(np.sort(x), grid, side="right") / len(x)
        fy = np.searchsorted(np.sort(y), grid, side="right") / len(y)
        return float(np.abs(fx - fy).max())

    d_obs = abs(a.mean() - b.mean())
    ks_obs = ks(a, b)
    hits_d = hits_ks = 0
    for _ in range(rounds):
        p = rng.permutation(pooled)
        x, y = p[:na], p[na:]
        hits_d += abs(x.mean() - y.mean()) >= d_obs - 1e-12
        hits_ks += ks(x, y) >= ks_obs - 1e-12
    return (hits_d + 1) / (rounds + 1), ks_obs, (hits_ks + 1) / (rounds + 1)


def paired_test(diff: np.ndarray, rounds: int = 20000, seed: int = 0) -> float:
    """p of |mean paired difference| under random sign flips of the per-seed differences (the
    paired test: each seed is its own control, which the two-sample tests ignore)."""
    rng = np.random.default_rng(seed)
    d_obs = abs(diff.mean())
    if d_obs == 0:
        return 1.0
    signs = rng.choice([-1.0, 1.0], size=(rounds, len(diff)))
    hits = int((np.abs((signs * diff).mean(axis=1)) >= d_obs - 1e-12).sum())
    return (hits + 1) / (rounds + 1)


def _finite(value) -> bool:
    return value is not None and math.isfinite(value)


def variant_of(row: dict) -> str:
    return row["variant"] if "variant" in row else row["protocol"]  # rows of the first studies had no variant


def point_of(row: dict) -> tuple:
    return row["scale"], row["theta"], row.get("mu", MU_DEFAULT)


def parting(f: dict, a: dict) -> int | None:
    """The first extraction whose sphere or z_mean (to 1e-3) differs between two runs of a seed."""
    rf, ra = f.get("rows"), a.get("rows")
    if not rf or not ra:
        return None
    for k in range(min(len(rf["n"]), len(ra["n"]))):
        if rf["id"][k] != ra["id"][k] or abs(rf["z"][k] - ra["z"][k]) > 1e-3:
            return rf["n"][k]
    return None


def summarise(rows: list[dict], baseline: str = "fixed") -> str:
    """The report: per point, every variant against ``baseline``."""
    lines = []
    se = lambda x: x.std(ddof=1) / math.sqrt(len(x)) if len(x) > 1 else math.nan  # noqa: E731
    for point in sorted({point_of(r) for r in rows}):
        scale, theta, mu = point
        here = [r for r in rows if point_of(r) == point]
        fx = {r["seed"]: r for r in here if variant_of(r) == baseline}
        if not fx:
            lines.append(f"\n## s = {scale}, θ = {theta:g}°, μ = {mu:g}: no runs of the baseline {baseline!r} "
                         f"(variants here: {sorted({variant_of(r) for r in here})})")
            continue
        for variant in sorted({variant_of(r) for r in here} - {baseline}):
            ad = {r["seed"]: r for r in here if variant_of(r) == variant}
            seeds = sorted(set(fx) & set(ad))
            if not seeds:
                continue
            fields = next(iter(ad.values())).get("fields")
            wall_f = sum(fx[s]["wall_time"] for s in seeds)
            wall_a = sum(ad[s]["wall_time"] for s in seeds)
            sim_f = sum(fx[s]["sim_time"] for s in seeds)
            sim_a = sum(ad[s]["sim_time"] for s in seeds)
            lines.append(f"\n## s = {scale} (N0 = {RunConfig.build(scale=scale).n0}), θ = {theta:g}°, μ = {mu:g}: "
                         f"{baseline} vs {variant}{f' {fields}' if fields else ''}, {len(seeds)} seeds")
            lines.append(f"time: {baseline} {wall_f:.0f} s, {variant} {wall_a:.0f} s wall: {wall_f / wall_a:.2f}x "
                         f"(simulated {sim_f:.0f} s vs {sim_a:.0f} s: {sim_f / sim_a:.2f}x)")
            if all(fx[s].get("sphere_steps") and ad[s].get("sphere_steps") for s in seeds):
                ss_f = sum(fx[s]["sphere_steps"] for s in seeds)
                ss_a = sum(ad[s]["sphere_steps"] for s in seeds)
                lines.append(f"integrated sphere-steps of the extractions: {baseline} {ss_f:.3g}, {variant} {ss_a:.3g}: "
                             f"{ss_f / ss_a:.2f}x; {variant}'s awake fraction {awake_fraction([ad[s] for s in seeds])}")
            reg_f = [str(fx[s]["regime"]) for s in seeds]
            reg_a = [str(ad[s]["regime"]) for s in seeds]
            lines.append(f"regimes: {baseline} {dict((k, reg_f.count(k)) for k in sorted(set(reg_f)))}, "
                         f"{variant} {dict((k, reg_a.count(k)) for k in sorted(set(reg_a)))}")
            parts = [parting(fx[s], ad[s]) for s in seeds]
            if any(p is not None for p in parts) or all("rows" in fx[s] for s in seeds):
                lines.append("first extraction where the two runs part (sphere or z_mean to 1e-3), per seed: "
                             + ", ".join(f"{s}: {'never' if p is None else p}" for s, p in zip(seeds, parts)))
            lines.append(f"| quantity | {baseline} mean ± s.e. | {variant} mean ± s.e. | p (means) | KS | p (KS) "
                         "| paired diff ± s.e. | p (paired) | same value |")
            lines.append("|---|---|---|---|---|---|---|---|---|")
            for key in COMPARED:
                both = [s for s in seeds if _finite(fx[s].get(key)) and _finite(ad[s].get(key))]
                a = np.array([fx[s][key] for s in both], float)
                b = np.array([ad[s][key] for s in both], float)
                if len(both) < 2:
                    lines.append(f"| {key} | - | - | - | - | - | - | - | {len(both)} runs with a value |")
                    continue
                if np.allclose(a, b):
                    p_m, ks, p_ks = 1.0, 0.0, 1.0
                else:
                    p_m, ks, p_ks = permutation_tests(a, b)
                diff = b - a
                same = int(np.sum(np.isclose(a, b)))
                lines.append(f"| {key} | {a.mean():.3f} ± {se(a):.3f} | {b.mean():.3f} ± {se(b):.3f} | {p_m:.3f} | "
                             f"{ks:.2f} | {p_ks:.3f} | {diff.mean():+.3f} ± {se(diff):.3f} | {paired_test(diff):.3f} | "
                             f"{same}/{len(both)} |")
    return "\n".join(lines)


def awake_fraction(runs: list[dict]) -> str:
    """The integrated sphere-steps of the extraction intervals over (active spheres x steps): the
    mean over all intervals, and its quartiles."""
    fractions = []
    for r in runs:
        rows = r["rows"]
        for k in range(1, len(rows["n"])):
            steps = rows["step"][k] - rows["step"][k - 1]
            if steps > 0:
                fractions.append((rows["sphere_steps"][k] - rows["sphere_steps"][k - 1]) / (steps * rows["N_active"][k - 1]))
    if not fractions:
        return "-"
    q = np.percentile(fractions, [25, 50, 75])
    return f"{np.mean(fractions):.2f} (quartiles {q[0]:.2f}, {q[1]:.2f}, {q[2]:.2f}; {len(fractions)} intervals)"


def read_rows(path) -> list[dict]:
    """The results of a study's ``.jsonl`` log, one dict per run."""
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", default=["1:30", "2:10"],
                    help="scale:count (seeds 1..count) or scale:first-last (default 1:30 2:10)")
    ap.add_argument("--theta", type=float, nargs="+", default=[20.0], help="tilt angles [deg] (default 20)")
    ap.add_argument("--mu", type=float, nargs="+", default=[MU_DEFAULT], help=f"frictions (default {MU_DEFAULT})")
    ap.add_argument("--set", nargs="*", default=[],
                    help="RunConfig fields of the default adaptive variant, name=value (e.g. rest_min_time=0.3)")
    ap.add_argument("--variant", action="append", default=[],
                    help="another adaptive variant, NAME:field=value,field=value (e.g. tight:rest_speed=1e-5)")
    ap.add_argument("--no-default-variant", action="store_true", help="run no 'adaptive' variant (only --variant ones)")
    ap.add_argument("--merge", nargs="*", default=[], help="other .jsonl result files to include in the report")
    ap.add_argument("--reuse-fixed", nargs="*", default=[],
                    help="earlier .jsonl results whose fixed-interval runs are reused (the fixed protocol does not "
                         "read the rest_* criteria, so a study of another criterion needs only new adaptive runs)")
    ap.add_argument("--workers", type=int, default=1, help="runs at once, one process each (default 1)")
    ap.add_argument("--initial-states", default=None,
                    help="folder of the shared initial states (default: OUT's name + .initial-states/)")
    ap.add_argument("--baseline", default="fixed",
                    help="the variant the others are compared with (default fixed; 'adaptive': the default adaptive "
                         "variant, without the fixed runs)")
    ap.add_argument("--out", default="benchmarks/results/adaptive_equivalence.json")
    args = ap.parse_args(argv)
    variants = {} if args.baseline != "fixed" else {"fixed": {"adaptive_interval": False}}
    if not args.no_default_variant:  # named after its --set fields, so that studies of two criteria never mix
        name = "adaptive" + (f"({','.join(args.set)})" if args.set else "")
        variants[name] = {"adaptive_interval": True, **parse_fields(",".join(args.set))}
    for text in args.variant:
        name, _, fields = text.partition(":")
        variants[name] = {"adaptive_interval": True, **parse_fields(fields)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    states = args.initial_states or str(out.with_suffix(".initial-states"))
    log = out.with_suffix(".jsonl")
    rows = read_rows(log) if log.exists() else []
    for other in args.merge:
        rows += read_rows(other)
    for other in args.reuse_fixed:
        rows += [r for r in read_rows(other) if variant_of(r) == "fixed"]
    done = {(point_of(r), r["seed"], variant_of(r)) for r in rows}
    plan = []
    for item in args.runs:  # "scale:count" (seeds 1..count) or "scale:first-last"
        scale_text, seeds_text = item.split(":")
        scale = int(scale_text)
        first, last = (int(x) for x in seeds_text.split("-")) if "-" in seeds_text else (1, int(seeds_text))
        for theta in args.theta:
            for mu in args.mu:
                for seed in range(first, last + 1):
                    for name, fields in variants.items():  # fixed and variants alternate per seed
                        plan.append(((scale, theta, mu), seed, name, fields))
    todo = [p for p in plan if (p[0], p[1], p[2]) not in done]
    print(f"{len(plan)} runs, {len(plan) - len(todo)} already done; initial states in {states}", flush=True)
    points = sorted({p[0] for p in todo})
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no forked Numba or thread state
    with ProcessPoolExecutor(max_workers=max(1, args.workers), mp_context=ctx) as pool:
        for point, wall in zip(points, pool.map(stages_only, *zip(*[(*p, {}, states) for p in points]))):
            print(f"initial state s={point[0]} θ={point[1]:g} μ={point[2]:g}: {wall:.1f} s", flush=True)
        futures = {pool.submit(one_run, point[0], seed, point[1], point[2], name, fields, states): (point, seed, name)
                   for point, seed, name, fields in todo}
        for k, fut in enumerate(as_completed(futures), 1):
            r = fut.result()
            rows.append(r)
            with open(log, "a") as f:
                f.write(json.dumps(r) + "\n")
            print(f"[{k}/{len(todo)}] s={r['scale']} θ={r['theta']:g} μ={r['mu']:g} seed={r['seed']} "
                  f"{r['variant']:>8}: n_c={r['n_c']} z_c={r['z_c']} z0={r['z0']:.4f} regime={r['regime']} "
                  f"sim={r['sim_time']:.1f} s wall={r['wall_time']:.1f} s", flush=True)
    report = summarise(rows, args.baseline)
    print(report)
    out.write_text(json.dumps({"variants": variants, "runs": rows}, indent=1))
    reused = ""
    if args.reuse_fixed:
        reused = (f"\nFixed-interval runs reused from {', '.join(args.reuse_fixed)}: measured in another sitting, so "
                  "their wall times saw another machine load; compare simulated times.\n")
    title = "Adaptive vs fixed interval" if args.baseline == "fixed" else f"Variants vs {args.baseline}"
    out.with_suffix(".md").write_text(f"# {title}\n\nvariants: {variants}\n" + reused + report + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
