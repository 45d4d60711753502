"""A sweep's runs on the GPU backend: ensembles of runs of one N0, their steps shared on the device.

``run_sweep(..., backend="gpu")`` comes here instead of Dask:

1. **The stages first, on the CPU.** Every point's initial state (settle, shake, rest: the same for
   all its seeds) not yet in the sweep's store is computed once, by the CPU engine, in spawned
   processes on the machine's cores (``stages.share_stages``). So every GPU run starts from a
   stored state, as the CPU path's runs do, with the CPU's bits (a CPU sweep of the same folder
   reuses them unchanged), and no run shakes on the CPU while the others wait for it.
2. **The runs, by N0.** The runs to do are grouped by N0 (the scene size of an ensemble); each group
   runs through ``ensemble.run_ensemble``, ``replicas`` runs at a time, each an ordinary sweep run
   (``runner.execute_run``: its partial folder, its resume, summary.json, extractions.csv, run.h5)
   with the ensemble's stepper and ``backend = "gpu"`` in its summary and catalog row.

The catalog is written from this thread only (SQLite), as each run starts and ends. A failed run is
tried again ``sweep.retries`` times, then recorded as failed. Ctrl-C stops the ensemble: each run
ends as interrupted at its next request for steps (its partial folder and checkpoint kept, resumed
by the next ``tiltdem sweep``) and goes back to pending.
"""

from __future__ import annotations

import queue
import threading
from typing import Callable

from ..errors import ConfigError
from ..storage.output import deferred_interrupt
from .runner import INITIAL_STATES, execute_run
from .spec import GPU_REFUSES
from .stages import share_stages

DEFAULT_REPLICAS = 256  # runs stepped together per launch (a GPU wants hundreds of thread blocks)
THREADS_PER_BLOCK = 128
FILES_PER_RUN = 6  # open at once by a run: run.h5, extractions.csv, run.log, its lock, and a checkpoint or two


def require_gpu() -> str:
    """The GPU's description, or ConfigError("backend", why there is none)."""
    from ..ensemble.device import gpu_status

    ok, what = gpu_status()
    if not ok:
        raise ConfigError("backend", f"gpu: {what}")
    return what


def check_runs(runs) -> None:
    """Refuse runs the device would not step (sleeping spheres, the energy balance): a sweep loaded
    for the CPU (``load_sweep(..., backend="cpu")``) has sleeping spheres by default."""
    for cfg in runs:
        for name in GPU_REFUSES:
            if getattr(cfg, name):
                raise ConfigError(name, "the GPU backend does not do it (its steps would all run on the CPU): load "
                                        "the sweep with backend='gpu', or use the CPU backend")


def _enough_files(replicas: int) -> None:
    """Raise the soft limit of open files for ``replicas`` runs at once, as far as the hard limit allows."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on POSIX
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 64 + FILES_PER_RUN * replicas
    if soft != resource.RLIM_INFINITY and soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want if hard == resource.RLIM_INFINITY else min(want, hard), hard))


def execute_on_gpu(sweep, configs: dict, catalog, runs_dir, todo: list[str], attempts: dict[str, int], report,
                   progress: bool, log: Callable[[str], None], replicas: int | None = None,
                   threads_per_block: int = THREADS_PER_BLOCK, stage_workers: int | None = None) -> None:
    """Run the runs ``todo`` (keys of ``configs``) as ensembles by N0, recording each in the catalog."""
    from ..ensemble.coordinator import Ensemble, run_ensemble
    from .estimate import run_estimates

    log(f"GPU backend: {require_gpu()}")
    check_runs([configs[h] for h in todo])
    replicas = replicas or DEFAULT_REPLICAS
    _enough_files(replicas)
    max_attempts = 1 + sweep.retries
    states = runs_dir.parent / INITIAL_STATES
    try:
        failed_stages = share_stages({h: configs[h] for h in todo}, states, log, stage_workers)
    except KeyboardInterrupt:
        report.interrupted = True
        raise
    for h, why in failed_stages.items():  # their runs cannot start: failed, as a run that raised
        attempts[h] += 1
        catalog.mark_failed(h, why, attempts[h], True)
        report.failed += 1
    todo = [h for h in todo if h not in failed_stages]
    stored = {p.name for p in states.iterdir()} if states.is_dir() else set()
    estimates = dict(zip(todo, run_estimates([configs[h] for h in todo], stored=stored)))
    groups: dict[int, list[str]] = {}
    for h in todo:
        groups.setdefault(configs[h].n0, []).append(h)
    report.submitted = len(todo)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="run", dynamic_ncols=True, desc=sweep.name,
                   bar_format="{desc}: {n}/{total} runs |{bar}| [{elapsed}{postfix}]")
    events: queue.Queue = queue.Queue()  # ("started" | "done" | "retry" | "failed" | "end", key, payload)
    left = set(todo)
    ens = None
    worker = None

    def note(kind: str, h: str, payload) -> None:
        """One event of a run into the catalog, the report and the bar."""
        if kind == "started":
            catalog.mark_running(h)
            return
        attempts[h] += 1
        if kind == "retry":
            catalog.mark_failed(h, f"{type(payload).__name__}: {payload}", attempts[h], False)
            report.retried += 1
            return
        left.discard(h)
        if kind == "done":
            catalog.mark_done(h, payload["summary"], payload["folder"], payload.get("worker"),
                              payload.get("started"), payload.get("finished"), attempts=attempts[h])
            report.done += 1
        else:
            catalog.mark_failed(h, f"{type(payload).__name__}: {payload}", attempts[h], True)
            report.failed += 1
            log(f"run {h} failed ({attempts[h]} attempts): {type(payload).__name__}: {payload}")
        if bar:
            bar.update(1)

    def record(kind: str, h: str, payload) -> None:
        with deferred_interrupt():  # one event recorded whole, or not at all
            note(kind, h, payload)

    try:
        for n0, keys in sorted(groups.items()):
            ens = Ensemble(threads_per_block=threads_per_block)
            log(f"ensemble of N0 = {n0}: {len(keys)} run(s), {min(replicas, len(keys))} at a time")
            for h in keys:
                catalog.mark_submitted(h, estimate=estimates.get(h))

            def one(h: str, stepper, ens=ens) -> None:
                tries = max(1, max_attempts - attempts[h])  # as the CPU path counts them: earlier attempts too
                for attempt in range(1, tries + 1):
                    if ens.stopped:
                        return
                    events.put(("started", h, None))
                    try:
                        res = execute_run(configs[h].model_dump_json(), str(runs_dir.resolve()), h, stepper, "gpu")
                    except KeyboardInterrupt:
                        raise
                    except Exception as exc:  # noqa: BLE001 - recorded, tried again or failed
                        events.put(("retry" if attempt < tries else "failed", h, exc))
                        continue
                    events.put(("done", h, res))
                    return

            def group(keys=keys, ens=ens) -> None:
                try:
                    run_ensemble(keys, one, replicas, ens)
                except BaseException as exc:  # noqa: BLE001 - the main thread re-raises it
                    events.put(("end", None, exc))
                else:
                    events.put(("end", None, None))

            worker = threading.Thread(target=group, daemon=True)
            worker.start()
            while True:
                kind, h, payload = events.get()
                if kind == "end":
                    if payload is not None:
                        raise payload
                    break
                record(kind, h, payload)
            worker.join()
            st = ens.stats
            if st.launches:
                log(f"ensemble of N0 = {n0}: {st.launches} launches, {st.replica_launches / st.launches:.1f} runs "
                    f"per launch on average, {st.device_particle_steps:.3g} particle-steps on the device, "
                    f"{st.cpu_steps} steps on the CPU")
    except BaseException as exc:  # Ctrl-C, or an error here: no run may go on writing after we return
        if isinstance(exc, KeyboardInterrupt):
            report.interrupted = True
        with deferred_interrupt():
            if ens is not None:
                ens.stop()  # each run ends as interrupted at its next request for steps
            if worker is not None:
                worker.join(timeout=120)
            while True:  # what the runs did while they stopped
                try:
                    kind, h, payload = events.get_nowait()
                except queue.Empty:
                    break
                if kind != "end":
                    note(kind, h, payload)
            catalog.mark_pending(left)
        log(f"{'interrupted' if report.interrupted else 'stopped'}: {report.done} run(s) finished in this call, "
            f"{len(left)} back to pending")
        raise
    finally:
        if bar:
            bar.close()

