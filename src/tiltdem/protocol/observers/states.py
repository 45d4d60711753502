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
    written when an avalanche (r > ``avalanche``) is measured: the collapse in motion."""

    def __init__(self, intervals: int, avalanche: float, contact_threshold: float):
        self.intervals = intervals
        self.avalanche = avalanche
        self.contact_threshold = contact_threshold  # [m]
        self.groups: deque[list[dict[str, Any]]] = deque(maxlen=max(1, intervals))  # one list per interval
        self.n = -1  # the extraction of the last group

    def chunk(self, exp, n: int, stage: str) -> None:
        if self.intervals == 0:
            return
        if n != self.n:
            self.groups.append([])
            self.n = n
        z, e, _ = scene_fields(exp.scene, self.contact_threshold)
        self.groups[-1].append(sphere_state(exp.scene, n, z, e))

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        if row["r"] <= self.avalanche:
            return
        if exp.files is not None:
            for frames in self.groups:
                for frame in frames:
                    exp.files.add_frame(frame)
        self.groups.clear()
        self.n = -1

    def checkpoint(self) -> dict[str, Any]:
        return {"frames": [list(group) for group in self.groups], "frames_n": self.n}

    def restore(self, meta: dict[str, Any]) -> None:
        for group in meta.get("frames", []):
            self.groups.append(group)
        self.n = meta.get("frames_n", -1)
