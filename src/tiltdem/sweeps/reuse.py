"""Runs shared between sweep folders: a run that another sweep folder has done is copied, not run again.

A run is its config and seed (``RunConfig.config_hash``, the catalog's key), and a run gives the
same bits every time under the same kernels (the engine fingerprint; on the GPU also the device
kernels') and backend. So a run that another sweep folder holds, finished under this tiltdem's
engine and on this sweep's backend, is the run this sweep would make: ``copy_run`` copies its
folder into this sweep's ``runs/`` (the copy's summary.json gets ``reused_from``: the folder it was
first made in) and the catalog adopts it. A point's stored initial state is copied the same way
when this folder has none (``copy_states``): its other seeds then start from it instead of
computing the stages.

Where from (``reuse_sources``): by default every other sweep folder beside this one (the folders in
the same parent folder with a catalog.sqlite, or with an initial-states/ of stored stages, as
``--stages-only`` leaves: ``runs/fig2b`` for ``runs/fig2a``); ``tiltdem sweep --reuse FOLDER``
names them instead, ``--no-reuse`` turns it off. In the shipped campaign, fig2a and fig6 are parts
of fig2b, and fig2c, fig7 and fig8 share a row or a point with it or with each other: 15.5 of its
74.6 one-core hours (docs/performance.md, "The whole campaign"). Only what is done when a sweep
starts is copied: two sweeps running side by side share nothing.

Not in a run's key, so the copy keeps the source's: the output cadences (``snapshot_every``,
``checkpoint_every``, ...). Not covered by the engine fingerprint (``numerics.engine_fingerprint``):
the CPU, the Numba version and the Python that drives the kernels; a run folder brought from
another machine is reused as well, as a catalog resumed there would be.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import uuid
from pathlib import Path
from typing import Callable

from ..numerics import engine_fingerprint
from ..storage.output import write_json_atomic
from .catalog import catalog_path
from .runner import INITIAL_STATES, lock_attempt, partials_of, read_completed

REUSED_FROM = "reused_from"  # summary.json of a copied run: the run folder it was first made in
COPYING = ".reuse-"  # runs/.<key>.reuse-<token>: a copy being made (prepare() clears a killed one's)


def is_source(folder: Path) -> bool:
    """A folder runs or initial states can be copied from: a sweep folder (catalog.sqlite) or one
    holding stored stages (initial-states/, as ``--stages-only`` leaves)."""
    return catalog_path(folder).is_file() or (Path(folder) / INITIAL_STATES).is_dir()


def reuse_sources(folder: Path, reuse: bool | list[str | Path] = True) -> list[Path]:
    """The folders a sweep into ``folder`` takes runs and states from: ``reuse`` True, the other
    sweep folders beside it; False or empty, none; a list, those (``folder`` itself left out)."""
    here = Path(folder).resolve()
    if reuse is True:
        parent = Path(folder).parent  # as given (relative paths stay relative in what is printed)
        try:
            candidates = sorted(p for p in parent.iterdir() if p.is_dir()) if parent.is_dir() else []
        except OSError:  # an unreadable parent: nothing to copy from
            candidates = []
    elif not reuse:
        return []
    else:
        candidates = [Path(p) for p in reuse]
    return [p for p in candidates if p.resolve() != here and is_source(p)]


def _done_folders(source: Path, log: Callable[[str], None] | None = None) -> dict[str, Path]:
    """The done runs of the sweep folder ``source``: {key: run folder}, read without taking its lock
    (SQLite lets a reader in beside the writer); {} if it has no catalog or it cannot be read."""
    path = catalog_path(source)
    if not path.is_file():
        return {}
    try:
        db = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True, timeout=5.0)
        try:
            rows = db.execute("SELECT hash, folder FROM runs WHERE status = 'done'").fetchall()
        finally:
            db.close()
    except sqlite3.Error as exc:
        if log:
            log(f"reuse: {path} not read ({exc}); nothing copied from it")
        return {}
    return {h: (source / rel if rel else source / "runs" / h) for h, rel in rows}


def find_runs(keys, sources: list[Path], backend: str = "cpu",
              log: Callable[[str], None] | None = None) -> dict[str, tuple[Path, Path, dict]]:
    """The runs among ``keys`` that a source has done under this engine (and, on the GPU, these
    device kernels) and on ``backend``: {key: (the source folder, its run folder, its summary)},
    from the first source that has it."""
    engine = engine_fingerprint()
    device = None
    if backend == "gpu":
        from ..ensemble.kernel import device_fingerprint  # reads the sources: compiles nothing

        device = device_fingerprint()
    wanted = set(keys)
    found: dict[str, tuple[Path, Path, dict]] = {}
    for source in sources:
        if not wanted - set(found):
            break
        for h, run in _done_folders(source, log).items():
            if h not in wanted or h in found:
                continue
            summary = read_completed(run, h)
            if (summary is not None and summary.get("engine") == engine and summary.get("backend", "cpu") == backend
                    and (device is None or summary.get("engine_gpu") == device)):
                found[h] = (source, run, summary)
    return found


def copy_run(source_run: Path, runs_dir: Path, key: str) -> dict:
    """Copy the finished run folder ``source_run`` to ``runs_dir/<key>`` (whole or not at all: copied
    under a temporary name, then renamed) and return its summary, which records ``reused_from`` (the
    folder the run was made in: a copy's source is kept). An unfinished ``runs_dir/<key>`` is
    replaced (an attempt would delete it too)."""
    final = runs_dir / key
    tmp = runs_dir / f".{key}{COPYING}{uuid.uuid4().hex[:8]}"
    try:
        shutil.copytree(source_run, tmp)
        summary = json.loads((tmp / "summary.json").read_text())
        summary.setdefault(REUSED_FROM, str(Path(source_run).resolve()))
        write_json_atomic(tmp / "summary.json", summary)
        if final.exists() and read_completed(final, key) is None:
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for partial in partials_of(runs_dir, key):  # an interrupted attempt of it is no longer needed
        lock = lock_attempt(partial)
        if lock is not None:  # else a live attempt holds it (a stray): left to clear_partials
            shutil.rmtree(partial, ignore_errors=True)
            lock.close()
    return summary


def clear_copies(runs_dir: Path) -> int:
    """Remove the copies a killed sweep was making (``runs/.<key>.reuse-*``); return how many."""
    stale = [p for p in runs_dir.glob(f".*{COPYING}*") if p.is_dir()]
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return len(stale)


def stored_in(sources: list[Path]) -> set[str]:
    """The keys of the initial states the ``sources`` have stored."""
    from .stages import stored_keys

    return set().union(*(stored_keys(Path(s) / INITIAL_STATES) for s in sources)) if sources else set()


def copy_states(point_keys, sources: list[Path], states: Path) -> int:
    """Copy into ``states`` the initial states of ``point_keys`` that it lacks and a source has
    stored (the state's key holds the engine); return how many."""
    from .stages import stored_keys

    missing = set(point_keys) - stored_keys(states)
    copied = 0
    for source in sources:
        if not missing:
            break
        for key in sorted(missing & stored_keys(Path(source) / INITIAL_STATES)):
            states.mkdir(parents=True, exist_ok=True)
            tmp = states / f".{key}.tmp-{uuid.uuid4().hex[:8]}"  # the InitialStates naming: prepare() clears leftovers
            try:
                shutil.copytree(Path(source) / INITIAL_STATES / key, tmp)
                os.rename(tmp, states / key)
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
                continue
            missing.discard(key)
            copied += 1
    return copied


def reuse_into(catalog, runs_dir: Path, wanted: dict, pending, sources: list[Path], backend: str,
               log: Callable[[str], None]) -> int:
    """Copy the ``pending`` runs (keys of ``wanted``, key -> RunConfig) that the ``sources`` have
    done, record them done in ``catalog``, copy the initial states the rest need; return the number
    of runs copied."""
    from ..protocol.initial_states import initial_state_key

    if not sources or not pending:
        return 0
    copied: dict[Path, int] = {}
    done = set()
    for h, (source, run, _) in find_runs(pending, sources, backend, log).items():
        if (summary := read_completed(runs_dir / h, h)) is None:
            try:
                summary = copy_run(run, runs_dir, h)
            except (OSError, ValueError) as exc:
                log(f"reuse: run {h} not copied from {run} ({exc}); it runs here")
                continue
            copied[source] = copied.get(source, 0) + 1
        catalog.mark_done(h, summary, runs_dir / h, worker="reused" if summary.get(REUSED_FROM) else None,
                          attempts=0)
        done.add(h)
    left = [h for h in pending if h not in done]
    n_states = copy_states({initial_state_key(wanted[h]) for h in left}, sources, runs_dir.parent / INITIAL_STATES)
    if copied or n_states:
        where = ", ".join(f"{n} from {folder}" for folder, n in copied.items()) or "none"
        log(f"reuse: {sum(copied.values())} done run(s) copied ({where}; done there under this engine: the same "
            f"bits), {n_states} initial state(s) copied; --no-reuse runs everything here")
    return sum(copied.values())
