"""One run of a sweep, as a worker executes it: the ordinary single-run code, written atomically.

The run writes into ``<runs>/<key>.partial-<token>`` and, once it has completed, that folder is
renamed to ``<runs>/<key>`` (``key``: ``RunConfig.config_hash()``, ``tiltdem.sweeps.keys``). A folder named by the bare
key is therefore always a finished run
(``summary.json`` with ``status = "completed"``); a killed or failed attempt leaves only a
``.partial-*`` folder. The token is fresh for every attempt.

Resuming (``claim_partial``): an attempt first looks for a ``<key>.partial-*`` folder of an earlier
attempt that holds a usable checkpoint (same engine, same identity) and continues the one furthest
along, bit for bit, with its own config (which may differ only in fields that do not change the
results, e.g. threads); the summary's ``resumes`` counts it. What is guaranteed: a partial folder is
written by one attempt at a time. Every attempt holds an exclusive lock (``flock``) on its folder's
``attempt.lock`` from before its first file until it ends; the OS frees it when the process dies,
SIGKILL included. Another attempt continues a folder only after taking that lock (so its writer has
ended) and renaming the folder to its own token while holding it, so no two attempts share a folder,
and a stray attempt still writing (a worker busy after its client was killed) is never continued nor
cleared: the new attempt runs beside it, and whichever completes first gives the finished folder
(the same bits). This needs a file system where ``flock`` works across the hosts (as the catalog's
lock does), and one attempt per worker process (on NFS, Linux's flock becomes a POSIX lock, which is
per process: two threads of one worker could both take a folder; the local cluster runs one thread
per worker). A partial whose run completed but was not renamed (its worker died in between) is
renamed into place (``adopt_completed``), never run again. A partial that cannot be continued (no
checkpoint, another engine or config, damage) is passed over (and removed if it was taken and failed
to resume), the run starts afresh, and run.log says why; ``clear_partials`` removes such partials,
and the superseded ones, when a sweep starts.
Every fresh attempt starts from the initial state of its point stored in ``<sweep>/initial-states``
(``protocol.initial_states``; ``INITIAL_STATES``), and the first of a point to run stores it there.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import time
import uuid
from pathlib import Path
from typing import IO, Any

from .keys import key_of_config, run_key

PARTIAL = ".partial-"
INITIAL_STATES = "initial-states"  # the sweep folder's store of initial states, next to runs/
LOCK = "attempt.lock"  # in a partial folder: held by the attempt writing it


def _one_thread() -> None:
    """One Numba thread per worker process (the cluster runs one process per core).

    A spawned worker re-imports the client's ``__main__`` (and with it tiltdem and Numba) before the
    nanny applies the worker's environment, so Numba first read NUMBA_NUM_THREADS without it. Reload
    Numba's config before its thread pool starts, or the first compilation in this process would
    fail with "Cannot set NUMBA_NUM_THREADS to a different value once the threads have been
    launched"."""
    import numba
    from numba.core import config
    from numba.np.ufunc import parallel

    if not parallel._is_initialized:
        config.reload_config()
    numba.set_num_threads(1)


def read_completed(folder: Path, key: str | None = None) -> dict[str, Any] | None:
    """The summary of a finished run folder, or None if it is not one (or not of the run ``key``)."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if summary.get("status") != "completed":
        return None
    if key is not None and key_of_config(summary.get("config")) != key:
        return None
    return summary


def execute_run(config_json: str, runs_dir: str, key: str, stepper=None, backend: str = "cpu") -> dict[str, Any]:
    """Run one config into ``runs_dir/<key>`` atomically, continuing an interrupted attempt's partial
    folder if one can be (module docstring); return its summary, where it ran, and ``resumed_from``
    (the partial folder continued, or None) and ``notes`` (partials passed over, and why).
    ``stepper``, ``backend``: what steps its scene (``Scene.stepper``; None: the CPU loop) and its name
    for the summary (``tiltdem.ensemble`` gives both for the GPU).

    Raises whatever the run raises (the client records it as a failure)."""
    from ..config import RunConfig

    if stepper is None:
        _one_thread()
    started = time.time()
    cfg = RunConfig.model_validate_json(config_json)
    if run_key(cfg) != key:
        raise RuntimeError(f"run key mismatch: {run_key(cfg)} != {key}")
    runs = Path(runs_dir)
    final = runs / key
    summary = read_completed(final, key)
    resumed_from, notes = None, []
    if summary is None:
        summary, resumed_from, notes = run_attempt(cfg, runs, key, stepper, backend)
    return {"summary": summary, "folder": str(final), "worker": f"{socket.gethostname()}:{os.getpid()}",
            "started": started, "finished": time.time(), "resumed_from": resumed_from, "notes": notes}


# ---------------------------------------------------------------------- continuing interrupted attempts
def lock_attempt(folder: Path) -> IO | None:
    """Take the exclusive lock of the attempt writing ``folder`` (``folder/attempt.lock``, created if
    missing); the open file holding it, or None if another process holds it or the folder is gone."""
    try:
        fh = open(folder / LOCK, "a")
    except (FileNotFoundError, NotADirectoryError):
        return None
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    return fh


def resumable(folder: Path, key: str) -> tuple[int, str | None]:
    """(the step of its checkpoint, None) for a partial folder of the run ``key`` whose checkpoint a
    resume can use (same engine and identity), else (-1, why not). Reads the checkpoint's meta only:
    ``Experiment.resume`` checks the rest."""
    from ..numerics import engine_fingerprint
    from ..storage.checkpoint import CheckpointError, has_checkpoint, read_checkpoint_meta

    if not has_checkpoint(folder):
        return -1, "no checkpoint"
    try:
        meta = read_checkpoint_meta(folder)
    except CheckpointError as exc:
        return -1, str(exc)
    if meta.get("engine") != engine_fingerprint():
        return -1, f"checkpoint of engine {meta.get('engine')}, this is engine {engine_fingerprint()}"
    if key_of_config(meta.get("config")) != key:
        return -1, "checkpoint of another config"
    return int(meta.get("step", 0)), None


def partials_of(runs: Path, key: str) -> list[Path]:
    """The partial folders of the run ``key``."""
    return sorted(p for p in runs.glob(f"{key}{PARTIAL}*") if p.is_dir())


def claim_partial(cfg, runs: Path, key: str, partial: Path):
    """Continue an earlier attempt of ``key``: lock its partial folder (furthest along first), resume it
    with ``cfg``, rename it to ``partial``. Returns (the lock, the Experiment, the folder's old name),
    or (None, None, None) if none can be continued, and the notes on those passed over."""
    from ..errors import ConfigError
    from ..protocol.experiment import Experiment

    notes, ranked = [], []
    for folder in partials_of(runs, key):
        step, why = resumable(folder, key)
        if why is None:
            ranked.append((step, folder))
        else:
            notes.append(f"{folder.name} not resumed: {why}")
    for _, folder in sorted(ranked, key=lambda c: c[0], reverse=True):
        lock = lock_attempt(folder)
        if lock is None:
            notes.append(f"{folder.name} not resumed: in use by another attempt")
            continue
        try:
            exp = Experiment.resume(folder, config=cfg)
            os.rename(folder, partial)  # ours now: under this attempt's token
        except Exception as exc:  # damaged beyond its meta: we hold it, and it is of no use to anyone
            notes.append(f"{folder.name} not resumed, removed: {exc if isinstance(exc, ConfigError) else repr(exc)}")
            shutil.rmtree(folder, ignore_errors=True)
            lock.close()
            continue
        except BaseException:
            lock.close()
            raise
        return (lock, exp, folder.name), notes
    return (None, None, None), notes


def start_attempt(cfg, runs: Path, key: str, partial: Path):
    """This attempt's Experiment, to run into its own folder ``partial``, and the lock it holds on it:
    an earlier attempt continued (``claim_partial``) or a new run. Returns (lock, experiment,
    resumed_from, notes)."""
    from ..errors import ConfigError
    from ..protocol.experiment import Experiment
    from ..protocol.initial_states import InitialStates

    (lock, exp, resumed_from), notes = claim_partial(cfg, runs, key, partial)
    if exp is None:
        partial.mkdir(parents=True)
        lock = lock_attempt(partial)
        if lock is None:  # pragma: no cover - a folder of a fresh token
            raise RuntimeError(f"cannot lock the new run folder {partial}")
        try:
            exp = Experiment(cfg, initial_state=InitialStates(runs.parent / INITIAL_STATES))
        except ConfigError as exc:  # a damaged stored initial state: compute the stages (no sharing)
            exp = Experiment(cfg)
            notes.append(f"{exc}; the stages computed again, not shared")
        notes = [f"{note}; started afresh" if "not resumed" in note else note for note in notes]
    exp.warnings += notes  # into run.log
    return lock, exp, resumed_from, notes


def adopt_completed(runs: Path, key: str) -> dict[str, Any] | None:
    """A partial folder of ``key`` whose run completed but was not renamed (its worker died in
    between): renamed to ``runs/<key>`` under its lock (dropped if that holds a completed run
    already). Its summary, or None if there is none."""
    final = runs / key
    for folder in partials_of(runs, key):
        lock = lock_attempt(folder)
        if lock is None:
            continue
        try:
            summary = read_completed(folder, key)
            if summary is None:
                continue
            if read_completed(final, key) is None:
                if final.exists():
                    shutil.rmtree(final)
                os.rename(folder, final)
                (final / LOCK).unlink(missing_ok=True)
            else:
                shutil.rmtree(folder, ignore_errors=True)
            return summary
        finally:
            lock.close()
    return None


def run_attempt(cfg, runs: Path, key: str, stepper=None, backend: str = "cpu") -> tuple[dict[str, Any], str | None,
                                                                                       list[str]]:
    """One attempt at the run ``key``: in a partial folder of a fresh token (an earlier attempt's,
    continued, or a new one), renamed to ``runs/<key>`` once completed; its scene stepped by
    ``stepper`` (``execute_run``). Returns (its summary, resumed_from, notes)."""
    final = runs / key
    adopted = adopt_completed(runs, key)
    if adopted is not None:
        return adopted, None, ["a completed attempt that was not renamed: kept"]
    partial = runs / f"{key}{PARTIAL}{uuid.uuid4().hex[:8]}"
    lock, exp, resumed_from, notes = start_attempt(cfg, runs, key, partial)
    exp.scene.stepper, exp.backend = stepper, backend
    try:
        summary = exp.run(partial).summary
        if summary.get("status") != "completed":  # pragma: no cover - Experiment.run raises instead
            raise RuntimeError(f"run ended with status {summary.get('status')!r}")
        if read_completed(final, key) is not None:  # another attempt finished first: keep it
            shutil.rmtree(partial, ignore_errors=True)
        else:
            if final.exists():
                shutil.rmtree(final)
            os.rename(partial, final)
            (final / LOCK).unlink(missing_ok=True)  # after the rename: a claimer never finds it free
    finally:
        lock.close()
    return summary, resumed_from, notes


def clear_partials(runs: Path) -> dict[str, int]:
    """When a sweep starts: remove the partial folders that no attempt can continue; keep, for each
    run, the resumable one furthest along and any that an attempt still holds (a stray still writing).
    Returns how many were kept and removed."""
    counts = {"kept": 0, "removed": 0}
    groups: dict[str, list[Path]] = {}
    for p in runs.iterdir():
        if PARTIAL in p.name and p.is_dir():
            groups.setdefault(p.name.split(PARTIAL)[0], []).append(p)
    for key in list(groups):
        if adopt_completed(runs, key) is not None:  # a completed run left unrenamed: it is the run
            counts["kept"] += 1
            groups[key] = partials_of(runs, key)
    for key, folders in groups.items():
        free = {}  # the folders no attempt holds, locked while we decide
        for f in folders:
            lock = lock_attempt(f)
            if lock is None:  # held by a live attempt (or gone)
                counts["kept"] += int(f.exists())
            else:
                free[f] = lock
        steps = {f: resumable(f, key)[0] for f in free}
        best = max(free, key=lambda f: steps[f], default=None)
        for f, lock in free.items():
            if f == best and steps[f] >= 0:
                counts["kept"] += 1
            else:
                shutil.rmtree(f, ignore_errors=True)
                counts["removed"] += 1
            lock.close()
    return counts
