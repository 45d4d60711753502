"""A sweep's initial states computed before its runs: every point's stages (settle, shake, rest: the
same for all its seeds), once, on the machine's cores (``share_stages``), stored in the sweep's
``initial-states/`` (``protocol.initial_states``).

The GPU backend does this before its ensembles (``sweeps.gpu``); ``tiltdem sweep FILE --stages-only``
does it alone (``run_stages``). An instant avalanche happens in the stages, so once they are stored
the sweep knows every instant point exactly, for every seed (``stored_outcomes``, which the
estimates use): the instant part of a phase diagram costs the stages alone.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable


def compute_initial_state(config_json: str, states: str) -> str:
    """Compute and store the initial state of a run's point on the CPU (its stages, then nothing:
    ``max_extractions = 0``, in a scratch folder). Returns the key (for a spawned process)."""
    from ..config import RunConfig
    from ..protocol.experiment import Experiment
    from ..protocol.initial_states import InitialStates, initial_state_key

    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    cfg = RunConfig.model_validate_json(config_json)
    store = InitialStates(states)
    if store.get(cfg) is None:
        stages_only = RunConfig.build(**{**cfg.model_dump(), "max_extractions": 0})
        scratch = tempfile.mkdtemp(prefix="stages-")
        try:
            Experiment(stages_only, initial_state=store).run(Path(scratch) / "run")
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return initial_state_key(cfg)


def share_stages(configs: dict, states: Path, log: Callable[[str], None], workers: int | None = None) -> dict[str, str]:
    """Store the initial state of every point of ``configs`` (key -> RunConfig) that has none yet
    (``compute_initial_state``), in parallel on ``workers`` spawned processes (default: one per core).
    Returns {run key: error text} for the runs of the points whose stages failed (their runs cannot
    start); a damaged stored state is left to the runs, which then compute their own stages (as on
    the CPU path). Ctrl-C cancels what has not started and ends the processes."""
    from ..protocol.initial_states import STATE, InitialStates, initial_state_key

    store = InitialStates(states)
    missing: dict[str, object] = {}
    runs_of: dict[str, list[str]] = {}
    for h, cfg in configs.items():
        key = initial_state_key(cfg)
        runs_of.setdefault(key, []).append(h)
        if key not in missing and not (store.path(cfg) / STATE).exists():  # as InitialStates.get tells none
            missing[key] = cfg
    failed: dict[str, str] = {}
    if not missing:
        return failed
    n = min(len(missing), workers or os.cpu_count() or 1)
    log(f"computing {len(missing)} initial state(s) on the CPU, {n} process(es)")
    pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = {pool.submit(compute_initial_state, cfg.model_dump_json(), str(states)): key
                   for key, cfg in missing.items()}
        for fut in as_completed(futures):
            key = futures[fut]
            exc = fut.exception()
            if exc is not None:
                log(f"the stages of {key} failed: {type(exc).__name__}: {exc}")
                for h in runs_of[key]:
                    failed[h] = f"its stages failed: {type(exc).__name__}: {exc}"
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list(getattr(pool, "_processes", {}).values()):  # the running stages too
            proc.terminate()
        raise
    pool.shutdown()
    return failed


def stored_keys(states: Path) -> set[str]:
    """The keys of the initial states stored in ``states`` (entries with a ``state.json``; a scratch
    ``.tmp`` folder or a damaged entry holds none)."""
    from ..protocol.initial_states import STATE

    states = Path(states)
    if not states.is_dir():
        return set()
    return {p.name for p in states.iterdir() if not p.name.startswith(".") and (p / STATE).exists()}


def stored_outcomes(configs, states: Path) -> dict[str, list[tuple[str, int]]]:
    """The instant avalanches the stored stages of ``configs``' points hold: initial-state key ->
    [("instant", 0)] for each point whose stored n = 0 row has r(0) above the run's
    ``avalanche_threshold`` (``estimate.known_outcomes``' form; ``stage_table``'s instant rows).
    Entries stored before the state recorded r(0) tell nothing."""
    return {row["key"]: [("instant", 0)] for row in stage_table(configs, states) if row["instant"]}


def stage_table(configs, states: Path) -> list[dict]:
    """One row per point of ``configs`` with a stored initial state: its varied values are the
    caller's; here the key, N0, z_0, N_out(0), r(0) and whether it is an instant avalanche."""
    from ..protocol.initial_states import STATE, initial_state_key

    rows, seen = [], set()
    for cfg in configs:
        key = initial_state_key(cfg)
        if key in seen:
            continue
        seen.add(key)
        try:
            info = json.loads((Path(states) / key / STATE).read_text())
        except (OSError, ValueError):
            continue
        r0 = info.get("r0")
        rows.append({"key": key, "config": cfg, "N0": cfg.n0, "z0": info.get("z0"), "N_out0": info.get("N_out0"),
                     "r0": r0, "instant": None if r0 is None else r0 > cfg.avalanche_threshold,
                     "wall": info.get("stages_wall_time")})
    return rows


def run_stages(sweep, workers: int | None = None, log: Callable[[str], None] = print) -> tuple[list[dict], int]:
    """Compute and store the initial state of every point of ``sweep`` that has none (in its folder's
    ``initial-states/``; ``share_stages``), and return ``stage_table`` of its points and the number of
    runs whose point's stages failed. No run is started and the catalog is not touched: ``tiltdem
    sweep`` later starts every seed from them."""
    from ..errors import ConfigError
    from .keys import run_key
    from .runner import INITIAL_STATES

    states = Path(sweep.out) / INITIAL_STATES
    try:
        states.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("out", f"cannot write to {sweep.out}: {exc.strerror or exc}") from None
    failed = share_stages({run_key(c): c for c in sweep.runs}, states, log, workers)
    if failed:
        log(f"{len(failed)} run(s) of points whose stages failed: their sweep runs will compute them again")
    return stage_table(sweep.runs, states), len(failed)
