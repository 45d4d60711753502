"""Bit-for-bit fingerprints of the engine, to prove that a refactoring changed no result.

    python benchmarks/fingerprints.py --write benchmarks/results/fingerprints.json   # before
    python benchmarks/fingerprints.py --check benchmarks/results/fingerprints.json   # after

Three fingerprints, each a sha256 of raw float64/int bytes:

* ``trajectory_s2``, ``trajectory_s3``: the 372- and 846-sphere lattices (theta = 20 deg, default
  contact law, dt = 4e-5 s) built as the protocol builds them, then 25 000 steps (1 s) with one
  thread; the hash covers positions, velocities, spins, forces, torques, every contact (ids,
  overlap, normal, normal and tangential force, sliding) and the step count: public arrays only, so
  that a new layout of the engine's state does not change it.
* ``run_s1``: a whole default 90-sphere run (``tiltdem run`` on its defaults) written to a folder;
  the hash covers every dataset of run.h5, extractions.csv, and summary.json less its timings, version and config echo.

``--check`` exits 1 and names the fingerprint that differs. The fingerprints are per machine and
Numba version (fused multiply-adds round as the CPU does, docs/performance.md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

# summary fields that are not results: timings, versions, and the config's echo and identity (whose
# layout a refactoring may change; the run files hold the results)
VOLATILE = {"wall_time", "compile_time", "version", "checkpoint_time", "engine", "config", "config_hash",
            "initial_state", "backend"}  # initial_state: whether the stages were shared (a shortcut recorded, not a
# result); backend: what stepped the run (cpu, gpu), recorded, not a result


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def trajectory(scale: int, steps: int = 25_000) -> str:
    from tiltdem.config import RunConfig
    from tiltdem.protocol.experiment import build_scene

    scene, _ = build_scene(RunConfig.build(scale=scale))
    scene.run(steps=steps)
    c = scene.contacts()  # every contact: ids, overlap, normal, forces (springs included in ft)
    return _digest([scene.pos, scene.vel, scene.omega, scene.force, scene.torque, np.array([scene.step]),
                    c.kind, c.id1, c.id2, c.overlap, c.normal, c.fn, c.ft, c.sliding])


def whole_run() -> str:
    import h5py

    from tiltdem.config import RunConfig
    from tiltdem.protocol.experiment import run_experiment

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        run_experiment(RunConfig.build(), out)
        arrays = []
        with h5py.File(out / "run.h5", "r") as f:
            names: list[str] = []
            f.visit(names.append)
            for name in sorted(names):
                obj = f[name]
                if isinstance(obj, h5py.Dataset):
                    arrays.append(np.frombuffer(name.encode(), np.uint8))
                    data = obj[()]
                    arrays.append(np.asarray(data if not isinstance(data, bytes) else np.frombuffer(data, np.uint8)))
        arrays.append(np.frombuffer((out / "extractions.csv").read_bytes(), np.uint8))
        summary = json.loads((out / "summary.json").read_text())
        kept = {k: v for k, v in summary.items() if k not in VOLATILE}
        arrays.append(np.frombuffer(json.dumps(kept, sort_keys=True).encode(), np.uint8))
        return _digest(arrays)


def main() -> int:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", type=Path)
    g.add_argument("--check", type=Path)
    a = p.parse_args()
    from tiltdem.numerics import prepare_kernels

    prepare_kernels()  # before the first kernel call (numerics)
    got = {"trajectory_s2": trajectory(2), "trajectory_s3": trajectory(3), "run_s1": whole_run()}
    for k, v in got.items():
        print(f"{k}: {v}", flush=True)
    if a.write:
        a.write.write_text(json.dumps(got, indent=1) + "\n")
        return 0
    want = json.loads(a.check.read_text())
    bad = [k for k in want if want[k] != got.get(k)]
    for k in bad:
        print(f"DIFFERS: {k}", file=sys.stderr)
    print("all fingerprints agree" if not bad else f"{len(bad)} fingerprint(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
