"""Observers: what records a run, each with its triggers and its own state (``base``).

The standard ones, in the order they are told (``standard_observers``):

* ``RunLog``: ``run.log``, the run in words;
* ``ExtractionTable``: each measurement row into ``extractions.csv`` and ``run.h5``;
* ``Trace``: the kinetic-energy (and energy-balance) trace into ``run.h5/trace``;
* ``CollapseFrames``: frames every ``frame_interval`` of the ``collapse_intervals`` intervals up to
  the avalanche;
* ``Snapshots``: the state every ``snapshot_every`` extractions, and the
  ``snapshots_before_avalanche`` before the avalanche;
* ``Checkpoints``: ``checkpoint.npz`` every ``checkpoint_every`` extractions.

``Experiment.run(out, progress=callback)`` adds ``Progress(callback)`` for the run. A new output is a
new observer given to ``Experiment.observe``; the protocol (``stages``) does not change.
"""

from __future__ import annotations

from typing import Any, Iterator

from ...config import RunConfig
from .base import Observer, Periodic
from .checkpoints import Checkpoints
from .progress import Progress
from .runlog import RunLog
from .states import CollapseFrames, Snapshots, sphere_state
from .tables import ExtractionTable, Trace

__all__ = ["Checkpoints", "CollapseFrames", "ExtractionTable", "Observer", "Observers", "Periodic", "Progress", "RunLog",
           "Snapshots", "Trace", "sphere_state", "standard_observers"]


def standard_observers(cfg: RunConfig) -> list[Observer]:
    """The observers of every run of ``cfg`` (they write files only when the run has a folder)."""
    return [RunLog(), ExtractionTable(), Trace(),
            CollapseFrames(cfg.collapse_intervals, cfg.avalanche_threshold, cfg.contact_threshold * cfg.diameter),
            Snapshots(cfg.snapshot_every, cfg.snapshots_before_avalanche, cfg.avalanche_threshold),
            Checkpoints(cfg.checkpoint_every)]


class Observers:
    """The observers of one experiment ``exp``, each told of every event in the order they were added."""

    def __init__(self, exp, items: list[Observer]):
        self.exp = exp
        self.items = list(items)

    def __iter__(self) -> Iterator[Observer]:
        return iter(self.items)

    def add(self, observer: Observer) -> None:
        self.items.append(observer)

    def remove(self, observer: Observer) -> None:
        self.items.remove(observer)

    def find(self, kind: type) -> Any:
        """The first observer of class ``kind``, or None."""
        return next((o for o in self.items if isinstance(o, kind)), None)

    def open(self) -> None:
        for o in self.items:
            o.open(self.exp)

    def ready(self) -> None:
        for o in self.items:
            o.ready(self.exp)

    def chunk(self, n: int, stage: str) -> None:
        for o in self.items:
            o.chunk(self.exp, n, stage)

    def stage_end(self, n: int, stage: str) -> None:
        for o in self.items:
            o.stage_end(self.exp, n, stage)

    def row(self, row: dict[str, Any], fields: tuple) -> None:
        for o in self.items:
            o.row(self.exp, row, fields)
        for o in self.items:
            o.after_row(self.exp, row["n"])

    def note(self, text: str) -> None:
        for o in self.items:
            o.note(self.exp, text)

    def finish(self) -> None:
        for o in self.items:
            o.finish(self.exp)

    def end(self, summary: dict[str, Any]) -> None:
        for o in self.items:
            o.end(self.exp, summary)
