"""Checkpoints for exact restarts: ``RUN/checkpoint.npz`` every ``checkpoint_every`` extractions."""

from __future__ import annotations

import time as wallclock
from pathlib import Path
from typing import Any

from ...storage.checkpoint import NAME, write_checkpoint
from .base import Observer, Periodic


class Checkpoints(Observer):
    """A checkpoint (``storage.checkpoint``) once extraction n's row is taken by every observer, for
    n = 0, every, 2 every, ... unless the run stops there; only with a run folder. A completed run
    deletes its checkpoint."""

    def __init__(self, every: int):
        self.trigger = Periodic(every)
        self.count = 0
        self.time = 0.0  # wall time spent writing them [s]

    def after_row(self, exp, n: int) -> None:
        if exp.files is None or not self.trigger(n) or exp.protocol.stop_reason(n) is not None:
            return
        self.write(exp, n)

    def write(self, exp, n: int) -> Path:
        """Everything needed to continue after extraction n's interval, bit for bit."""
        meta = exp.checkpoint_meta(n)
        recent, frames = meta.pop("recent", []), meta.pop("frames", [])
        t0 = wallclock.perf_counter()
        path = write_checkpoint(exp.files.folder, exp.scene.state(), meta, recent, frames)
        self.time += wallclock.perf_counter() - t0
        self.count += 1
        exp.log(f"checkpoint after extraction {n} ({wallclock.perf_counter() - t0:.2f} s)")
        return path

    def end(self, exp, summary: dict[str, Any]) -> None:
        if summary["status"] == "completed" and exp.files is not None:  # a finished run needs no restart
            (exp.files.folder / NAME).unlink(missing_ok=True)

    def summary_fields(self) -> dict[str, Any]:
        return {"checkpoints": self.count, "checkpoint_time": self.time}
