"""The run file's tables: the extraction table (one row per extraction) and the kinetic-energy trace."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import Observer


class ExtractionTable(Observer):
    """Each measurement row into ``extractions.csv`` and ``run.h5/extractions`` (flushed at once)."""

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        if exp.files is not None:
            exp.files.add_row(row)


class Trace(Observer):
    """The scene's trace (t, E_kinetic, N_active and, with ``energy_balance``, the energy terms;
    every ``trace_interval``) into ``run.h5/trace``. The rows are taken from the scene every chunk
    (its buffer holds one chunk) and written once per stage and extraction interval, at its end (and
    at the run's end, whatever ends it): one write of the run file per interval instead of one per
    chunk, which took 4-5 ms each (12 % of a 90-sphere run's wall time, 4 % at 372 spheres,
    docs/performance.md). A checkpoint comes after an interval's end, so it never misses a row."""

    def __init__(self):
        self.held: list = []  # rows taken from the scene, not yet written

    def chunk(self, exp, n: int, stage: str) -> None:
        self._take(exp)

    def stage_end(self, exp, n: int, stage: str) -> None:
        self._write(exp)

    def finish(self, exp) -> None:
        self._write(exp)

    def _take(self, exp) -> None:
        rows = exp.scene.take_trace()
        if len(rows):
            self.held.append(rows)

    def _write(self, exp) -> None:
        self._take(exp)
        if exp.files is not None and self.held:
            exp.files.add_trace(self.held[0] if len(self.held) == 1 else np.concatenate(self.held))
        self.held = []
