"""Checkpoints for exact restarts: ``RUN/checkpoint.npz``, written atomically between extractions.

A checkpoint holds the scene's state (``Scene.state()``: the fields of the engine's bundles that
``engine.state.SAVED`` lists, as "scene__spheres.pos", ...: positions, velocities, spins, the
tangential springs of every sphere-sphere, floor and fence contact, the neighbour lists and their
reference positions, the step counters, the energy balance's accumulators, so that a resumed run
continues the same totals), the extraction RNG's state, the table rows so far, the snapshots and
collapse frames still held in memory (the frames as the scene's captures,
``observers.states.CollapseFrames``), the config, its hash, the tiltdem version and the engine
fingerprint (a resume needs the same engine: ``numerics.engine_fingerprint``). It is a NumPy ``.npz``
(no pickle): arrays by name, plus one JSON string ``meta``. Written to ``checkpoint.npz.tmp`` and
renamed, so a kill at any moment leaves either the old or the new checkpoint, never half of one.
Checkpoints are taken at the end of an extraction's interval; a run killed mid-interval repeats
at most ``checkpoint_every`` intervals, and computes them again identically.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError

# 5: the collapse frames held as the captures of each interval, stacked (observers.states); 4: sleeping
# spheres ("sleep.*"), counts.sphere_steps; 3: the state as named bundles ("spheres.pos", ...;
# engine.state.SAVED); 2: energy accumulators. This build reads 4 and 5 (a 4 holds computed frames,
# which it writes as they are) and writes 5, or 4 where every held frame is a computed one (the
# initial-state stores, which an earlier build with the same engine may read).
FORMAT = 5
READS = (4, 5)
NAME = "checkpoint.npz"


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used: missing, damaged, or from another config or engine (a
    ``ConfigError`` of the parameter ``resume``: the run given to resume)."""

    def __init__(self, message: str):
        super().__init__("resume", message)


def has_checkpoint(folder: Path) -> bool:
    """True if ``folder`` holds a checkpoint to resume from."""
    return (Path(folder) / NAME).exists()


# what np.load and the JSON meta raise for a damaged file
DAMAGED = (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError)


def _damaged(path: Path, exc: Exception) -> CheckpointError:
    return CheckpointError(f"{path}: damaged checkpoint ({type(exc).__name__}: {exc})")


def _checked_meta(data, path: Path) -> dict[str, Any]:
    """The JSON meta of an open checkpoint, refused if it is of another format."""
    meta = json.loads(str(data["meta"]))
    if meta.get("format") not in READS:
        raise CheckpointError(f"{path}: checkpoint format {meta.get('format')}, this tiltdem reads "
                              f"{' and '.join(str(f) for f in READS)}")
    return meta


def read_checkpoint_meta(folder: Path) -> dict[str, Any]:
    """The meta of ``folder/checkpoint.npz`` (who wrote it, its config, n and step) without its arrays."""
    path = Path(folder) / NAME
    try:
        with np.load(path, allow_pickle=False) as data:
            return _checked_meta(data, path)
    except CheckpointError:
        raise
    except DAMAGED as exc:
        raise _damaged(path, exc) from None


def _pack_states(prefix: str, states: list[dict[str, Any]], arrays: dict[str, np.ndarray]) -> list[dict]:
    meta = []
    for k, st in enumerate(states):
        scalars = {}
        for key, value in st.items():
            if isinstance(value, np.ndarray):
                arrays[f"{prefix}{k}__{key}"] = value
            else:
                scalars[key] = value
        meta.append(scalars)
    return meta


def _unpack_states(prefix: str, meta: list[dict], data) -> list[dict[str, Any]]:
    out = []
    for k, scalars in enumerate(meta):
        st = dict(scalars)
        head = f"{prefix}{k}__"
        for name in data.files:
            if name.startswith(head):
                st[name[len(head):]] = data[name]
        out.append(st)
    return out


def write_checkpoint(folder: Path, scene_state: dict[str, np.ndarray], meta: dict[str, Any],
                     recent: list[dict[str, Any]], frames: list[list[dict[str, Any]]], format: int = FORMAT) -> Path:
    """Write ``folder/checkpoint.npz`` atomically (``format`` 4 only if ``frames`` are computed frames)."""
    if format not in READS:
        raise ValueError(f"format = {format}: this tiltdem writes {' or '.join(str(f) for f in READS)}")
    arrays: dict[str, np.ndarray] = {f"scene__{k}": v for k, v in scene_state.items()}
    meta = dict(meta)
    meta["format"] = format
    meta["recent"] = _pack_states("recent", recent, arrays)
    meta["frames"] = [_pack_states(f"frames{g}_", group, arrays) for g, group in enumerate(frames)]
    arrays["meta"] = np.array(json.dumps(meta))
    path = Path(folder) / NAME
    tmp = path.with_name(NAME + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)  # atomic against a killed process (no fsync: power loss is not guarded)
    return path


def read_checkpoint(folder: Path) -> tuple[dict[str, np.ndarray], dict[str, Any], list, list]:
    """(scene state, meta, recent snapshots, frame groups) from ``folder/checkpoint.npz``."""
    path = Path(folder) / NAME
    if not path.exists():
        raise CheckpointError(f"{path}: no checkpoint (the run was stopped before its first one, or has "
                              "checkpoint_every = 0): start it again")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = _checked_meta(data, path)
            scene = {k[len("scene__"):]: data[k] for k in data.files if k.startswith("scene__")}
            recent = _unpack_states("recent", meta.pop("recent"), data)
            frames = [_unpack_states(f"frames{g}_", group, data) for g, group in enumerate(meta.pop("frames"))]
    except CheckpointError:  # a ValueError too (ConfigError), but not a damaged file
        raise
    except DAMAGED as exc:
        raise _damaged(path, exc) from None
    return scene, meta, recent, frames
