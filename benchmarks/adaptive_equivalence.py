"""Is the adaptive interval the same physics as the paper's fixed 3 s? And how much faster is it?

Runs both protocols for the same seeds (the same seed draws the same extraction order while the
same spheres are inside), alternating fixed and adaptive per seed so that machine load hits both
alike, and compares the distributions of n_c, z_c and z_0: means with standard errors, a two-sample
permutation test on the means and a Kolmogorov-Smirnov statistic with its permutation p-value, and
the paired per-seed differences. Wall-time speed-up = sum of fixed wall times / sum of adaptive.

    python benchmarks/adaptive_equivalence.py --runs 1:30 2:10 --theta 20 --out benchmarks/results/adaptive.json
    python benchmarks/adaptive_equivalence.py --runs 3:2 --out benchmarks/results/adaptive_s3.json

Results are appended to ``OUT.jsonl`` as each run finishes, so an interrupted study resumes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from tiltdem.config import RunConfig  # noqa: E402
from tiltdem.protocol.experiment import run_experiment  # noqa: E402

KEYS = ("n_c", "z_c", "z0", "n_s", "r_m", "regime", "sim_time", "wall_time", "n_extractions")


def one_run(scale: int, seed: int, theta: float, adaptive: bool, extra: dict) -> dict:
    cfg = RunConfig.build(scale=scale, seed=seed, theta=theta, adaptive_interval=adaptive, **extra)
    t0 = time.perf_counter()
    res = run_experiment(cfg)  # no run folder: the study keeps only the summaries
    s = {k: res.summary.get(k) for k in KEYS}
    s["wall_time"] = time.perf_counter() - t0
    s.update(scale=scale, seed=seed, theta=theta, protocol="adaptive" if adaptive else "fixed")
    return s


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


def summarise(rows: list[dict]) -> str:
    lines = []
    for scale in sorted({r["scale"] for r in rows}):
        fx = {r["seed"]: r for r in rows if r["scale"] == scale and r["protocol"] == "fixed"}
        ad = {r["seed"]: r for r in rows if r["scale"] == scale and r["protocol"] == "adaptive"}
        seeds = sorted(set(fx) & set(ad))
        if not seeds:
            continue
        wall_f = sum(fx[s]["wall_time"] for s in seeds)
        wall_a = sum(ad[s]["wall_time"] for s in seeds)
        sim_f = sum(fx[s]["sim_time"] for s in seeds)
        sim_a = sum(ad[s]["sim_time"] for s in seeds)
        lines.append(f"\n## s = {scale} (N0 = {RunConfig.build(scale=scale).n0}), {len(seeds)} seeds")
        lines.append(f"wall time: fixed {wall_f:.0f} s, adaptive {wall_a:.0f} s: speed-up {wall_f / wall_a:.2f}x "
                     f"(simulated time {sim_f:.0f} s vs {sim_a:.0f} s: {sim_f / sim_a:.2f}x)")
        reg_f = [fx[s]["regime"] for s in seeds]
        reg_a = [ad[s]["regime"] for s in seeds]
        lines.append(f"regimes: fixed {dict((k, reg_f.count(k)) for k in sorted(set(reg_f)))}, "
                     f"adaptive {dict((k, reg_a.count(k)) for k in sorted(set(reg_a)))}")
        lines.append("| quantity | fixed mean ± s.e. | adaptive mean ± s.e. | p (means) | KS | p (KS) "
                     "| paired diff ± s.e. | same value |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for key in ("n_c", "z_c", "z0"):
            both = [s for s in seeds if fx[s][key] is not None and ad[s][key] is not None]
            a = np.array([fx[s][key] for s in both], float)
            b = np.array([ad[s][key] for s in both], float)
            if len(both) < 2:
                lines.append(f"| {key} | - | - | - | - | - | - | - |")
                continue
            se = lambda x: x.std(ddof=1) / math.sqrt(len(x))  # noqa: E731
            if np.allclose(a, b):
                p_m, ks, p_ks = 1.0, 0.0, 1.0
            else:
                p_m, ks, p_ks = permutation_tests(a, b)
            diff = b - a
            same = int(np.sum(np.isclose(a, b)))
            lines.append(f"| {key} | {a.mean():.3f} ± {se(a):.3f} | {b.mean():.3f} ± {se(b):.3f} | {p_m:.3f} | {ks:.2f} | "
                         f"{p_ks:.3f} | {diff.mean():+.3f} ± {se(diff):.3f} | {same}/{len(both)} |")
    return "\n".join(lines)


def read_rows(path) -> list[dict]:
    """The results of a study's ``.jsonl`` log, one dict per run."""
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", default=["1:30", "2:10"],
                    help="scale:count (seeds 1..count) or scale:first-last (default 1:30 2:10)")
    ap.add_argument("--merge", nargs="*", default=[], help="other .jsonl result files to include in the report")
    ap.add_argument("--reuse-fixed", nargs="*", default=[],
                    help="earlier .jsonl results whose fixed-interval runs are reused (the fixed protocol does not "
                         "read the rest_* criteria, so a study of another criterion needs only new adaptive runs)")
    ap.add_argument("--theta", type=float, default=20.0)
    ap.add_argument("--set", nargs="*", default=[], help="extra RunConfig fields, name=value (e.g. rest_min_time=0.3)")
    ap.add_argument("--out", default="benchmarks/results/adaptive_equivalence.json")
    args = ap.parse_args(argv)
    extra = {}
    for item in args.set:
        k, v = item.split("=", 1)
        extra[k] = json.loads(v) if v[:1] in "0123456789-[{tf" else v
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.with_suffix(".jsonl")
    rows = read_rows(log) if log.exists() else []
    for other in args.merge:
        rows += read_rows(other)
    for other in args.reuse_fixed:
        rows += [r for r in read_rows(other) if r["protocol"] == "fixed" and r["theta"] == args.theta]
    done = {(r["scale"], r["seed"], r["protocol"]) for r in rows}
    plan = []
    for item in args.runs:  # "scale:count" (seeds 1..count) or "scale:first-last"
        scale_text, seeds_text = item.split(":")
        scale = int(scale_text)
        first, last = (int(x) for x in seeds_text.split("-")) if "-" in seeds_text else (1, int(seeds_text))
        for seed in range(first, last + 1):
            for adaptive in (False, True):
                plan.append((scale, seed, adaptive))
    todo = [p for p in plan if (p[0], p[1], "adaptive" if p[2] else "fixed") not in done]
    print(f"{len(plan)} runs, {len(plan) - len(todo)} already done", flush=True)
    for k, (scale, seed, adaptive) in enumerate(todo, 1):
        r = one_run(scale, seed, args.theta, adaptive, extra)
        rows.append(r)
        with open(log, "a") as f:
            f.write(json.dumps(r) + "\n")
        print(f"[{k}/{len(todo)}] s={scale} seed={seed} {r['protocol']:>8}: n_c={r['n_c']} z_c={r['z_c']} "
              f"z0={r['z0']:.4f} wall={r['wall_time']:.1f} s", flush=True)
    report = summarise(rows)
    print(report)
    out.write_text(json.dumps({"theta": args.theta, "extra": extra, "runs": rows}, indent=1))
    reused = ""
    if args.reuse_fixed:
        reused = (f"\nFixed-interval runs reused from {', '.join(args.reuse_fixed)}: measured in another sitting, so "
                  "their wall times saw another machine load; compare simulated times.\n")
    out.with_suffix(".md").write_text(f"# Adaptive vs fixed interval, theta = {args.theta:g} deg, extra = {extra}\n"
                                      + reused + report + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
