"""The paper's experiment: the protocol (``stages``) and the observers that record it (``observers``).

``Experiment(config).run(out)`` builds the tilted box with its lattice (``setup.build_scene``), runs
the protocol (docs/physics.md, "Protocol") and writes the run folder ``out`` through its observers;
``Experiment.resume(folder)`` continues an interrupted run from its checkpoint, bit for bit. A new
output is an observer (``observers.Observer``) given to ``observe``; the protocol does not change.
``Experiment(config, initial_state=InitialStates(folder))`` starts from the stored initial state of
its stage fields when there is one (``initial_states``: the stages are not computed again; the same
bits), and otherwise computes the stages and stores them for the other seeds.
"""

from __future__ import annotations

import contextlib
import shutil
import threading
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
from ..storage.output import RunWriter, check_writable
from .initial_states import InitialStates, StoredState, StoreInitialState
from .observers import Checkpoints, Observer, Observers, Progress, RunLog, Snapshots, standard_observers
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


# the run of the calling thread, for warnings raised in runs that run in threads (Experiment._warnings_logged)
_THIS_THREADS_RUN = threading.local()
_ROUTER_LOCK = threading.Lock()


def _route_warnings_by_thread() -> None:
    """Install, once, a ``warnings.showwarning`` that logs a warning into the run of the thread that
    raised it (if any), then shows it as the handler it replaced would."""
    with _ROUTER_LOCK:
        if getattr(warnings.showwarning, "routes_by_thread", False):
            return
        shown = warnings.showwarning

        def router(message, category, filename, lineno, file=None, line=None) -> None:
            log = getattr(_THIS_THREADS_RUN, "log", None)
            if log is not None:
                log(f"warning: {category.__name__}: {message}")
            shown(message, category, filename, lineno, file, line)

        router.routes_by_thread = True
        warnings.showwarning = router


class Experiment:
    """One run of the extraction protocol for a ``RunConfig``, recorded by its observers."""

    def __init__(self, config: RunConfig, initial_state: InitialStates | None = None, stepper=None,
                 backend: str = "cpu"):
        self.cfg = config
        self.scene, fence = build_scene(config)
        self.scene.stepper = stepper  # None: the CPU loop; else what steps the scene (Scene.stepper)
        self.backend = backend  # what stepped it, for the summary: "cpu", or "gpu" (tiltdem.ensemble)
        self.backend_before: str | None = None  # a resumed run's: what stepped it before the checkpoint
        observers = standard_observers(config)
        if initial_state is not None:  # stores the stages if this run computes them; before the checkpoints
            at = next(k for k, o in enumerate(observers) if isinstance(o, Checkpoints))
            observers.insert(at, StoreInitialState(initial_state))
        self.observers = Observers(self, observers)
        self.protocol = Protocol(config, self.scene, fence, self.observers)
        self.files: RunWriter | None = None  # the run folder, while ``run(out)`` writes it
        self.clock = Clock()
        self.resumed: dict[str, Any] | None = None  # the checkpoint a resumed run continues from
        self.warnings: list[str] = config_warnings(config)  # said before the run; they go into run.log
        self.initial_state: str | None = None  # the key of the stored initial state this run started from
        self.from_store: StoredState | None = None  # that state (a run started from it, not a resumed one)
        if initial_state is not None and (stored := initial_state.get(config)) is not None:
            self._start_from(stored)

    def _start_from(self, stored: StoredState) -> None:
        """Continue after the stored stages as a resume continues after a checkpoint, with this run's
        own config and its RNG as its seed makes it (the stages drew nothing from it)."""
        self.scene.load_state(stored.scene)
        meta = {**stored.meta, "rng": self.protocol.rng.bit_generator.state}
        self.protocol.load_state(meta)
        self.resumed = {**meta, "recent": stored.recent, "frames": stored.frames}
        for o in self.observers:
            o.restore(self.resumed)
        self.initial_state = stored.key
        self.from_store = stored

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
        """How many times this run was resumed (a start from a stored initial state is no resume)."""
        if self.resumed is None or self.from_store is not None:
            return 0
        return int(self.resumed.get("resumes", 0)) + 1

    @property
    def backend_record(self) -> str:
        """What stepped this run: its backend, or "cpu+gpu" (before+now) for a run resumed on another."""
        if self.backend_before in (None, self.backend):
            return self.backend
        return f"{self.backend_before}+{self.backend}"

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
                if self.from_store is not None:
                    self._log_stored_stages()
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
        if self.from_store is not None:  # a new folder, with the stored run file so far
            check_writable(out)
            shutil.copyfile(self.from_store.folder / "run.h5", out / "run.h5")
        # frames are written at an avalanche: those of one before the checkpoint are final
        avalanches = [r["step"] for r in self.rows if r["r"] > cfg.avalanche_threshold]
        return RunWriter.reopen(out, len(self.rows), self.scene.time, fallback={"header": header, "rows": self.rows},
                                frames_until_step=avalanches[-1] if avalanches else -1)

    def _log_stored_stages(self) -> None:
        """run.log of a run started from a stored initial state: where it came from, the stored
        stages' own lines, and a checkpoint at n = 0 of this run (as one that computed its stages)."""
        info = self.from_store.info
        self.log(f"initial state {self.initial_state} shared from {self.from_store.folder.parent}: the stages were "
                 f"computed once, by seed {info['computed_by']['seed']} ({info['stages_wall_time']:.1f} s), not again; "
                 "their log:")
        runlog = self.observers.find(RunLog)
        if runlog is not None and runlog.file is not None:
            runlog.file.append(self.from_store.stages_log)
        checkpoints = self.observers.find(Checkpoints)
        if checkpoints is not None:
            checkpoints.after_row(self, 0)

    @contextlib.contextmanager
    def _warnings_logged(self) -> Iterator[None]:
        """Python warnings during the run go into run.log, then are shown as usual. In a thread other
        than the main one (the runs of a GPU ensemble, ``tiltdem.ensemble``), where ``catch_warnings``
        would swap the process's handler under the other runs, a process-wide handler installed once
        logs each warning into the run of the thread that raised it."""
        if threading.current_thread() is not threading.main_thread():
            _route_warnings_by_thread()
            _THIS_THREADS_RUN.log = self.log
            try:
                yield
            finally:
                _THIS_THREADS_RUN.log = None
            return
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
        failed_at_finish = None  # a completed run whose last writes failed: failed, and raised after the summary
        try:
            self.observers.finish()
        except Exception as exc:  # the summary is still written (a failed or interrupted run raises its own error)
            if status == "completed":
                failed_at_finish = exc
                status, error = "failed", f"{type(exc).__name__}: {exc}"
        times = {"wall_time": self.clock.wall(), "compile_time": self.clock.compile_total(), "resumes": self.resumes}
        summary = summarize(self.protocol, status, error, times)
        summary["initial_state"] = self.initial_state  # None: this run computed its stages
        summary["backend"] = self.backend_record
        if "gpu" in summary["backend"]:
            from ..ensemble.kernel import device_fingerprint

            summary["engine_gpu"] = device_fingerprint()
        for o in self.observers:
            summary.update(o.summary_fields())
        if self.files is not None:
            self.files.close(summary)
        self.observers.end(summary)
        self.files = None
        if failed_at_finish is not None:
            raise failed_at_finish
        return summary

    # ------------------------------------------------------------------ exact restarts
    def checkpoint_meta(self, n: int) -> dict[str, Any]:
        """The checkpoint after extraction n, less the scene's arrays: who wrote it, the protocol's
        state, the times so far, and every observer's part."""
        meta = {**checkpoint_identity(self.cfg), "n": n, "step": self.scene.step, **self.protocol.state(),
                "wall_time": self.clock.wall(), "resumes": self.resumes, "compile_time": self.clock.compile_total(),
                "initial_state": self.initial_state, "backend": self.backend_record}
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
        exp.initial_state = meta.get("initial_state")
        exp.backend_before = meta.get("backend", "cpu")
        for o in exp.observers:
            o.restore(exp.resumed)
        return exp


def run_experiment(config: RunConfig, out: str | Path | None = None,
                   progress: Callable[[dict[str, Any]], None] | None = None,
                   initial_state: InitialStates | None = None) -> RunResult:
    """Run the protocol for ``config``; write the run folder ``out`` if given; ``initial_state``: the
    store of initial states to start from or to fill."""
    return Experiment(config, initial_state).run(out, progress)
