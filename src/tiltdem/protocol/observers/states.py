"""Sphere states kept by a run: snapshots at the end of intervals, frames of the collapse.

A state (``sphere_state``) is every sphere in the scene at one instant: id, position, velocity,
spin, z_i, E_i, the contact force [N] and torque [N m] of the last step, and the contacts
(``contact_*``: kind, id1, id2, overlap, normal, fn, ft = |f_t|, sliding; see ``Scene.contacts``;
ids as int32 and the normal as float32, to keep the run file small). ``storage.output`` writes them.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from ...engine.scene import SceneAt
from ...measure.contacts import scene_fields
from .base import Observer, Periodic


def sphere_state(scene, n: int, z: np.ndarray, e: np.ndarray) -> dict[str, Any]:
    """The spheres in ``scene`` now, labelled with extraction n; ``z``, ``e``: z_i and E_i [J] by id."""
    ids = scene.ids
    c = scene.contacts()
    return {"n": n, "t": round(scene.time, 9), "step": scene.step, "id": ids.astype(np.int64),
            "position": scene.positions, "velocity": scene.velocities, "spin": scene.spins,
            "z": z[ids].astype(np.int64), "E": e[ids].copy(),
            "force": scene.force[ids].copy(), "torque": scene.torque[ids].copy(),
            "contact_kind": c.kind.astype(np.int8), "contact_id1": c.id1.astype(np.int32),
            "contact_id2": c.id2.astype(np.int32), "contact_overlap": c.overlap,
            "contact_normal": c.normal.astype(np.float32),
            "contact_fn": c.fn, "contact_ft": np.linalg.norm(c.ft, axis=1), "contact_sliding": c.sliding}


class Snapshots(Observer):
    """The state at the end of extraction n's interval for n = 0 and every ``every``-th n, and of the
    avalanche's interval (r > ``avalanche``); the ``before_avalanche`` states before an avalanche are
    held (``recent``) and kept with it. ``kept``: every snapshot kept, in the order written."""

    def __init__(self, every: int, before_avalanche: int, avalanche: float):
        self.trigger = Periodic(every)
        self.before_avalanche = before_avalanche
        self.avalanche = avalanche
        self.kept: list[dict[str, Any]] = []
        self.recent: deque[dict[str, Any]] = deque(maxlen=max(1, before_avalanche))

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        n = row["n"]
        avalanche = row["r"] > self.avalanche
        if self.trigger(n) or avalanche:
            snap = self._take(exp, n, fields, "avalanche" if avalanche else "regular")
            if avalanche:
                for old in self.recent:
                    old["reason"] = "before_avalanche"
                    self._keep(exp, old)
                self.recent.clear()
            self._keep(exp, snap)
        elif self.before_avalanche > 0:
            self.recent.append(self._take(exp, n, fields, "recent"))

    @staticmethod
    def _take(exp, n: int, fields: tuple, reason: str) -> dict[str, Any]:
        snap = sphere_state(exp.scene, n, *fields)
        snap["reason"] = reason
        snap["inside"] = exp.protocol.fence.inside(snap["position"])
        return snap

    def _keep(self, exp, snap: dict[str, Any]) -> None:
        self.kept.append(snap)
        if exp.files is not None:
            exp.files.add_snapshot(snap)

    def checkpoint(self) -> dict[str, Any]:
        return {"recent": list(self.recent)}

    def restore(self, meta: dict[str, Any]) -> None:
        self.recent.extend(meta.get("recent", []))


class CollapseFrames(Observer):
    """A state every chunk (``frame_interval``) of the last ``intervals`` intervals, held in memory and
    written when an avalanche (r > ``avalanche``) is measured: the collapse in motion. What is held
    is the scene as ``Scene.capture`` copied it; its contacts and fields (the frame,
    ``sphere_state``) are computed only for the frames that are written, from the capture, to the
    same bits: most intervals are not followed by an avalanche (docs/performance.md, "What records a
    run")."""

    def __init__(self, intervals: int, avalanche: float, contact_threshold: float):
        self.intervals = intervals
        self.avalanche = avalanche
        self.contact_threshold = contact_threshold  # [m]
        # one list per interval: captures ({"n", "captured": 1, ...: Scene.capture}) or, from a
        # checkpoint of an earlier build, frames (sphere_state)
        self.groups: deque[list[dict[str, Any]]] = deque(maxlen=max(1, intervals))
        self.n = -1  # the extraction of the last group

    def chunk(self, exp, n: int, stage: str) -> None:
        if self.intervals == 0:
            return
        if n != self.n:
            self.groups.append([])
            self.n = n
        self.groups[-1].append({"n": n, "captured": 1, **exp.scene.capture()})

    def frame(self, exp, held: dict[str, Any]) -> dict[str, Any]:
        """The frame (``sphere_state``) of a held capture (a held frame as it is)."""
        if not held.get("captured"):
            return held
        at = SceneAt(held, exp.scene.contact)  # it reads the capture's keys, not "n" and "captured"
        z, e, _ = scene_fields(at, self.contact_threshold)
        return sphere_state(at, int(held["n"]), z, e)

    def computed_groups(self, exp) -> list[list[dict[str, Any]]]:
        """The held frames computed, per interval (``checkpoint()``'s "frames" as a checkpoint of
        format 4 holds them)."""
        return [[self.frame(exp, held) for held in group] for group in self.groups]

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        if row["r"] <= self.avalanche:
            return
        if exp.files is not None:
            for group in self.groups:
                for held in group:
                    exp.files.add_frame(self.frame(exp, held))
        self.groups.clear()
        self.n = -1

    def checkpoint(self) -> dict[str, Any]:
        return {"frames": [_stacked(group) for group in self.groups], "frames_n": self.n}

    def restore(self, meta: dict[str, Any]) -> None:
        for group in meta.get("frames", []):
            self.groups.append(_unstacked(group))
        self.n = meta.get("frames_n", -1)


def _stacked(group: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """An interval's captures as one entry of a checkpoint: each array of theirs concatenated along
    its first axis, with the lengths (a checkpoint writes each array as a file of its archive, 0.2 ms
    each: 30 captures of 23 arrays took most of a checkpoint). A group that is not all captures
    (frames of an earlier build's checkpoint) is kept as it is."""
    if not group or not all(held.get("captured") for held in group):
        return list(group)
    keys = [k for k, v in group[0].items() if isinstance(v, np.ndarray)]
    out: dict[str, Any] = {"stacked": 1, "scalars": [{k: v for k, v in held.items() if k not in keys} for held in group],
                           "lengths": {k: [int(held[k].shape[0]) for held in group] for k in keys}}
    for k in keys:
        out[k] = np.concatenate([held[k] for held in group])
    return [out]


def _unstacked(group: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The captures of a ``_stacked`` group (another group as it is)."""
    if len(group) != 1 or not group[0].get("stacked"):
        return list(group)
    st = group[0]
    out = [dict(scalars) for scalars in st["scalars"]]
    for k, lengths in st["lengths"].items():
        for held, piece in zip(out, np.split(st[k], np.cumsum(lengths)[:-1])):
            held[k] = piece
    return out
