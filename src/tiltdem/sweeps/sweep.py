"""Running a sweep on Dask: each run is one task executing the ordinary single-run code.

``run_sweep(sweep)`` validates every config, brings the catalog in line with the run folders, then
submits what is not done yet: by default to a local cluster with one worker process per core and
one thread (and one Numba thread) per worker; with ``scheduler="tcp://..."`` to an existing Dask
scheduler (a SLURM cluster through dask-jobqueue, docs/sweeps.md), or to a given ``client``.
The catalog is written by this process only. A failed run is retried ``sweep.retries`` times (once
by default) and then recorded as failed; the sweep carries on. Ctrl-C cancels what is queued,
puts the running runs back to pending and closes the cluster; finished runs are kept.
``backend="gpu"`` runs them as ensembles on the GPU instead (``sweeps.gpu``), into the same
catalog and run folders.
"""

from __future__ import annotations

import fcntl
import importlib.util
import logging
import os
import shutil
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import ConfigError
from ..storage.output import deferred_interrupt
from .catalog import Catalog
from .keys import run_key
from .reuse import clear_copies, reuse_into, reuse_sources
from .runner import INITIAL_STATES, PARTIAL, clear_partials, execute_run
from .spec import BACKENDS, Sweep, load_sweep

WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


@dataclass
class SweepReport:
    """What a call of ``run_sweep`` did."""

    folder: Path
    total: int
    submitted: int = 0
    done: int = 0  # finished by this call
    failed: int = 0  # failed for good in this call
    retried: int = 0
    skipped: int = 0  # already done before this call
    reused: int = 0  # copied by this call from another sweep folder (sweeps.reuse)
    interrupted: bool = False
    dashboard: str | None = None
    elapsed: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)  # catalog counts at the end
    times: str | None = None  # estimated against measured one-core time of the runs done in this call

    @property
    def catalog(self) -> Path:
        return self.folder / "catalog.sqlite"


class _Lock:
    """An exclusive lock on the sweep folder (one client writes the catalog); freed when the process dies."""

    def __init__(self, folder: Path):
        self.path = folder / "catalog.lock"
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.seek(0)
            who = self.fh.read().strip()
            self.fh.close()
            raise ConfigError("out", f"another sweep is running in {folder} ({who or 'unknown process'})") from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"pid {os.getpid()}\n")
        self.fh.flush()

    def release(self) -> None:
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()


def prepare(sweep: Sweep, folder: Path) -> tuple[Catalog, Path, dict[str, int]]:
    """Create the sweep folder, write sweep.toml, add the runs to the catalog, reconcile with the folders
    and clear the partial run folders that cannot be resumed (``runner.clear_partials``),
    half-written initial states and half-made copies of other folders' runs."""
    runs_dir = folder / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    if sweep.source:
        (folder / "sweep.toml").write_text(sweep.source)
    catalog = Catalog(folder)
    catalog.add(sweep.runs)
    fixed = catalog.reconcile(runs_dir)
    fixed["partials_kept"] = clear_partials(runs_dir)["kept"]
    for p in (folder / INITIAL_STATES).glob(".*.tmp-*"):  # an entry a killed worker was writing
        shutil.rmtree(p, ignore_errors=True)
    clear_copies(runs_dir)  # a run a killed sweep was copying from another folder (sweeps.reuse)
    return catalog, runs_dir, fixed


ORDERS = ("cheap", "long", "file")


def _ordered(todo: list[str], configs: dict, order: str, outcomes=None, stored: set[str] | None = None) -> list[str]:
    """``todo`` in ``order``, then the first run of every point (initial state) whose stages are not
    stored yet (``stored``: the keys that are) moved to the front, so that the other seeds of a point
    start from the stages it stores (``protocol.initial_states``); a point with stored stages keeps its
    place. ``outcomes``: what done runs of the points did (``estimate.known_outcomes``), for the costs."""
    from ..protocol.initial_states import initial_state_key
    from .estimate import load_calibration, run_seconds

    if order != "file":
        cal = load_calibration()
        cost = {h: run_seconds(configs[h], cal, outcomes) for h in todo}
        todo = sorted(todo, key=lambda h: cost[h], reverse=(order == "long"))  # stable: file order among equals
    seen: set[str] = set(stored or ())
    first = []
    for h in todo:
        key = initial_state_key(configs[h])
        if key not in seen:
            seen.add(key)
            first.append(h)
    chosen = set(first)
    return first + [h for h in todo if h not in chosen]


def _local_cluster(workers: int | None):
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=dict(WORKER_ENV),
                        dashboard_address=":0", silence_logs=logging.CRITICAL)  # errors go to the catalog


def _error_text(exc: BaseException) -> str:
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    where = ""
    for line in reversed("".join(tb).splitlines()):
        if line.strip().startswith("File "):
            where = " [" + line.strip() + "]"
            break
    return f"{type(exc).__name__}: {exc}{where}"


def run_sweep(sweep: Sweep | str | Path, out: str | Path | None = None, workers: int | None = None,
              scheduler: str | None = None, client=None, retry_failed: bool = False, progress: bool = True,
              log: Callable[[str], None] | None = None, task: Callable[..., dict[str, Any]] | None = None,
              order: str = "cheap", backend: str = "cpu", replicas: int | None = None,
              reuse: bool | list[str | Path] = True) -> SweepReport:
    """Run (or resume) a sweep; return a SweepReport. See the module docstring.

    ``backend``: ``cpu`` runs on Dask, ``gpu`` as ensembles of ``replicas`` runs on the GPU
    (``sweeps.gpu``; load the sweep with ``load_sweep(..., backend="gpu")`` for its defaults).

    ``order``: ``cheap`` runs the runs of smallest estimated cost first (the most results soonest,
    and the most to show if the sweep is stopped), ``long`` the largest first (the shortest total
    on many workers), ``file`` in the sweep file's order. ``task`` replaces the worker function
    (``execute_run``), e.g. for tests and benchmarks. ``reuse``: where done runs and initial states
    are copied from instead of computed (``sweeps.reuse``): True, the other sweep folders beside
    this one; False, nowhere; a list, those folders."""
    t0 = time.perf_counter()
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep, out=out, backend=backend)
    elif out is not None:
        sweep.out = Path(out)
    if workers is not None and workers < 1:
        raise ConfigError("workers", f"must be >= 1, got {workers}")
    if order not in ORDERS:
        raise ConfigError("order", f"must be one of {', '.join(ORDERS)}, got {order!r}")
    if backend not in BACKENDS:
        raise ConfigError("backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if replicas is not None and replicas < 1:
        raise ConfigError("replicas", f"must be >= 1, got {replicas}")
    if backend == "gpu":
        from .gpu import check_runs, require_gpu

        require_gpu()  # before anything is written
        check_runs(sweep.runs)
    log = log or (lambda msg: print(msg, file=sys.stderr))
    folder = Path(sweep.out)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("out", f"cannot write to {folder}: {exc.strerror or exc}") from None
    lock = _Lock(folder)
    catalog = None
    try:
        catalog, runs_dir, fixed = prepare(sweep, folder)
        if retry_failed:
            catalog.reset_failed([run_key(c) for c in sweep.runs])
        if any(fixed.values()):
            log(f"catalog: {fixed['reset']} interrupted run(s) back to pending, {fixed['adopted']} finished run(s) "
                f"adopted from their folders, {fixed['lost']} missing run folder(s) to redo, "
                f"{fixed['partials_kept']} partial run folder(s) kept to resume")
        wanted = {run_key(c): c for c in sweep.runs}
        pending = [h for h in wanted if catalog.row(h)["status"] in ("pending", "failed")]  # failed here, done there
        n_reused = reuse_into(catalog, runs_dir, wanted, pending, reuse_sources(folder, reuse), backend, log)
        status = {h: catalog.row(h) for h in wanted}
        from .estimate import catalog_outcomes
        from .stages import stored_keys, stored_outcomes

        # what done runs and stored stages (instant avalanches) tell of each point: the costs of its other runs
        outcomes = {**catalog_outcomes(catalog), **stored_outcomes(sweep.runs, folder / INITIAL_STATES)}
        todo = _ordered([h for h in wanted if status[h]["status"] == "pending"], wanted, order, outcomes,
                        stored_keys(folder / INITIAL_STATES))
        report = SweepReport(folder=folder, total=len(wanted), reused=n_reused)
        report.skipped = sum(1 for h in wanted if status[h]["status"] == "done") - n_reused
        n_failed_before = sum(1 for h in wanted if status[h]["status"] == "failed")
        log(f"sweep {sweep.name}: {len(wanted)} runs, {report.skipped} done"
            + (f", {n_reused} copied from other sweep folders" if n_reused else "")
            + f", {n_failed_before} failed, {len(todo)} to run -> {folder}")
        others = sum(1 for h in catalog.hashes(status="done") if h not in wanted)
        if others:
            log(f"catalog: {others} done run(s) this sweep file does not ask for (another file's, or made under "
                "older sweep defaults); the figures and phases of this folder draw them too unless --protocol "
                "keeps one protocol")
        if not todo:
            report.counts = catalog.counts()
            report.elapsed = time.perf_counter() - t0
            return report
        if backend == "gpu":
            from .gpu import execute_on_gpu

            execute_on_gpu(sweep, wanted, catalog, runs_dir, todo, {h: status[h]["attempts"] for h in todo}, report,
                           progress, log, replicas)
        else:
            _execute(sweep, wanted, catalog, runs_dir, todo, {h: status[h]["attempts"] for h in todo}, report,
                     workers, scheduler, client, progress, log, task or execute_run, outcomes)
        report.counts = catalog.counts()
        report.times = _times(catalog, todo)
        report.elapsed = time.perf_counter() - t0
        return report
    finally:
        if catalog is not None:
            catalog.close()
        lock.release()


def _times(catalog, hashes) -> str | None:
    """The estimated against measured time line of the runs ``hashes`` (those done)."""
    from .catalog import time_summary, time_table

    df = catalog.frame()
    return time_summary(time_table(df[df["hash"].isin(set(hashes))])) if not df.empty else None


class _Eta:
    """Time left, from each run's estimated cost (tiltdem.sweeps.estimate) scaled by how long the
    finished runs really took: runs of one sweep differ by orders of magnitude (an instant avalanche
    against a run that extracts every sphere), so counting runs alone would mislead. A finished
    run's regime, extractions and simulated time re-cost the pending seeds of its point
    (``estimate.known_outcomes``)."""

    def __init__(self, configs: dict, todo, n_workers: int, states: Path | None = None, outcomes=None):
        from ..protocol.initial_states import initial_state_key
        from .estimate import run_estimates
        from .stages import stored_keys

        stored = stored_keys(states) if states is not None else set()
        self.configs = configs
        self.outcomes = {k: list(v) for k, v in (outcomes or {}).items()}
        self.est = dict(zip(todo, run_estimates([configs[h] for h in todo], stored=stored, outcomes=self.outcomes)))
        self.point = {h: initial_state_key(configs[h]) for h in todo}
        self.done_est = 0.0
        self.done_wall = 0.0
        self.workers = max(1, n_workers)

    def finished(self, h: str, wall: float | None, summary: dict | None = None) -> None:
        from .estimate import known_outcomes, run_seconds, stage_seconds

        summary = summary or {}
        done = ([(self.configs[h], summary.get("regime"), summary.get("n_extractions"), summary.get("sim_time"))]
                if h in self.point else [])
        learnt = known_outcomes(done)  # {its point: [its outcome]}, or nothing of an unknown regime
        estimate = self.est.pop(h, 0.0)
        if learnt:  # what this run would have been estimated at had its outcome been known: the
            # factor then measures the machine, not the regime (an instant run estimated as a
            # triggered one would otherwise make every other run look 100x cheaper)
            cfg = self.configs[h]
            estimate = run_seconds(cfg, outcomes=learnt)
            if summary.get("initial_state") is not None:  # started from stored stages
                estimate -= stage_seconds(cfg)
        if wall and estimate >= 1.0:  # a run that only read its stored stages tells nothing of the speed
            self.done_est += estimate
            self.done_wall += wall
        for key, outcome in learnt.items():
            self.outcomes.setdefault(key, []).extend(outcome)
            for other in self.est:  # its point's pending seeds start from the stored stages
                if self.point.get(other) == key:
                    cfg = self.configs[other]
                    self.est[other] = run_seconds(cfg, outcomes=self.outcomes) - stage_seconds(cfg)

    def text(self, report, remaining) -> str:
        from .estimate import human

        factor = self.done_wall / self.done_est if self.done_est > 0 else 1.0
        left = sum(self.est.get(h, 0.0) for h in set(remaining)) * factor / self.workers
        return f"{report.done} done, {report.failed} failed, ETA ~{human(left)}"


def _execute(sweep, configs, catalog, runs_dir, todo, attempts, report, workers, scheduler, client, progress, log, task,
             outcomes=None):
    """Submit the runs ``todo`` (keys of ``configs``) to Dask and record each outcome in the catalog."""
    from distributed import Client, wait

    cluster = None
    own_client = client is None
    if own_client:
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError("scheduler", f"cannot connect to {scheduler}: {exc}") from None
        else:
            cluster = _local_cluster(workers)
            client = Client(cluster)
    if importlib.util.find_spec("bokeh") is not None or scheduler:
        report.dashboard = client.dashboard_link
        log(f"Dask dashboard: {report.dashboard}")
    else:
        log("Dask dashboard: not available (install bokeh>=3.1 to get one)")
    n_workers = len(client.scheduler_info().get("workers", {}))
    log(f"Dask scheduler {client.scheduler.address}: {n_workers} worker(s)")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="run", dynamic_ncols=True, desc=sweep.name,
                   bar_format="{desc}: {n}/{total} runs |{bar}| [{elapsed}{postfix}]")
    eta = _Eta(configs, todo, n_workers, runs_dir.parent / INITIAL_STATES, outcomes)
    if bar:
        bar.set_postfix_str(eta.text(report, todo) + " (estimated)")
    futures: dict[Any, str] = {}
    max_attempts = 1 + sweep.retries

    rank = {h: len(todo) - i for i, h in enumerate(todo)}  # Dask runs higher priorities first

    def submit(h: str) -> None:
        cfg = configs[h]
        fut = client.submit(task, cfg.model_dump_json(), str(runs_dir.resolve()), h, priority=rank[h],
                            key=f"tiltdem-run-{h}-{uuid.uuid4().hex[:8]}", pure=False)
        futures[fut] = h
        catalog.mark_submitted(h, estimate=eta.est.get(h))

    running: set[str] = set()
    leftover = {name for name in os.listdir(runs_dir) if PARTIAL in name}  # kept to resume: not started yet
    try:
        for h in todo:
            submit(h)
        report.submitted = len(todo)
        while futures:
            try:
                done, _ = wait(list(futures), timeout=0.5, return_when="FIRST_COMPLETED")
            except TimeoutError:  # distributed's TimeoutError is the builtin one
                done = set()
            # a run has started when its partial folder appears
            started = {name.split(PARTIAL)[0] for name in os.listdir(runs_dir) if PARTIAL in name and name not in leftover}
            for h in (started & set(futures.values())) - running:
                catalog.mark_running(h)
                running.add(h)
            for fut in done:
                # one run is recorded whole (popped and marked done or failed): a Ctrl-C waits for it
                with deferred_interrupt():
                    h = futures.pop(fut)
                    running.discard(h)
                    attempts[h] += 1
                    if fut.status == "finished":
                        res = fut.result()
                        catalog.mark_done(h, res["summary"], res["folder"], res.get("worker"), res.get("started"),
                                          res.get("finished"), attempts=attempts[h])
                        report.done += 1
                        if res.get("resumed_from"):
                            log(f"run {h} resumed from {res['resumed_from']} (resume {res['summary'].get('resumes')})")
                        eta.finished(h, res["summary"].get("wall_time"), res["summary"])
                        if bar:
                            bar.set_postfix_str(eta.text(report, futures.values()), refresh=False)
                            bar.update(1)
                    else:
                        try:
                            exc = fut.exception()
                        except BaseException as lost:  # cancelled: the scheduler dropped it
                            exc = lost
                        final = attempts[h] >= max_attempts
                        catalog.mark_failed(h, _error_text(exc), attempts[h], final)
                        if final:
                            report.failed += 1
                            log(f"run {h} failed ({attempts[h]} attempts): {type(exc).__name__}: {exc}")
                            eta.finished(h, None)
                            if bar:
                                bar.set_postfix_str(eta.text(report, futures.values()), refresh=False)
                                bar.update(1)
                        else:
                            report.retried += 1
                            submit(h)
                        fut.release()
    except KeyboardInterrupt:
        report.interrupted = True
        client.cancel(list(futures))
        catalog.mark_pending(set(futures.values()))
        log(f"interrupted: {report.done} run(s) finished in this call, {len(futures)} back to pending")
        raise
    finally:
        if bar:
            bar.close()
        if own_client:
            client.close()
            if cluster is not None:
                cluster.close()
