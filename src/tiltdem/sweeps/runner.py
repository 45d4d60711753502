"""One run of a sweep, as a worker executes it: the ordinary single-run code, written atomically.

The run writes into ``<runs>/<hash>.partial-<token>`` and, once it has completed, that folder is
renamed to ``<runs>/<hash>``. A folder named by the bare hash is therefore always a finished run
(``summary.json`` with ``status = "completed"``); a killed or failed attempt leaves only a
``.partial-*`` folder, which the next sweep clears. The token is fresh for every attempt, so a
stray attempt (a worker still busy after its client was killed) never writes into another's folder.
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

PARTIAL = ".partial-"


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


def read_completed(folder: Path, config_hash: str | None = None) -> dict[str, Any] | None:
    """The summary of a finished run folder, or None if it is not one (or not of this config)."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if summary.get("status") != "completed":
        return None
    if config_hash is not None and summary.get("config_hash") != config_hash:
        return None
    return summary


def execute_run(config_json: str, runs_dir: str, config_hash: str) -> dict[str, Any]:
    """Run one config into ``runs_dir/<hash>`` atomically; return its summary and where it ran.

    Raises whatever the run raises (the client records it as a failure)."""
    from ..config import RunConfig
    from ..protocol.experiment import run_experiment

    _one_thread()
    started = time.time()
    cfg = RunConfig.model_validate_json(config_json)
    if cfg.config_hash() != config_hash:
        raise RuntimeError(f"config hash mismatch: {cfg.config_hash()} != {config_hash}")
    runs = Path(runs_dir)
    final = runs / config_hash
    summary = read_completed(final, config_hash)
    if summary is None:
        partial = runs / f"{config_hash}{PARTIAL}{uuid.uuid4().hex[:8]}"
        result = run_experiment(cfg, out=partial)
        summary = result.summary
        if summary.get("status") != "completed":  # pragma: no cover - run_experiment raises instead
            raise RuntimeError(f"run ended with status {summary.get('status')!r}")
        if read_completed(final, config_hash) is not None:  # another attempt finished first: keep it
            shutil.rmtree(partial, ignore_errors=True)
        else:
            if final.exists():
                shutil.rmtree(final)
            os.rename(partial, final)
    return {"summary": summary, "folder": str(final), "worker": f"{socket.gethostname()}:{os.getpid()}",
            "started": started, "finished": time.time()}
