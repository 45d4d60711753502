"""The paper's experiment: the protocol (``stages``) and the observers that record it (``observers``).

``Experiment(config).run(out)`` builds the tilted box with its lattice (``setup.build_scene``), runs
the protocol (docs/physics.md, "Protocol") and writes the run folder ``out`` through its observers;
``Experiment.resume(folder)`` continues an interrupted run from its checkpoint, bit for bit. A new
output is an observer (``observers.Observer``) given to ``observe``; the protocol does not change.
"""

from __future__ import annotations

import contextlib
import time as wallclock
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from .. import __version__
from ..config import RunConfig
from ..errors import ConfigError
from ..numerics import engine_fingerprint
from ..storage.checkpoint import read_checkpoint
from ..storage.output import RunWriter
from .observers import Observer, Observers, Progress, Snapshots, standard_observers
from .runfolder import check_resumable, checkpoint_config, checkpoint_identity, checkpoint_version, resume_config
from .setup import build_scene, config_warnings, warm_up_kernels
from .stages import Protocol
from .summary import summarize


@dataclass
class RunResult:
    """What a run produced: the table rows, the summary, and the run folder (if any)."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    folder: Path | None = None
    snapshots: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Clock:
    """A run's wall time [s] without compiling, and its compile time [s]; ``before``: what the
    sessions before a resume spent."""

    wall_before: float = 0.0
    compile_before: float = 0.0
    compile: float = 0.0  # this session's
    start: float = 0.0  # perf_counter when this session started running (or compiling)
    compiling: bool = False

    def wall(self) -> float:
        return self.wall_before + wallclock.perf_counter() - self.start

    def compile_total(self) -> float:
        return self.compile_before + self.compile


class Experiment:
    """One run of the extraction protocol for a ``RunConfig``, recorded by its observers."""

    def __init__(self, config: RunConfig):
        self.cfg = config
        self.scene, fence = build_scene(config)
        self.observers = Observers(self, standard_observers(config))
        self.protocol = Protocol(config, self.scene, fence, self.observers)
        self.files: RunWriter | None = None  # the run folder, while ``run(out)`` writes it
        self.clock = Clock()
        self.resumed: dict[str, Any] | None = None  # the checkpoint a resumed run continues from
        self.warnings: list[str] = config_warnings(config)  # said before the run; they go into run.log

    @property
    def rows(self) -> list[dict[str, Any]]:
        """The table rows so far (n = 0 first)."""
        return self.protocol.rows

    @property
    def resumed_after(self) -> int | None:
        """The extraction after which a resumed run continues (None: not resumed)."""
        return None if self.resumed is None else int(self.resumed["n"])

    @property
    def resumes(self) -> int:
        """How many times this run was resumed."""
        return 0 if self.resumed is None else int(self.resumed.get("resumes", 0)) + 1

    def observe(self, observer: Observer) -> Observer:
        """Add an observer (told after those already there); it takes its part of a resumed run's checkpoint."""
        self.observers.add(observer)
        if self.resumed is not None:
            observer.restore(self.resumed)
        return observer

    def log(self, text: str) -> None:
        """A line for run.log (at the current simulated time); every observer is told."""
        self.observers.note(text)

    # ------------------------------------------------------------------ running
    def run(self, out: str | Path | None = None, progress: Callable[[dict[str, Any]], None] | None = None) -> RunResult:
        """Run the whole protocol (the rest of it, resumed); write the run folder ``out`` if given;
        ``progress({"t", "n", "stage", "step"})`` is called every chunk. Ctrl-C keeps what was done."""
        told = Progress(progress) if progress is not None else None
        if told is not None:
            self.observers.add(told)
        try:
            summary = self._run(out)
        finally:
            if told is not None:
                self.observers.remove(told)
        snapshots = self.observers.find(Snapshots)
        return RunResult(self.rows, summary, Path(out) if out is not None else None,
                         snapshots.kept if snapshots is not None else [])

    def _run(self, out: str | Path | None) -> dict[str, Any]:
        self.files = self._open_files(Path(out)) if out is not None else None
        self.observers.open()
        self.clock.start = wallclock.perf_counter()  # until the kernels are ready, a stop counts as compiling
        try:
            with self._warnings_logged():
                self.clock.compiling = True
                self.clock.compile = warm_up_kernels(self.cfg)
                self.clock.compiling = False
                self.log(f"kernels ready in {self.clock.compile:.1f} s (compiled on the first run, then loaded from "
                         "the disk cache)")
                self.clock.start = wallclock.perf_counter()
                self.observers.ready()
                self.protocol.run(after=self.resumed_after)
        except KeyboardInterrupt:
            self._finish("interrupted", None)
            raise
        except Exception as exc:  # recorded in the summary, then re-raised
            self._finish("failed", f"{type(exc).__name__}: {exc}")
            raise
        return self._finish("completed", None)

    def _open_files(self, out: Path) -> RunWriter:
        """The run folder's summary.json, extractions.csv and run.h5: new, or a resumed run's cut back
        to its checkpoint."""
        cfg = self.cfg
        header = (cfg.model_dump_json(), cfg.config_hash(), __version__, engine_fingerprint())
        if self.resumed is None:
            return RunWriter(out, *header)
        # frames are written at an avalanche: those of one before the checkpoint are final
        avalanches = [r["step"] for r in self.rows if r["r"] > cfg.avalanche_threshold]
        return RunWriter.reopen(out, len(self.rows), self.scene.time, fallback={"header": header, "rows": self.rows},
                                frames_until_step=avalanches[-1] if avalanches else -1)

    @contextlib.contextmanager
    def _warnings_logged(self) -> Iterator[None]:
        """Python warnings during the run go into run.log, then are shown as usual."""
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None) -> None:
            self.log(f"warning: {category.__name__}: {message}")
            shown(message, category, filename, lineno, file, line)

        with warnings.catch_warnings():
            warnings.showwarning = show
            yield

    def _finish(self, status: str, error: str | None) -> dict[str, Any]:
        """The summary, into the run folder; every observer is told the end."""
        if self.clock.compiling:  # stopped while compiling: that time was compiling, none was spent running
            self.clock.compile = wallclock.perf_counter() - self.clock.start
            self.clock.start = wallclock.perf_counter()
            self.clock.compiling = False
        times = {"wall_time": self.clock.wall(), "compile_time": self.clock.compile_total(), "resumes": self.resumes}
        summary = summarize(self.protocol, status, error, times)
        for o in self.observers:
            summary.update(o.summary_fields())
        if self.files is not None:
            self.files.close(summary)
        self.observers.end(summary)
        self.files = None
        return summary

    # ------------------------------------------------------------------ exact restarts
    def checkpoint_meta(self, n: int) -> dict[str, Any]:
        """The checkpoint after extraction n, less the scene's arrays: who wrote it, the protocol's
        state, the times so far, and every observer's part."""
        meta = {**checkpoint_identity(self.cfg), "n": n, "step": self.scene.step, **self.protocol.state(),
                "wall_time": self.clock.wall(), "resumes": self.resumes, "compile_time": self.clock.compile_total()}
        for o in self.observers:
            meta.update(o.checkpoint())
        return meta

    @classmethod
    def resume(cls, folder: str | Path, config_file: str | Path | None = None,
               overrides: dict[str, Any] | None = None, config: RunConfig | None = None) -> "Experiment":
        """An experiment set to continue the interrupted run in ``folder`` from its last checkpoint, bit
        for bit. ``config_file`` (TOML) and ``overrides`` (RunConfig fields; None: not given) may be
        given, and may change only the fields that do not change the results (``threads``, the output
        cadences: the same ``config_hash``); the rest of the run uses them; or the whole ``config`` to go
        on with (instead of those two: a sweep's config, under the same rule). Refuses with a one-line ``ConfigError``
        (``storage.checkpoint.CheckpointError`` for the checkpoint) of the parameter ``resume``: a folder
        missing, not a run, completed or without checkpoint; another config or engine; damage."""
        folder = Path(folder)
        check_resumable(folder)
        try:
            config = config if config is not None else resume_config(folder, config_file, overrides)
            scene_state, meta, recent, frames = read_checkpoint(folder)
            checkpoint_version(meta, folder)
            config = checkpoint_config(meta, folder, config)
        except (OSError, KeyError) as exc:
            raise ConfigError("resume", f"{folder}: not a readable run folder ({exc})") from None
        exp = cls(config)
        exp.scene.load_state(scene_state)
        exp.protocol.load_state(meta)
        exp.clock.wall_before = float(meta["wall_time"])
        exp.clock.compile_before = float(meta.get("compile_time", 0.0))
        exp.resumed = {**meta, "recent": recent, "frames": frames}
        for o in exp.observers:
            o.restore(exp.resumed)
        return exp


def run_experiment(config: RunConfig, out: str | Path | None = None,
                   progress: Callable[[dict[str, Any]], None] | None = None) -> RunResult:
    """Run the protocol for ``config``; write the run folder ``out`` if given."""
    return Experiment(config).run(out, progress)
