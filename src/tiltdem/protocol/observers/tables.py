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
    (its buffer holds one chunk) and written at the end of each stage and extraction interval, when
    ``HELD_ROWS`` are held, and at the run's end, whatever ends it (a failed or interrupted run's
    trace then goes to its last sample, not to its last chunk): a write of the run file per interval
    instead of one per chunk, which took 4-5 ms each (docs/performance.md, "What records a run"). A
    checkpoint comes after an interval's end, so it never misses a row."""

    HELD_ROWS = 4096  # rows held at most before they are written (a long interval: 41 s at 0.01 s)

    def __init__(self):
        self.held: list = []  # rows taken from the scene, not yet written

    def chunk(self, exp, n: int, stage: str) -> None:
        self.held.append(exp.scene.take_trace())
        if sum(map(len, self.held)) >= self.HELD_ROWS:
            self._write(exp)

    def stage_end(self, exp, n: int, stage: str) -> None:
        self._write(exp)

    def finish(self, exp) -> None:
        self._write(exp)

    def _write(self, exp) -> None:
        """Write what is held and what the scene holds now."""
        held, self.held = [*self.held, exp.scene.take_trace()], []  # emptied first: a failed write is not tried again
        rows = np.concatenate(held)
        if exp.files is not None and len(rows):
            exp.files.add_trace(rows)
