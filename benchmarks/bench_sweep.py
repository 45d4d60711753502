"""Sweep throughput: runs per hour with 1 and 2 Dask workers, and the Dask layer's overhead against
calling the same runs in a plain loop, measured side by side in one process.

    python benchmarks/bench_sweep.py [--runs 8] [--interval 1.0] [--extractions 5]

The fixed sweep: 90-sphere runs (scale 1) at theta = 20 and 25 deg, seeds 1.., the default stages
(settle 1 s, shake 2 s, rest 1 s) then ``--extractions`` extractions ``--interval`` s apart. Each
variant writes its own sweep folder in a temporary directory, so every variant does all the runs.

* plain loop: ``execute_run`` (the worker's function: the ordinary run into an atomic folder) called
  in a loop in this process, Numba already loaded;
* Dask, cold: ``run_sweep(workers=k)``, everything included (cluster start, each worker loading the
  Numba kernels from the on-disk cache, the catalog);
* Dask, warm: ``run_sweep(client=...)`` on a cluster already started and warmed up: the layer's
  own cost per run (submission, scheduling, results, catalog writes, the 0.5 s polling).
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path


def sweep_dict(n_runs: int, interval: float, extractions: int) -> dict:
    seeds = list(range(1, (n_runs + 1) // 2 + 1))
    return {"sweep": {"name": "bench", "seeds": seeds},
            "base": {"scale": 1, "interval": interval, "max_extractions": extractions, "adaptive_interval": False},
            "grid": {"theta": [20.0, 25.0]}}


def warm_task() -> float:
    """Load tiltdem and its Numba kernels in a worker (a tiny run), return the seconds it took."""
    t0 = time.perf_counter()
    from tiltdem.config import RunConfig
    from tiltdem.protocol.experiment import run_experiment

    run_experiment(RunConfig.build(scale=1, settle_time=0.05, shake_time=0.0, rest_time=0.0, interval=0.05,
                                   max_extractions=1))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--interval", type=float, default=1.0)
    ap.add_argument("--extractions", type=int, default=5)
    ap.add_argument("--max-workers", type=int, default=2)
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    from tiltdem.sweeps import parse_sweep, run_sweep
    from tiltdem.sweeps.keys import run_key
    from tiltdem.sweeps.runner import execute_run
    from tiltdem.sweeps.sweep import WORKER_ENV

    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    data = sweep_dict(args.runs, args.interval, args.extractions)
    sweep = parse_sweep(data, out=tmp / "x")
    n = len(sweep)
    print(f"{n} runs: scale 1 (90 spheres), theta 20/25 deg, {args.extractions} extractions {args.interval:g} s apart; "
          f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    quiet = {"progress": False, "log": lambda m: None, "reuse": False}  # each folder runs its own runs (no copies)
    rows = []

    warm_task()  # Numba into this process
    plain_dir = tmp / "plain" / "runs"
    plain_dir.mkdir(parents=True)
    t0 = time.perf_counter()
    wall = 0.0
    for cfg in sweep.runs:
        res = execute_run(cfg.model_dump_json(), str(plain_dir), run_key(cfg))
        wall += res["summary"]["wall_time"]
    t_plain = time.perf_counter() - t0
    rows.append(("plain loop, 1 process", t_plain))
    print(f"  plain loop: {t_plain:.1f} s (runs' own wall time {wall:.1f} s)")

    for k in range(1, args.max_workers + 1):
        t0 = time.perf_counter()
        run_sweep(parse_sweep(data, out=tmp / f"cold{k}"), workers=k, **quiet)
        t_cold = time.perf_counter() - t0
        rows.append((f"Dask, {k} worker(s), cold", t_cold))
        print(f"  Dask {k} worker(s), cold: {t_cold:.1f} s")
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True, env=dict(WORKER_ENV),
                               dashboard_address=":0", silence_logs=logging.CRITICAL)
        client = Client(cluster)
        client.run(warm_task)
        t_start = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_sweep(parse_sweep(data, out=tmp / f"warm{k}"), client=client, **quiet)
        t_warm = time.perf_counter() - t0
        client.close()
        cluster.close()
        rows.append((f"Dask, {k} worker(s), warm", t_warm))
        print(f"  Dask {k} worker(s), warm: {t_warm:.1f} s (cluster start and warm-up {t_start:.1f} s not counted)")

    print()
    print("| variant | wall time [s] | runs per hour | vs plain loop |")
    print("|---|---:|---:|---:|")
    for name, t in rows:
        print(f"| {name} | {t:.1f} | {n / t * 3600:.0f} | {t / t_plain - 1:+.1%} |")
    print(f"\nDask overhead with 1 worker: {dict(rows)['Dask, 1 worker(s), warm'] / t_plain - 1:+.1%} warm, "
          f"{dict(rows)['Dask, 1 worker(s), cold'] / t_plain - 1:+.1%} cold (aim: under 5 %)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
