"""``run.log``: the run in words (``storage.runlog``): the header, each stage, one line per
extraction, checkpoints, warnings, resumes and the ending."""

from __future__ import annotations

import math
from typing import Any

from ... import __version__
from ...config import RunConfig
from ...numerics import engine_fingerprint
from ...storage.runlog import RunLog as RunLogFile
from ..summary import outcome_line
from .base import Observer


def header(cfg: RunConfig) -> str:
    """The first lines of a new run's log: the main parameters and what is not default."""
    changed = {k: v for k, v in cfg.model_dump(mode="json").items() if v != RunConfig.model_fields[k].default}
    order = "extraction_order" if cfg.extraction_order is not None else f"seed {cfg.seed}"
    return (f"tiltdem {__version__} (engine {engine_fingerprint()}): N0 = {cfg.n0}, theta = {cfg.theta:g} deg, mu = {cfg.mu:g}, "
            f"h = {cfg.fence_height:g} d, kn = {cfg.kn:g} N/m, dt = {cfg.dt:g} s, {order}, "
            f"{cfg.protocol_label()} interval, threads = {cfg.threads}\n"
            f"config hash {cfg.config_hash()}; not default: "
            + (", ".join(f"{k} = {v}" for k, v in changed.items() if k != "extraction_order") or "nothing"))


def row_line(row: dict[str, Any], previous: dict[str, Any] | None) -> str:
    """One extraction in words, with the length of its interval [s]."""
    z = "-" if not math.isfinite(row["z_mean"]) else f"{row['z_mean']:.3f}"
    what = "initial state" if row["n"] == 0 else f"extraction {row['n']}: sphere {row['extracted_id']}"
    lasted = "" if previous is None else f", interval {row['t'] - previous['t']:.3f} s"
    return f"{what}: N_in = {row['N_in']}, N_out = {row['N_out']}, r = {row['r']:.3f}, z = {z}{lasted}"


class RunLog(Observer):
    """Writes ``run.log`` of a run with a folder; a resumed run appends to it."""

    def __init__(self):
        self.file: RunLogFile | None = None

    def open(self, exp) -> None:
        if exp.files is None:
            return
        resuming = exp.resumed is not None and exp.from_store is None  # not a start from a stored initial state
        self.file = RunLogFile(exp.files.folder, append=resuming)
        if resuming:
            was = exp.resumed["config"]  # the checkpoint's; a resume may change the fields that do not change the results
            changed = "".join(f"; {k} = {v} (was {was.get(k)})" for k, v in exp.cfg.model_dump(mode="json").items()
                              if v != was.get(k))
            self.note(exp, f"resumed after extraction {exp.resumed_after} (resume {exp.resumes}), tiltdem {__version__}, "
                           f"engine {engine_fingerprint()}{changed}")
        else:
            self.note(exp, header(exp.cfg))
        for text in exp.warnings:
            self.note(exp, f"warning: {text}")

    def note(self, exp, text: str) -> None:
        if self.file is not None:
            self.file.write(text, exp.scene.time)

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        self.note(exp, row_line(row, exp.rows[-2] if len(exp.rows) > 1 else None))

    def end(self, exp, summary: dict[str, Any]) -> None:
        if self.file is None:
            return
        error = summary["error"]
        self.note(exp, f"{summary['status']}: {outcome_line(summary)}" + (f"\nerror: {error}" if error else ""))
        self.file.close()
        self.file = None
