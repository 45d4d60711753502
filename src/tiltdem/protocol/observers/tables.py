"""The run file's tables: the extraction table (one row per extraction) and the kinetic-energy trace."""

from __future__ import annotations

from typing import Any

from .base import Observer


class ExtractionTable(Observer):
    """Each measurement row into ``extractions.csv`` and ``run.h5/extractions`` (flushed at once)."""

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        if exp.files is not None:
            exp.files.add_row(row)


class Trace(Observer):
    """The scene's trace (t, E_kinetic, N_active and, with ``energy_balance``, the energy terms;
    every ``trace_interval``) into ``run.h5/trace``, emptied from the scene every chunk and at every
    stage's end."""

    def chunk(self, exp, n: int, stage: str) -> None:
        self._flush(exp)

    def stage_end(self, exp, n: int, stage: str) -> None:
        self._flush(exp)

    @staticmethod
    def _flush(exp) -> None:
        rows = exp.scene.take_trace()
        if exp.files is not None and len(rows):
            exp.files.add_trace(rows)
