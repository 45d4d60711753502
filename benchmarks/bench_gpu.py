"""GPU ensembles: particle-steps per second for R replicas at N0 = 90, 846, 2370, the CPU beside it.

    python benchmarks/bench_gpu.py [--out results.json]          # on a machine with an NVIDIA GPU
    NUMBA_ENABLE_CUDASIM=1 python benchmarks/bench_gpu.py --quick # the script itself, in the simulator
    python benchmarks/bench_gpu.py --host-only                    # no GPU: what a launch costs the host

GPU time is scarce, so this is one short script that prints everything as it goes (flushed: a run
cut short keeps what it printed) and writes it all to ``--out`` (JSON) at the end:

1. **The device.** Its name, Numba's version.
2. **Correctness on the device.** One settled 846-sphere pile (90 with ``--quick``), an extraction
   and a migration in it, advanced ``--check-steps`` steps on the device and on the CPU: the largest
   differences of position [d] and force [of the largest], and whether the removals agree (the
   device's own fused multiply-adds make it differ from the CPU by rounding, not more).
3. **Throughput.** For N0 = 90, 846, 2370 and R = 1, 10, 100, 1000 identical settled replicas: the
   kernel alone (the state already on the device, timed between synchronisations) and a whole round
   as the sweeps use it (``batch.advance_round``: pack, transfer, kernel, copy back, unpack), in
   particle-steps per second; the CPU engine's serial rate on one core of the same machine beside it.
4. **The shipped campaign, extrapolated**: every shipped sweep's runs with the GPU backend's
   protocol (the adaptive interval without sleeping spheres), their particle-steps by
   ``sweeps.estimate``, each N0's runs at the measured whole-round rate of the largest R not above
   their number (at most ``sweeps.gpu.DEFAULT_REPLICAS`` together).
"""

from __future__ import annotations

import argparse
import glob
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

from tiltdem.config import RunConfig  # noqa: E402

SCALES = {90: 1, 846: 3, 2370: 5}


def say(text: str = "") -> None:
    print(text, flush=True)


def settled(scale: int, steps: int):
    """A settled monolayer of scale ``scale`` (its protocol scene, ``steps`` CPU steps after the build)."""
    from tiltdem.protocol.setup import build_scene

    cfg = RunConfig.build(scale=scale)
    scene, _ = build_scene(cfg)
    scene.run(steps=steps)
    return cfg, scene


def copies(cfg, scene, r: int) -> list:
    from tiltdem.protocol.setup import build_scene

    state = scene.state()
    out = []
    for _ in range(r):
        sc, _ = build_scene(cfg)
        sc.load_state(state)
        out.append(sc)
    return out


def check(cfg, scene, steps: int) -> dict:
    """The device against the CPU over ``steps`` steps, from ``scene`` with one sphere extracted
    (removed at once) and one column pulled out of the removal box."""
    from tiltdem.ensemble import batch as B

    ref = copies(cfg, scene, 1)[0]
    ids = ref.ids
    top = ids[len(ids) // 2 + 1]
    ref.impose_velocity([top], (0.0, 0.0, 0.5), remove_above=float(ref.positions[top, 2]) + 1e-6)
    kb = ref.params.kill_box
    ref.set_removal_box(float(ref.positions[ids[0], 0]) + 1e-9, kb[1], kb[2], kb[3])
    dev = copies(cfg, ref, 1)[0]
    t0 = time.perf_counter()
    out = B.advance([dev], [steps])
    wall = time.perf_counter() - t0
    ref.run(steps=steps)
    f = float(np.abs(ref.spheres.force).max())
    return {"steps": steps, "result": list(out[0]), "wall_s": wall,
            "pos_diff_d": float(np.abs(dev.spheres.pos - ref.spheres.pos).max() / cfg.diameter),
            "force_diff": float(np.abs(dev.spheres.force - ref.spheres.force).max() / f),
            "removals_equal": bool(np.array_equal(dev.spheres.removed_reason, ref.spheres.removed_reason)
                                   and np.array_equal(dev.spheres.removed_step, ref.spheres.removed_step)),
            "removed": int((ref.spheres.removed_reason != 0).sum())}


def cpu_rate(scene, steps: int) -> float:
    """The CPU engine's serial particle-steps per second (one core), from a copy of ``scene``."""
    sc = scene
    sc.run(steps=20)  # compiled
    t0 = time.perf_counter()
    sc.run(steps=steps)
    return steps * sc.n_spheres / (time.perf_counter() - t0)


def gpu_rates(cfg, scene, r: int, target: float, threads: int, fewest: int = 20) -> dict:
    """Kernel-alone and whole-round particle-steps per second for ``r`` replicas of ``scene``."""
    from numba import cuda

    from tiltdem.ensemble import batch as B
    from tiltdem.ensemble import kernel as K

    scenes = copies(cfg, scene, r)
    n = scene.n_spheres
    steps = int(min(4000, max(fewest, target / (n * r))))
    for sc in scenes:
        B.prepare(sc)
    t0 = time.perf_counter()
    batch = B.pack(scenes, [steps] * r)  # into fresh arrays, as an ensemble's first launch
    pack_s = time.perf_counter() - t0
    kern = K.advance_kernel()
    t0 = time.perf_counter()
    dev = [cuda.to_device(a) for a in batch.arrays()]
    cuda.synchronize()
    upload_s = time.perf_counter() - t0
    kern[r, threads](*dev)  # warm (compiled on the first size)
    cuda.synchronize()
    dev = [cuda.to_device(a) for a in batch.arrays()]
    cuda.synchronize()
    t0 = time.perf_counter()
    kern[r, threads](*dev)
    cuda.synchronize()
    kernel_s = time.perf_counter() - t0
    done = dev[-1].copy_to_host()[:, K.O_DONE]  # a replica that stopped early (a rebuild) did fewer
    launcher = B.Launcher()  # as an ensemble launches: into host buffers kept from the launch before
    B.pack(scenes, [steps] * r, launcher.buffers)
    t0 = time.perf_counter()
    out = launcher(scenes, [steps] * r, threads)
    round_s = time.perf_counter() - t0
    return {"R": r, "N0": n, "steps": steps, "all_steps_done": bool((done == steps).all()),
            "kernel_particle_steps_per_s": float(done.sum()) * n / kernel_s,
            "round_particle_steps_per_s": sum(d for d, _, _ in out) * n / round_s,
            "pack_s": pack_s, "upload_s": upload_s, "kernel_s": kernel_s, "round_s": round_s}


def host_costs(cfg, scene, r: int, rounds: int = 3) -> dict:
    """What a launch costs the host for ``r`` replicas of ``scene``, without a GPU: preparing the
    lists, packing and unpacking [s], and the bytes packed. The pack is timed into fresh arrays (the
    first call, then the fastest of ``rounds`` more) and into the buffers an ensemble keeps
    (``batch.Buffers``, filled once before: what every launch but the first costs), alternately."""
    from tiltdem.ensemble import batch as B

    scenes = copies(cfg, scene, r)
    t0 = time.perf_counter()
    for sc in scenes:
        B.prepare(sc)
    t1 = time.perf_counter()
    B.pack(scenes, [500] * r)
    first = time.perf_counter() - t1
    kept = B.Buffers()
    B.pack(scenes, [500] * r, kept)
    fresh, reused = [], []
    for _ in range(rounds):
        t = time.perf_counter()
        B.pack(scenes, [500] * r)
        fresh.append(time.perf_counter() - t)
        t = time.perf_counter()
        batch = B.pack(scenes, [500] * r, kept)
        reused.append(time.perf_counter() - t)
    t = time.perf_counter()
    B.unpack(batch, scenes)
    unpack = time.perf_counter() - t
    return {"R": r, "N0": scene.n_spheres, "prepare_s": t1 - t0, "pack_first_s": first, "pack_fresh_s": min(fresh),
            "pack_s": min(reused), "unpack_s": unpack, "megabytes": sum(a.nbytes for a in batch.arrays()) / 1e6,
            "launch_particle_steps": 500 * r * scene.n_spheres}


def campaign(rates: dict[int, dict[int, float]], replicas_cap: int) -> dict:
    """The shipped campaign's GPU hours from the measured whole-round rates (see the docstring)."""
    from tiltdem.sweeps.estimate import interpolate_log_n0, run_particle_steps
    from tiltdem.sweeps.spec import load_sweep

    files = [f for f in sorted(glob.glob(str(HERE.parent / "sweeps" / "*.toml")))
             if not Path(f).stem.startswith(("quick", "fig2b-small"))]
    by_n0: dict[int, list[float]] = {}
    for f in files:
        for cfg in load_sweep(f, backend="gpu").runs:
            by_n0.setdefault(cfg.n0, []).append(run_particle_steps(cfg))
    total = 0.0
    rows = {}
    for n0, ps in sorted(by_n0.items()):
        width = min(len(ps), replicas_cap)
        per_r = {r: interpolate_log_n0(rate_by_n0, n0) for r, rate_by_n0 in rates.items()}
        usable = [r for r in per_r if r <= width] or [min(per_r)]
        rate = per_r[max(usable)]
        seconds = sum(ps) / rate
        rows[n0] = {"runs": len(ps), "particle_steps": sum(ps), "R_used": max(usable), "rate": rate, "seconds": seconds}
        total += seconds
    return {"by_n0": rows, "total_s": total}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="90 spheres, R = 1 and 2, a few steps (the simulator)")
    ap.add_argument("--check-steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=128, help="threads per block")
    ap.add_argument("--target", type=float, default=5e8, help="particle-steps per timing")
    ap.add_argument("--out", default=None, help="write everything as JSON here")
    ap.add_argument("--host-only", action="store_true",
                    help="no GPU: what a 500-step launch costs the host (prepare, pack, unpack) for R = 1, 10, 100, "
                         "256 at N0 = 846 and 2370")
    args = ap.parse_args(argv)
    if args.host_only:
        for n0 in (846, 2370):
            cfg, sc = settled(SCALES[n0], 2000)
            for r in (1, 10, 100, 256):
                h = host_costs(cfg, sc, r)
                say(f"N0 = {n0}, R = {r}: prepare {h['prepare_s']:.3f} s, pack {h['pack_s']:.3f} s into kept "
                    f"buffers (into fresh arrays {h['pack_fresh_s']:.3f} s, the first {h['pack_first_s']:.3f} s; fastest of 3), "
                    f"unpack {h['unpack_s']:.3f} s, {h['megabytes']:.0f} MB; the launch "
                    f"is {h['launch_particle_steps']:.3g} particle-steps: the host alone caps a round at "
                    f"{h['launch_particle_steps'] / (h['prepare_s'] + h['pack_s'] + h['unpack_s']) / 1e6:.0f} M/s")
        return 0
    import numba

    from tiltdem.ensemble.device import gpu_status
    from tiltdem.sweeps.gpu import DEFAULT_REPLICAS

    ok, what = gpu_status()
    res: dict = {"device": what, "numba": numba.__version__, "python": platform.python_version(),
                 "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    say(f"device: {what}; Numba {numba.__version__}")
    if not ok:
        say("no GPU: nothing measured")
        return 2
    quick = args.quick
    sizes = [90] if quick else [90, 846, 2370]
    replicas = [1, 2] if quick else [1, 10, 100, 1000]
    target = 1.0 if quick else args.target
    threads = 32 if quick else args.threads
    t0 = time.perf_counter()
    states = {n0: settled(SCALES[n0], 200 if quick else 10000) for n0 in sizes}
    say(f"settled states on the CPU in {time.perf_counter() - t0:.0f} s (compiling included)")
    n_check = 90 if quick else 846
    cfg, sc = states[n_check]
    res["check"] = check(cfg, sc, args.check_steps or (8 if quick else 400))
    say(f"check at N0 = {n_check}: {json.dumps(res['check'])}")
    res["cpu"] = {}
    res["gpu"] = []
    for n0 in sizes:
        cfg, sc = states[n0]
        res["cpu"][n0] = cpu_rate(copies(cfg, sc, 1)[0], 50 if quick else 2000)
        say(f"N0 = {n0}: CPU, one core: {res['cpu'][n0] / 1e6:.2f} M particle-steps/s")
        for r in replicas:
            g = gpu_rates(cfg, sc, r, target, threads, 4 if quick else 20)
            res["gpu"].append(g)
            say(f"N0 = {n0}, R = {r}: kernel {g['kernel_particle_steps_per_s'] / 1e6:.1f} M/s "
                f"({g['kernel_particle_steps_per_s'] / res['cpu'][n0]:.1f}x one core), whole round "
                f"{g['round_particle_steps_per_s'] / 1e6:.1f} M/s; {g['steps']} steps, pack {g['pack_s']:.2f} s, "
                f"upload {g['upload_s']:.2f} s, kernel {g['kernel_s']:.2f} s, round {g['round_s']:.2f} s"
                + ("" if g["all_steps_done"] else " (some replicas stopped early)"))
    rates = {}
    for g in res["gpu"]:
        rates.setdefault(g["R"], {})[g["N0"]] = g["round_particle_steps_per_s"]
    res["campaign"] = campaign(rates, DEFAULT_REPLICAS)
    for n0, row in res["campaign"]["by_n0"].items():
        say(f"campaign, N0 = {n0}: {row['runs']} runs, {row['particle_steps']:.3g} particle-steps at "
            f"{row['rate'] / 1e6:.0f} M/s (R = {row['R_used']}): {row['seconds'] / 60:.1f} min")
    say(f"the shipped campaign on this GPU (adaptive interval, no sleeping): {res['campaign']['total_s'] / 60:.1f} min")
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
