"""The GPU ensemble backend (tiltdem.ensemble), tested without a GPU.

* The device kernel runs in Numba's CUDA simulator (the kernel's own Python, calling the CPU
  engine's compiled law functions), in a subprocess that sets ``NUMBA_ENABLE_CUDASIM=1`` before Numba
  loads its CUDA target: its trajectory against the CPU engine's, an extraction and a migration
  included, two replicas in one launch, and two block sizes.
* The coordinator and the sweep path run with a CPU stand-in for the launch (the same requests,
  rounds and bookkeeping; each scene stepped by the CPU loop), so whole runs must give the CPU runs'
  bits.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_jit

from tiltdem.config import RunConfig

pytestmark = needs_jit("the CPU engine runs whole scenes beside the ensemble")
# the backend is written with Numba's CUDA target (numba.cuda: Numba's own or numba-cuda's); its
# simulator needs no GPU, but a Numba without the target cannot run these tests
pytest.importorskip("numba.cuda", reason="Numba's CUDA target is not installed")

# the trajectories may differ by rounding: the simulated kernel's own arithmetic is unfused Python
# where the CPU build fuses multiply-adds. One ulp of a position (5e-17 m) changes a contact force by
# k_n x 5e-17 m = 5e-13 N; over these few steps the differences stay at that level, far below any
# physical difference (a micrometre overlap is 1e-2 N)
POS_TOL = 1e-12  # [d]
FORCE_TOL = 1e-8  # of the largest force


def simulator_checks(steps: int = 24) -> dict:
    """Run in the simulator: the device against the CPU loop, on a settled 90-sphere pile with one
    sphere extracted (removed at once) and one migrating."""
    import time

    from tiltdem.ensemble import batch as B
    from tiltdem.protocol.setup import build_scene

    cfg = RunConfig.build(scale=1, theta=20)
    ref, _ = build_scene(cfg)
    ref.run(steps=2000)  # on the CPU: settling
    ref.enable_trace(every=4, capacity=1000)
    # an extraction removed in its first step, and a sphere pulled outside the removal box
    ids = ref.ids
    top = ids[len(ids) // 2 + 1]  # not in the column of sphere 0, which leaves the removal box
    ref.impose_velocity([top], (0.0, 0.0, 0.5), remove_above=float(ref.positions[top, 2]) + 1e-6)
    kb = ref.params.kill_box
    ref.set_removal_box(float(ref.positions[ids[0], 0]) + 1e-9, kb[1], kb[2], kb[3])

    def copy():
        sc, _ = build_scene(cfg)
        sc.load_state(ref.state())
        return sc

    dev1, dev2, dev3 = copy(), copy(), copy()
    dev2.impose_velocity([ids[3]], (0.0, 0.0, 0.5), remove_above=float(dev2.positions[ids[3], 2]) + 1e-6)
    cpu2 = copy()
    cpu2.impose_velocity([ids[3]], (0.0, 0.0, 0.5), remove_above=float(cpu2.positions[ids[3], 2]) + 1e-6)
    one_round = copy()
    first = B.advance_round([one_round], [steps], threads_per_block=32)[0]  # stops after the removals' step
    kept = copy()  # launched through an ensemble's Launcher: its later launches pack into kept buffers
    launcher, left, launches = B.Launcher(), steps, 0
    while left > 0:
        left -= launcher([kept], [left], 32)[0][0]
        launches += 1
    t0 = time.time()
    out12 = B.advance([dev1, dev2], [steps, steps], threads_per_block=32)
    out3 = B.advance([dev3], [steps], threads_per_block=64)
    wall = time.time() - t0
    ref.run(steps=steps)
    cpu2.run(steps=steps)

    def compare(dev, cpu):
        d = cfg.diameter
        f_scale = float(np.abs(cpu.spheres.force).max())
        m = int(cpu.counts.n_pairs[0])
        tr_d, tr_c = dev.trace_rows(), cpu.trace_rows()
        return {
            "pos": float(np.abs(dev.spheres.pos - cpu.spheres.pos).max() / d),
            "vel": float(np.abs(dev.spheres.vel - cpu.spheres.vel).max()),
            "force": float(np.abs(dev.spheres.force - cpu.spheres.force).max() / f_scale),
            "torque": float(np.abs(dev.spheres.torque - cpu.spheres.torque).max() / (f_scale * d)),
            "pair_fn": float(np.abs(dev.pairs.fn[:m] - cpu.pairs.fn[:m]).max() / f_scale) if m else 0.0,
            "same_pairs": bool(dev.counts.n_pairs[0] == m and np.array_equal(dev.pairs.i[:m], cpu.pairs.i[:m])),
            "removed": [np.flatnonzero(dev.spheres.removed_reason).tolist(),
                        np.flatnonzero(cpu.spheres.removed_reason).tolist()],
            "reasons_equal": bool(np.array_equal(dev.spheres.removed_reason, cpu.spheres.removed_reason)
                                  and np.array_equal(dev.spheres.removed_step, cpu.spheres.removed_step)),
            "steps": [dev.step, cpu.step], "top": int(top), "first": int(ids[0]),
            "sphere_steps": [int(dev.counts.sphere_steps[0]), int(cpu.counts.sphere_steps[0])],
            "trace_rows": [len(tr_d), len(tr_c)],
            "trace_ke": float(np.abs(tr_d[:, 1] - tr_c[:, 1]).max() / max(float(np.abs(tr_c[:, 1]).max()), 1e-300))
            if len(tr_d) == len(tr_c) and len(tr_c) else None,
        }

    return {"out": [list(o) for o in out12 + out3], "wall": wall,
            "first_round": [*first, int(one_round.counts.rebuild[0])],
            "one": compare(dev1, ref), "two": compare(dev2, cpu2), "block64": compare(dev3, ref),
            "blocks_same_bits": bool(np.array_equal(dev1.spheres.pos, dev3.spheres.pos)
                                     and np.array_equal(dev1.spheres.force, dev3.spheres.force)),
            "kept_buffers_same_bits": [launches, all(np.array_equal(a, b, equal_nan=True) for a, b in
                                                     zip(kept.state().values(), dev1.state().values()))]}


@pytest.fixture(scope="module")
def simulated() -> dict:
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1"}
    proc = subprocess.run([sys.executable, __file__], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("which", ["one", "two", "block64"])
def test_device_step_follows_the_cpu_engine(simulated, which):
    c = simulated[which]
    assert c["pos"] < POS_TOL and c["force"] < FORCE_TOL and c["torque"] < FORCE_TOL and c["pair_fn"] < FORCE_TOL, c
    assert c["vel"] < 1e-9, c  # [m/s]: a velocity changes by dt F / m = 4e-4 m/s per step at rest
    assert c["same_pairs"] and c["reasons_equal"], c
    assert c["steps"][0] == c["steps"][1] and c["sphere_steps"][0] == c["sphere_steps"][1], c
    assert c["trace_rows"][0] == c["trace_rows"][1] > 0 and c["trace_ke"] < 1e-6, c
    extracted, migrated = c["top"], c["first"]  # the extracted sphere, one of the column that left the box
    assert c["removed"][0] == c["removed"][1] and {extracted, migrated} <= set(c["removed"][1]), c


def test_device_stops_for_the_lists_and_returns_every_step(simulated):
    # one launch stops the replica after the step that removed spheres (its lists must be rebuilt
    # first, on the host); advance launches again until every step is done
    assert simulated["first_round"] == [1, 0, 0, 1], simulated["first_round"]
    assert all(done == 24 and why == 0 for done, why, _ in simulated["out"]), simulated["out"]


def test_device_bits_do_not_depend_on_the_block_size(simulated):
    assert simulated["blocks_same_bits"]


def test_launches_into_kept_buffers_give_the_same_bits(simulated):
    launches, same = simulated["kept_buffers_same_bits"]
    assert launches >= 2 and same  # the first launch stops after the removals' step: the later ones reuse the buffers


# ---------------------------------------------------------------------- the coordinator, on the CPU
def cpu_round(scenes, steps, threads_per_block):
    """A stand-in for one launch: each scene by the CPU loop, in pieces of at most 37 steps (so
    that requests take several rounds, as rebuilds make them on the device)."""
    return [sc.run_steps_cpu(min(n, 37)) for sc, n in zip(scenes, steps)]


TINY = dict(scale=1, theta=22.0, settle_time=0.2, shake_time=0.2, rest_time=0.1, interval=0.3, max_extractions=3,
            adaptive_interval=True, rest_min_time=0.1, rest_window=0.05)


def test_runs_of_an_ensemble_are_the_runs_alone():
    from tiltdem.ensemble.coordinator import Ensemble, run_ensemble
    from tiltdem.protocol.experiment import Experiment

    cfgs = [RunConfig.build(**TINY, seed=s) for s in (1, 2, 3)]
    alone = {c.seed: Experiment(c).run().rows for c in cfgs}
    ens = Ensemble(advance_round=cpu_round)
    got = run_ensemble(cfgs, lambda c, stepper: Experiment(c, stepper=stepper, backend="gpu").run(), replicas=2,
                       ensemble=ens)
    assert sorted(c.seed for c, _, _ in got) == [1, 2, 3] and all(err is None for _, _, err in got)
    for c, res, _ in got:
        assert res.summary["backend"] == "gpu"
        cols = ("n", "t", "N_in", "N_out", "z_mean", "E_elastic", "E_kinetic", "extracted_id", "step", "sphere_steps")
        assert [[r[k] for k in cols] for r in res.rows] == [[r[k] for k in cols] for r in alone[c.seed]]
    st = ens.stats
    assert st.launches > 0 and max(st.widths) == 2 and st.cpu_steps > 0  # shared launches; shakes on the CPU


def test_a_failed_launch_fails_every_run_of_it():
    from tiltdem.ensemble.coordinator import Ensemble, run_ensemble
    from tiltdem.protocol.experiment import Experiment

    def broken(scenes, steps, threads_per_block):
        raise RuntimeError("device lost")

    cfgs = [RunConfig.build(**TINY, seed=s) for s in (1, 2)]
    got = run_ensemble(cfgs, lambda c, stepper: Experiment(c, stepper=stepper).run(), replicas=2,
                       ensemble=Ensemble(advance_round=broken))
    assert len(got) == 2 and all(isinstance(err, RuntimeError) for _, _, err in got)


def test_a_stopped_ensemble_interrupts_its_runs():
    from tiltdem.ensemble.coordinator import Ensemble, EnsembleStopped, run_ensemble
    from tiltdem.protocol.experiment import Experiment

    ens = Ensemble()

    def stop_after_one(scenes, steps, threads_per_block):
        out = cpu_round(scenes, steps, threads_per_block)
        ens.stop()
        return out

    ens._advance_round = stop_after_one
    cfgs = [RunConfig.build(**TINY, seed=s) for s in (1, 2, 3)]
    got = run_ensemble(cfgs, lambda c, stepper: Experiment(c, stepper=stepper).run(), replicas=2, ensemble=ens)
    # the runs that had started end as interrupted; the pending third never starts
    assert 1 <= len(got) <= 2 and all(isinstance(err, EnsembleStopped) for _, _, err in got)
    assert 3 not in {c.seed for c, _, _ in got}


def test_warnings_of_runs_in_threads_go_to_their_own_run():
    import threading
    import warnings

    from tiltdem.protocol import experiment as E

    logs = {"a": [], "b": []}

    def run(name):
        E._route_warnings_by_thread()
        E._THIS_THREADS_RUN.log = logs[name].append
        with warnings.catch_warnings(record=False):
            pass
        warnings.warn(f"from {name}", UserWarning, stacklevel=1)
        E._THIS_THREADS_RUN.log = None

    shown = warnings.showwarning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = lambda *a, **k: None  # the handler the router passes on to
            threads = [threading.Thread(target=run, args=(n,)) for n in ("a", "b")]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
    finally:
        warnings.showwarning = shown
    assert logs == {"a": ["warning: UserWarning: from a"], "b": ["warning: UserWarning: from b"]}


def test_packing_into_kept_buffers_gives_the_fresh_pack():
    # an ensemble packs every launch into the same buffers (batch.Buffers): a wider launch, then a
    # narrower one with other pair counts, then a wider one again must each give the fresh arrays,
    # whatever the buffers held before (the scenes' pair arrays are longer than any launch's rows,
    # so the zero padding is tested below)
    from tiltdem.ensemble import batch as B
    from tiltdem.protocol.setup import build_scene

    scenes = []
    for steps in (300, 900, 1500):
        sc, _ = build_scene(RunConfig.build(scale=1))
        sc.run(steps=steps)
        B.prepare(sc)
        scenes.append(sc)
    scenes[1].remove(scenes[1].ids[:7])  # fewer pairs than the others
    B.prepare(scenes[1])
    kept = B.Buffers()
    for group in ([0, 2], [2, 1], [1], [0, 1, 2]):
        picked = [scenes[r] for r in group]
        steps = [10 + r for r in group]
        fresh, reused = B.pack(picked, steps), B.pack(picked, steps, kept)
        for name in fresh.__dataclass_fields__:
            if name != "contrib":  # scratch the kernel writes before it reads it
                a, b = getattr(fresh, name), getattr(reused, name)
                assert a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), (group, name)
                assert b.flags.c_contiguous, name


def test_rows_shorter_than_the_launch_are_zero_padded_in_a_used_buffer():
    from tiltdem.ensemble import batch as B

    kept = B.Buffers()
    kept.array("x", (2, 5, 3), np.float64)[...] = np.nan  # what an earlier launch left there
    short, full = np.ones((2, 3)), np.full((7, 3), 2.0)
    out = B._stack([short, full], kept.array("x", (2, 5, 3), np.float64))
    assert np.array_equal(out[0], np.vstack([short, np.zeros((3, 3))]))  # its 2 rows, then zeros
    assert np.array_equal(out[1], full[:5])  # the first 5 rows of a longer array


def test_pack_then_unpack_leaves_a_scene_as_it_was():
    from tiltdem.ensemble import batch as B
    from tiltdem.protocol.setup import build_scene

    sc, _ = build_scene(RunConfig.build(scale=1))
    sc.run(steps=300)
    before = sc.state()
    B.prepare(sc)
    b = B.pack([sc], [10])
    B.unpack(b, [sc])  # as if the kernel did nothing: zero steps done
    after = sc.state()
    assert all(np.array_equal(before[k], after[k], equal_nan=True) for k in before if k != "counts.rebuild")
    # every array the kernel writes comes back: change each in the batch, unpack, find it in the scene
    m = int(sc.counts.n_pairs[0])
    b = B.pack([sc], [10])
    for name in B.WRITTEN:
        if name not in ("trace_rows", "out"):
            a = getattr(b, name)
            a[...] = a + 1 if a.dtype.kind == "f" else a + 2
    B.unpack(b, [sc])
    sp, pr, w = sc.spheres, sc.pairs, sc.walls
    got = {"pos": sp.pos, "vel": sp.vel, "omega": sp.omega, "force": sp.force, "torque": sp.torque, "active": sp.active,
           "removed_step": sp.removed_step, "removed_reason": sp.removed_reason, "pair_shear": pr.shear[:m],
           "pair_normal": pr.normal[:m], "pair_fn": pr.fn[:m], "pair_ft": pr.ft[:m], "floor_shear": w.floor_shear,
           "floor_fn": w.floor_fn, "floor_ft": w.floor_ft, "plate_shear": w.plate_shear, "plate_normal": w.plate_normal,
           "plate_fn": w.plate_fn, "plate_ft": w.plate_ft}
    assert set(got) == set(B.WRITTEN) - {"trace_rows", "out"}
    for name, arr in got.items():
        packed = getattr(b, name)[0]
        assert np.array_equal(arr, packed[:m] if name.startswith("pair_") else packed), name


def test_shake_sleeping_and_energy_steps_stay_on_the_cpu():
    from tiltdem.ensemble.batch import device_eligible
    from tiltdem.protocol.setup import build_scene

    cfg = RunConfig.build(scale=1)
    sc, _ = build_scene(cfg)
    sc.set_container_motion((0.1, 0.0, 0.0), period=1.0, start=1.0, end=3.0)  # as the protocol's shake
    before = int(round(1.0 / cfg.dt))
    assert device_eligible(sc, before)  # the settling, before the container moves
    assert not device_eligible(sc, before + 1)
    sc.set_sleeping(True)
    assert not device_eligible(sc, 10)
    with_energy, _ = build_scene(RunConfig.build(scale=1, energy_balance=True))
    assert not device_eligible(with_energy, 10)


# ---------------------------------------------------------------------- sweeps
def test_sweep_on_the_gpu_backend_without_a_gpu_refuses_in_one_line(tmp_path):
    from tiltdem.ensemble.device import gpu_status

    if gpu_status()[0]:
        pytest.skip("a GPU is here")
    sweep = tmp_path / "s.toml"
    sweep.write_text('[sweep]\nname = "s"\nseeds = [1]\n[base]\nscale = 1\n')
    proc = subprocess.run([sys.executable, "-m", "tiltdem", "sweep", str(sweep), "--backend", "gpu", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "backend" in lines[0] and "GPU" in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def test_gpu_sweep_defaults_leave_sleeping_out_and_refuse_it_asked_for():
    from tiltdem.errors import ConfigError
    from tiltdem.sweeps.spec import parse_sweep

    data = {"sweep": {"seeds": [1]}, "base": {"scale": 1}}
    assert parse_sweep(data).runs[0].sleeping and not parse_sweep(data, backend="gpu").runs[0].sleeping
    assert parse_sweep(data, backend="gpu").runs[0].adaptive_interval
    with pytest.raises(ConfigError) as err:
        parse_sweep({"sweep": {"seeds": [1]}, "base": {"scale": 1, "sleeping": True}}, backend="gpu")
    assert err.value.parameter == "sleeping"


def test_a_gpu_sweep_fills_the_catalog_and_run_folders(tmp_path, monkeypatch):
    """The GPU sweep path, with the CPU stand-in for the launches: the catalog rows, the run
    folders, the backend recorded, and the results of the CPU path's runs."""
    import tiltdem.ensemble.coordinator as C
    import tiltdem.sweeps.gpu as G
    from tiltdem.sweeps.catalog import Catalog
    from tiltdem.sweeps.spec import parse_sweep
    from tiltdem.sweeps.sweep import run_sweep

    monkeypatch.setattr(G, "require_gpu", lambda: "a CPU stand-in")
    monkeypatch.setattr(C.Ensemble.__init__, "__defaults__", (128, cpu_round))  # every Ensemble launches on the CPU
    base = {k: v for k, v in TINY.items()}
    data = {"sweep": {"name": "g", "seeds": [1, 2]}, "base": base}
    gpu = run_sweep(parse_sweep(data, backend="gpu", out=tmp_path / "g"), backend="gpu", replicas=2,
                    progress=False, log=lambda m: None)
    assert gpu.done == 2 and gpu.failed == 0
    cat = Catalog(tmp_path / "g")
    df = cat.frame()
    cat.close()
    assert set(df["backend"]) == {"gpu"} and set(df["status"]) == {"done"}
    from tiltdem.sweeps.catalog import time_table

    assert all(p.endswith("(gpu wall)") for p in time_table(df)["protocol"])  # not compared as one core's time
    for folder in df["folder"]:
        run = tmp_path / "g" / folder  # the catalog's folders are relative to the sweep's
        summary = json.loads((run / "summary.json").read_text())
        assert summary["backend"] == "gpu" and (run / "extractions.csv").exists() and (run / "run.h5").exists()
    # the same runs alone, on the CPU loop (Experiment, as a Dask worker runs them)
    from tiltdem.protocol.experiment import Experiment

    states = sorted(p.name for p in (tmp_path / "g" / "initial-states").iterdir() if not p.name.startswith("."))
    assert len(states) == 1  # the point's stages computed once, on the CPU, before the ensemble
    for _, row in df.iterrows():
        cfg = RunConfig.model_validate_json(row["config"])
        summary = json.loads(row["summary"])
        assert summary["initial_state"] == states[0]  # every GPU run started from the stored state
        alone = Experiment(cfg).run().summary  # the CPU loop, computing its own stages: the same bits
        for k in ("z0", "n_extractions", "r_m", "n_c", "z_c", "steps", "sim_time"):
            assert alone[k] == summary[k], k



def test_the_gpu_benchmark_runs_in_the_simulator(tmp_path):
    """benchmarks/bench_gpu.py, prepared for a GPU, runs as written (``--quick``, in the simulator)."""
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_gpu.py"
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1"}
    out = tmp_path / "gpu.json"
    proc = subprocess.run([sys.executable, str(script), "--quick", "--out", str(out)], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["check"]["removals_equal"] and res["check"]["pos_diff_d"] < POS_TOL
    assert [g["R"] for g in res["gpu"]] == [1, 2] and all(g["all_steps_done"] for g in res["gpu"])
    assert res["campaign"]["total_s"] > 0 and "the shipped campaign on this GPU" in proc.stdout

if __name__ == "__main__":  # the simulator checks, in a process of their own
    print(json.dumps(simulator_checks()))
