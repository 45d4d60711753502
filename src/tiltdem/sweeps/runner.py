"""One run of a sweep, as a worker executes it: the ordinary single-run code, written atomically.

The run writes into ``<runs>/<key>.partial-<token>`` and, once it has completed, that folder is
renamed to ``<runs>/<key>`` (``key``: ``RunConfig.config_hash()``, ``tiltdem.sweeps.keys``). A folder named by the bare
key is therefore always a finished run
(``summary.json`` with ``status = "completed"``); a killed or failed attempt leaves only a
``.partial-*`` folder, which the next sweep clears. The token is fresh for every attempt, so a
stray attempt (a worker still busy after its client was killed) never writes into another's folder.
Every run starts from the initial state of its point stored in ``<sweep>/initial-states``
(``protocol.initial_states``; ``INITIAL_STATES``), and the first of a point to run stores it there.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
import uuid
from pathlib import Path
from typing import Any

from .keys import key_of_config, run_key

PARTIAL = ".partial-"
INITIAL_STATES = "initial-states"  # the sweep folder's store of initial states, next to runs/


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


def execute_run(config_json: str, runs_dir: str, key: str) -> dict[str, Any]:
    """Run one config into ``runs_dir/<key>`` atomically; return its summary and where it ran.

    Raises whatever the run raises (the client records it as a failure)."""
    from ..config import RunConfig
    from ..protocol.experiment import run_experiment
    from ..protocol.initial_states import InitialStates

    _one_thread()
    started = time.time()
    cfg = RunConfig.model_validate_json(config_json)
    if run_key(cfg) != key:
        raise RuntimeError(f"run key mismatch: {run_key(cfg)} != {key}")
    runs = Path(runs_dir)
    final = runs / key
    summary = read_completed(final, key)
    if summary is None:
        partial = runs / f"{key}{PARTIAL}{uuid.uuid4().hex[:8]}"
        result = run_experiment(cfg, out=partial, initial_state=InitialStates(runs.parent / INITIAL_STATES))
        summary = result.summary
        if summary.get("status") != "completed":  # pragma: no cover - run_experiment raises instead
            raise RuntimeError(f"run ended with status {summary.get('status')!r}")
        if read_completed(final, key) is not None:  # another attempt finished first: keep it
            shutil.rmtree(partial, ignore_errors=True)
        else:
            if final.exists():
                shutil.rmtree(final)
            os.rename(partial, final)
    return {"summary": summary, "folder": str(final), "worker": f"{socket.gethostname()}:{os.getpid()}",
            "started": started, "finished": time.time()}
