"""The GPU ensemble against the CPU engine in distribution (issue 15): n_c, z_c and z0 over 30 seeds
at s = 1 and 10 at s = 2, the adaptive interval without sleeping spheres (the GPU backend's
protocol), every run computing its own stages on either backend.

``slow``, and it needs a real GPU (the simulator would take days): ``pytest -m slow
tests/test_ensemble_study.py`` on a machine with one. Two runs of a seed part at the first
rearrangement (rounding differs between the backends as between two CPU builds, docs/performance.md),
so only the distributions must agree: a permutation test of the means at p > 0.01 for n_c and z_c
(about one false alarm in a hundred); z0 is one value per backend (the stages draw nothing from the
seed) and must agree to 0.05 (one contact of a 90-sphere pile changes z0 by 2/90).
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from tiltdem.config import RunConfig

pytestmark = pytest.mark.slow


def _gpu_or_skip() -> None:
    from tiltdem.ensemble.device import gpu_status, simulator

    ok, what = gpu_status()
    if not ok or simulator():
        pytest.skip(f"needs a GPU: {what}")


def cpu_summary(config_json: str) -> dict:
    """One run on the CPU engine (computing its own stages): its summary."""
    from tiltdem.protocol.experiment import Experiment

    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    return Experiment(RunConfig.model_validate_json(config_json)).run().summary


def permutation_p(a, b, rounds: int = 20000, seed: int = 1) -> float:
    """Two-sided permutation p-value of the difference of the means of samples a and b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    both = np.concatenate([a, b])
    observed = abs(a.mean() - b.mean())
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(rounds):
        rng.shuffle(both)
        hits += abs(both[:a.size].mean() - both[a.size:].mean()) >= observed - 1e-15
    return (hits + 1) / (rounds + 1)


@pytest.mark.parametrize("scale,seeds", [(1, 30), (2, 10)])
def test_gpu_runs_have_the_cpu_distributions(scale, seeds):
    _gpu_or_skip()
    from tiltdem.ensemble.coordinator import Ensemble, run_ensemble
    from tiltdem.protocol.experiment import Experiment

    cfgs = [RunConfig.build(scale=scale, theta=20.0, adaptive_interval=True, seed=s) for s in range(1, seeds + 1)]
    # the CPU runs on the machine's cores, in spawned processes (never fork a process that holds a CUDA context)
    with ProcessPoolExecutor(max_workers=os.cpu_count(), mp_context=multiprocessing.get_context("spawn")) as pool:
        cpu = list(pool.map(cpu_summary, [c.model_dump_json() for c in cfgs]))
    got = run_ensemble(cfgs, lambda c, stepper: Experiment(c, stepper=stepper, backend="gpu").run(), replicas=seeds,
                       ensemble=Ensemble())
    assert all(err is None for _, _, err in got)
    gpu = [res.summary for _, res, _ in got]
    for name in ("n_c", "z_c"):
        a = [s[name] for s in cpu if s[name] is not None]  # None: no avalanche (not expected at 20 deg)
        b = [s[name] for s in gpu if s[name] is not None]
        assert min(len(a), len(b)) >= 0.8 * seeds, (name, a, b)
        assert permutation_p(a, b) > 0.01, (name, np.mean(a), np.mean(b))
    assert abs(np.mean([s["z0"] for s in cpu]) - np.mean([s["z0"] for s in gpu])) < 0.05
