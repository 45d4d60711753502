"""The experiment's set-up: the lattice on the tilted floor inside its fence, and the kernels it runs.

``build_scene(config)`` is the whole set-up in the Scene API (docs/api.md); ``warm_up_kernels``
compiles or loads the kernels before a run, so that its wall time leaves the compilation out.
"""

from __future__ import annotations

import os
import time as wallclock
from pathlib import Path

from ..config import RunConfig
from ..engine.scene import Scene
from ..geometry.lattice import Fence, lattice_and_fence
from ..measure.contacts import scene_fields
from ..numerics import prepare_kernels

# below this many spheres the threaded step is slower than the serial one (benchmarks/bench_threads.py,
# docs/performance.md: 0.88x at 90 spheres, 1.30x at 372, 1.58x at 846 on 2 threads)
THREADS_PAY_FROM = 372


def build_scene(cfg: RunConfig) -> tuple[Scene, Fence]:
    """The lattice on the tilted floor inside its fence, at rest; the removal box one d outside."""
    d = cfg.diameter
    lattice, fence = lattice_and_fence(cfg)
    scene = Scene(dt=cfg.dt, gravity=cfg.gravity_vector(), contact=cfg.contact_law(), skin=cfg.skin * d,
                  cundall=cfg.cundall_damping, vmax=cfg.vmax, threads=cfg.threads, energy_balance=cfg.energy_balance)
    scene.add_spheres(lattice, radius=cfg.radius, mass=cfg.mass)
    scene.add_floor(0.0, moves_with_container=True)
    for lo, hi in fence.plates():
        scene.add_plate(lo, hi, moves_with_container=True)
    scene.set_removal_box(fence.x_min - d, fence.x_max + d, fence.y_min - d, fence.y_max + d)
    return scene, fence


def warm_up_kernels(cfg: RunConfig) -> float:
    """Compile (first run) or load from the disk cache every kernel a run of ``cfg`` uses, on a
    throw-away 90-sphere scene of the same kind; returns the wall time it took [s]."""
    t0 = wallclock.perf_counter()
    prepare_kernels()
    scene, _ = build_scene(cfg.model_copy(update={"scale": 1, "extraction_order": None}))
    scene.enable_trace(1, 4)
    scene.run(steps=1)
    scene_fields(scene, cfg.contact_threshold * cfg.diameter)
    scene.kinetic_energy()
    return wallclock.perf_counter() - t0


def kernels_cached() -> bool | None:
    """True if the compiled kernels are in the package's disk cache, False if not (the run will
    compile them), None if this cannot be told (NUMBA_CACHE_DIR elsewhere, or a read-only install
    whose cache Numba keeps per user)."""
    engine = Path(__file__).resolve().parents[1] / "engine"
    if os.environ.get("NUMBA_CACHE_DIR") or not os.access(engine, os.W_OK):
        return None
    return any((engine / "__pycache__").glob("loop.run_steps-*.nbi"))


def config_warnings(cfg: RunConfig) -> list[str]:
    """What a run of ``cfg`` should be told before it starts (it goes to run.log; the CLI prints it)."""
    if cfg.threads > 1 and cfg.n0 < THREADS_PAY_FROM:
        return [f"threads = {cfg.threads} with N0 = {cfg.n0}: the threaded step pays from {THREADS_PAY_FROM} "
                "spheres (docs/performance.md); below that it is slower than threads = 1"]
    return []
