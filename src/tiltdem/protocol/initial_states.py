"""Shared initial states: the stages (settle, shake, rest) computed once, and every seed started from them.

The stages use no random number (the extraction RNG is first drawn from at extraction 1), so the
pile at n = 0 is the same for every seed of a point. ``InitialStates(folder)`` stores it, under a key
that hashes exactly the fields that enter the stages and what they write (``config.STAGE_FIELDS``)
with the engine (a state resumes only under the kernels that made it): ``folder/<key>/`` holds what
a run folder holds at its n = 0 checkpoint:

* ``checkpoint.npz``: the scene, the protocol's state (the n = 0 row, the settled pile) and the
  observers' (the collapse frames held, computed), as ``storage.checkpoint`` writes it, in its
  format 4 (which builds from before the frames were held as captures read too), less the RNG state;
* ``run.h5``: the run file so far: the stages' trace, the n = 0 row and snapshot (and, for an
  instant avalanche, its frames);
* ``stages.log``: the lines of run.log the stages wrote;
* ``state.json``: the key, the stage fields' values, the engine, who computed it and how long it
  took, and what the stages left: z_0, N_out(0) and r(0) (r(0) above the threshold: an instant avalanche).

An entry is written to ``folder/.<key>.tmp-*`` and renamed, so it is whole or absent; when two runs
compute the same key at once (seeds of one point on two workers), the first rename wins and the
other's copy is dropped (both are the same bits). ``Experiment(config, initial_state=store)`` starts
from the stored state when there is one (a new run folder gets the stored files, the header of its
own config, and its RNG seeded from its own seed), else computes the stages and stores them.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..config import RunConfig, stage_values
from ..errors import ConfigError
from ..numerics import engine_fingerprint
from ..storage.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from ..storage.output import write_json_atomic
from .observers import CollapseFrames, Observer

FORMAT = 1  # the entry's layout; it enters the key
STATE = "state.json"


def initial_state_key(cfg: RunConfig) -> str:
    """The key of ``cfg``'s initial state: sha256 of the stage fields' values, the engine and the
    entry format, first 16 hex digits."""
    text = json.dumps({"format": FORMAT, "engine": engine_fingerprint(), **stage_values(cfg)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class StoredState:
    """One stored initial state, read back."""

    key: str
    folder: Path
    scene: dict[str, np.ndarray]
    meta: dict[str, Any]
    recent: list
    frames: list
    info: dict[str, Any]

    @property
    def stages_log(self) -> str:
        return (self.folder / "stages.log").read_text(encoding="utf-8")


class InitialStates:
    """A folder of initial states, one sub-folder per key (see the module's docstring)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def path(self, cfg: RunConfig) -> Path:
        return self.folder / initial_state_key(cfg)

    def get(self, cfg: RunConfig) -> StoredState | None:
        """The stored initial state of ``cfg``, or None if there is none. A damaged entry, or one whose
        stage fields differ from ``cfg``'s, is refused with a one-line ConfigError (``initial_state``)."""
        entry = self.path(cfg)
        if not (entry / STATE).exists():
            return None
        try:
            info = json.loads((entry / STATE).read_text())
            scene, meta, recent, frames = read_checkpoint(entry)
        except (OSError, ValueError, CheckpointError) as exc:
            raise ConfigError("initial_state", f"{entry}: damaged stored initial state ({exc}); delete the folder "
                                               "to compute it again") from None
        if info.get("stage_values") != stage_values(cfg) or info.get("engine") != engine_fingerprint():
            raise ConfigError("initial_state", f"{entry}: stored for other stage fields or another engine than its "
                                               "key says; delete the folder to compute it again")
        return StoredState(entry.name, entry, scene, meta, recent, frames, info)

    def put(self, exp, log_from: int) -> Path | None:
        """Store ``exp``'s state now (right after its n = 0 row, a run with a folder), with the part
        of its run.log from byte ``log_from`` on; None if the key is stored already (by another run)."""
        cfg = exp.cfg
        key = initial_state_key(cfg)
        final = self.folder / key
        if final.exists():
            return None
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f".{key}.tmp-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            meta = exp.checkpoint_meta(0)
            recent, frames = meta.pop("recent", []), meta.pop("frames", [])
            del meta["rng"]  # every run seeds its own: the stages draw nothing from it
            # the held frames computed (once per point): the entry an earlier build with this engine wrote and reads
            held = exp.observers.find(CollapseFrames)
            if held is not None:
                frames = held.computed_groups(exp)
            write_checkpoint(tmp, exp.scene.state(), meta, recent, frames, format=4)
            exp.files.h5.flush()
            shutil.copyfile(exp.files.folder / "run.h5", tmp / "run.h5")
            with open(exp.files.folder / "run.log", "rb") as f:
                f.seek(log_from)
                (tmp / "stages.log").write_bytes(f.read())
            row0 = exp.rows[0]  # the n = 0 row: what the stages left (an instant avalanche is every seed's)
            write_json_atomic(tmp / STATE, {
                "key": key, "format": FORMAT, "engine": engine_fingerprint(), "version": __version__,
                "z0": row0.get("z_mean"), "N_out0": row0.get("N_out"), "r0": row0.get("r"),
                "stage_values": stage_values(cfg), "computed_by": {"config_hash": cfg.config_hash(), "seed": cfg.seed,
                                                                   "folder": str(exp.files.folder)},
                "stages_wall_time": exp.clock.wall(), "steps": exp.scene.step,
                "created": datetime.datetime.now().astimezone().isoformat(timespec="seconds")})
            os.rename(tmp, final)
        except Exception:
            shutil.rmtree(tmp, ignore_errors=True)
            if final.exists():  # another run stored the same key first: the same bits
                return None
            raise
        return final


class StoreInitialState(Observer):
    """Stores a run's initial state right after its n = 0 row (a run with a folder that computed its
    stages); before the checkpoints, so that the stored log ends with the n = 0 row."""

    def __init__(self, store: InitialStates):
        self.store = store
        self.log_from = 0  # run.log's size when the stages began

    def ready(self, exp) -> None:
        if exp.files is not None:
            self.log_from = (exp.files.folder / "run.log").stat().st_size

    def after_row(self, exp, n: int) -> None:
        if n != 0 or exp.files is None or exp.resumed is not None:
            return
        try:
            where = self.store.put(exp, self.log_from)
        except Exception as exc:  # the run goes on; only the sharing is lost
            exp.log(f"warning: initial state not stored in {self.store.folder}: {exc}")
            return
        if where is not None:
            exp.log(f"initial state stored as {where.name} in {self.store.folder} (for the other seeds)")
