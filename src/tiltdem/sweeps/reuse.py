"""Runs shared between sweep folders: a run that another sweep folder has done is copied, not run again.

A run is its config and seed (``RunConfig.config_hash``, the catalog's key), and a run gives the
same bits every time under the same kernels (the engine fingerprint) and backend. So a run that
another sweep folder holds, finished under this tiltdem's engine and on this sweep's backend, is
the run this sweep would make: ``copy_run`` copies its folder into this sweep's ``runs/`` (the
copy's summary.json gets ``reused_from``: the folder it was copied from) and the catalog adopts it.
A point's stored initial state is copied the same way when this folder has none
(``copy_states``): its other seeds then start from it instead of computing the stages.

Where from (``reuse_sources``): by default every other sweep folder beside this one (the folders
with a catalog.sqlite in the same parent folder: ``runs/fig2b`` for ``runs/fig2a``); ``tiltdem
sweep --reuse FOLDER`` names them instead, ``--no-reuse`` turns it off. In the shipped campaign,
fig2a and fig6 are parts of fig2b, and fig2c, fig7 and fig8 share a row or a point with it or
with each other: 15.5 of its 74.6 one-core hours (docs/performance.md, "The whole campaign").

Not covered by the engine fingerprint (``numerics.engine_fingerprint``): the CPU, the Numba version
and the Python that drives the kernels; a run folder brought from another machine is reused as
well, as a catalog resumed there would be.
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
from .runner import INITIAL_STATES, read_completed

REUSED_FROM = "reused_from"  # summary.json of a copied run: the run folder it was copied from


def reuse_sources(folder: Path, reuse: bool | list[str | Path] = True) -> list[Path]:
    """The sweep folders a sweep into ``folder`` takes runs from: ``reuse`` True, the other sweep
    folders beside it (with a catalog); False or empty, none; a list, those (this folder left out)."""
    here = Path(folder).resolve()
    if reuse is True:
        parent = Path(folder).parent  # as given (relative paths stay relative in what is printed)
        candidates = sorted(p for p in parent.iterdir() if p.is_dir()) if parent.is_dir() else []
    elif not reuse:
        return []
    else:
        candidates = [Path(p) for p in reuse]
    return [p for p in candidates if catalog_path(p).is_file() and p.resolve() != here]


def _done_folders(source: Path) -> dict[str, Path]:
    """The done runs of the sweep folder ``source``: {key: run folder}, read without taking its lock
    (SQLite lets a reader in beside the writer); {} if its catalog cannot be read."""
    try:
        db = sqlite3.connect(f"file:{catalog_path(source).resolve()}?mode=ro", uri=True, timeout=5.0)
        try:
            rows = db.execute("SELECT hash, folder FROM runs WHERE status = 'done'").fetchall()
        finally:
            db.close()
    except sqlite3.Error:
        return {}
    return {h: (source / rel if rel else source / "runs" / h) for h, rel in rows}


def find_runs(keys, sources: list[Path], backend: str = "cpu") -> dict[str, tuple[Path, Path]]:
    """The runs among ``keys`` that a source sweep folder has done under this engine and on
    ``backend``: {key: (the source folder, its run folder)}, from the first source that has it."""
    engine = engine_fingerprint()
    wanted = set(keys)
    found: dict[str, tuple[Path, Path]] = {}
    for source in sources:
        if not wanted - set(found):
            break
        for h, run in _done_folders(source).items():
            if h not in wanted or h in found:
                continue
            summary = read_completed(run, h)
            if summary is not None and summary.get("engine") == engine and summary.get("backend", "cpu") == backend:
                found[h] = (source, run)
    return found


def copy_run(source_run: Path, runs_dir: Path, key: str) -> dict:
    """Copy the finished run folder ``source_run`` to ``runs_dir/<key>`` (whole or not at all: copied
    under a temporary name, then renamed) and return its summary, which records ``reused_from``."""
    tmp = runs_dir / f".{key}.reuse-{uuid.uuid4().hex[:8]}"
    try:
        shutil.copytree(source_run, tmp)
        summary = json.loads((tmp / "summary.json").read_text())
        summary[REUSED_FROM] = str(Path(source_run).resolve())
        write_json_atomic(tmp / "summary.json", summary)
        os.rename(tmp, runs_dir / key)  # fails if the run's folder appeared meanwhile
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def copy_states(point_keys, sources: list[Path], states: Path) -> int:
    """Copy into ``states`` the initial states of ``point_keys`` that it lacks and a source sweep
    folder has (the state's key holds the engine); return how many."""
    from .stages import stored_keys

    missing = set(point_keys) - stored_keys(states)
    copied = 0
    for source in sources:
        if not missing:
            break
        for key in sorted(missing & stored_keys(source / INITIAL_STATES)):
            states.mkdir(parents=True, exist_ok=True)
            tmp = states / f".{key}.tmp-{uuid.uuid4().hex[:8]}"  # the InitialStates naming: prepare() clears leftovers
            try:
                shutil.copytree(source / INITIAL_STATES / key, tmp)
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
    found = find_runs(pending, sources, backend)
    copied: dict[Path, int] = {}
    done = set()
    for h, (source, run) in found.items():
        try:
            summary = copy_run(run, runs_dir, h)
        except OSError as exc:
            log(f"reuse: run {h} not copied from {run} ({exc}); it runs here")
            continue
        catalog.mark_done(h, summary, runs_dir / h, worker="reused", attempts=0)
        copied[source] = copied.get(source, 0) + 1
        done.add(h)
    left = [h for h in pending if h not in done]
    n_states = copy_states({initial_state_key(wanted[h]) for h in left}, sources, runs_dir.parent / INITIAL_STATES)
    if copied or n_states:
        where = ", ".join(f"{n} from {folder}" for folder, n in copied.items()) or "none"
        log(f"reuse: {sum(copied.values())} done run(s) copied ({where}; done there under this engine: the same "
            f"bits), {n_states} initial state(s) copied; --no-reuse runs everything here")
    return sum(copied.values())
