"""The paper's experiment: settle, shake, rest, then extract one sphere at a time until the avalanche.

``build_scene(config)`` makes the tilted box with its lattice; ``Experiment(config).run(out)`` runs
the paper's protocol (docs/physics.md, "Protocol") and writes the run folder. Time line (defaults):

    0 s ─ settle ─ 1 s ─ shake ─ 3 s ─ rest ─ 4 s ─ extraction 1 ─ 7 s ─ extraction 2 ─ ...

Measurements after each extraction n (n = 0 is the initial stage) are taken at the end of its
interval: z_mean and E over the spheres inside the footprint; N_in(n) is counted just after the
extraction (every sphere not yet migrated, see ``n_in_system``), N_out(n) is the number of spheres
that migrated out during the interval.
"""

from __future__ import annotations

import math
import time as wallclock
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pydantic import ValidationError

from .. import __version__
from ..config import RunConfig
from ..engine import loop as L
from ..engine.scene import Scene
from ..errors import TiltdemError
from ..geometry.lattice import Fence, fence_for, hexagonal_lattice
from ..measure.contacts import scene_fields
from ..measure.regime import NOTABLE_MIGRATION, classify, migration_ratio

SUMMARY_KEYS = ("N0", "theta", "scale", "mu", "fence_height", "kn", "dt", "seed", "z0", "n_c", "z_c", "r_m",
                "n_at_r_m", "N_out_at_r_m", "regime", "stopped_by", "n_extractions", "steps", "sim_time", "wall_time",
                "compile_time", "version")

# why the extractions ended (summary["stopped_by"]); only "avalanche" and "empty" decide the regime
STOPPED_BY = ("avalanche", "empty", "max_extractions", "order_exhausted", "interrupted", "failed")


class ExtractionOrderError(TiltdemError, ValueError):
    """An id of ``extraction_order`` is not inside the fence when its turn comes."""


def warm_up_kernels(cfg: RunConfig) -> float:
    """Compile (first run) or load from the disk cache every kernel a run of ``cfg`` uses, on a
    throw-away 90-sphere scene of the same kind; returns the wall time it took [s]."""
    t0 = wallclock.perf_counter()
    scene, _ = build_scene(cfg.model_copy(update={"scale": 1, "extraction_order": None}))
    scene.enable_trace(1, 4)
    scene.run(steps=1)
    scene_fields(scene, cfg.contact_threshold)
    scene.kinetic_energy()
    return wallclock.perf_counter() - t0


def lattice_and_fence(cfg: RunConfig) -> tuple[np.ndarray, Fence]:
    """The initial lattice (N0, 3) [m] and the fence of a config."""
    d = cfg.diameter
    lattice = hexagonal_lattice(cfg.scale, d, gap=cfg.lattice_gap * d)
    fence = fence_for(lattice, cfg.scale, d, cfg.fence_height * d, cfg.fence_thickness * d, gap=cfg.fence_gap * d,
                      lattice_gap=cfg.lattice_gap * d)
    return lattice, fence


def build_scene(cfg: RunConfig) -> tuple[Scene, Fence]:
    """The lattice on the tilted floor inside its fence, at rest; the removal box one d outside."""
    d = cfg.diameter
    lattice, fence = lattice_and_fence(cfg)
    scene = Scene(dt=cfg.dt, gravity=cfg.gravity_vector(), contact=cfg.contact_law(), skin=cfg.skin * d,
                  cundall=cfg.cundall_damping, vmax=cfg.vmax, threads=cfg.threads, energy_balance=cfg.energy_balance)
    scene.add_spheres(lattice, radius=cfg.radius, mass=cfg.mass)
    scene.add_floor(0.0, moves_with_container=True)
    for lo, hi in fence.plates():
        scene.add_plate(lo, hi, moves_with_container=True)
    scene.set_removal_box(fence.x_min - d, fence.x_max + d, fence.y_min - d, fence.y_max + d)
    return scene, fence


@dataclass
class RunResult:
    """What a run produced: the table rows, the summary, and the run folder (if any)."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    folder: Path | None = None
    snapshots: list[dict[str, Any]] = field(default_factory=list)


class Experiment:
    """One run of the extraction protocol for a ``RunConfig``."""

    def __init__(self, config: RunConfig):
        self.cfg = config
        self.scene, self.fence = build_scene(config)
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(config.seed).spawn(1)[0]))
        self.rows: list[dict[str, Any]] = []
        self.writer = None
        self.snapshots_kept: list[dict[str, Any]] = []
        self._recent: deque[dict[str, Any]] = deque(maxlen=max(1, config.snapshots_before_avalanche))
        self._trace_every = max(1, int(round(config.trace_interval / config.dt)))
        # the loop returns to Python every _chunk steps (frames, progress) and, for the adaptive
        # interval, every _check steps; both are whole multiples of the trace sampling, and
        # _chunk of _check, so that frames fall on checks
        self._check = self._multiple(int(round(config.rest_check_every / config.dt)), self._trace_every)
        self._chunk = self._multiple(int(round(config.frame_interval / config.dt)), self._trace_every)
        if config.adaptive_interval:
            self._chunk = self._multiple(self._chunk, self._check)
        self.scene.enable_trace(self._trace_every, self._chunk // self._trace_every + 2)
        self._resume: dict[str, Any] | None = None  # set by ``Experiment.resume``
        self._wall_before = 0.0  # wall time spent before a resume [s]
        self._compile_before = 0.0  # compile time spent before a resume [s]
        self.checkpoint_time = 0.0  # wall time spent writing checkpoints [s]
        self.checkpoints = 0
        self.resumes = 0
        self.progress: Callable[[dict[str, Any]], None] | None = None
        self._t_wall0 = 0.0
        self.z_settle: float | None = None  # z at the end of settling (the z_c of instant avalanches)
        self.n_out_settle = 0  # spheres that migrated during settling
        # frames every frame_interval of the last few intervals, written when the avalanche is seen
        self._frames: deque[list[dict[str, Any]]] = deque(maxlen=max(1, config.collapse_intervals))
        self._frames_n = -1
        self.order_pos = 0  # next entry of config.extraction_order
        self.stopped_by: str | None = None  # see STOPPED_BY
        self.compile_time = 0.0  # wall time to compile or load the kernels [s]
        self._warming_up = False  # True while the kernels are compiled or loaded
        self.runlog = None  # storage.runlog.RunLog while a run writes a folder
        self.warnings: list[str] = []  # said before the run (e.g. by the CLI); go into run.log

    @staticmethod
    def _multiple(steps: int, of: int) -> int:
        """``steps`` rounded down to a whole multiple of ``of`` (at least ``of``)."""
        return max(of, steps - steps % of)

    # ------------------------------------------------------------------ running
    def at_rest(self) -> bool:
        """The adaptive interval's criterion at this instant: the fastest free (not imposed) sphere
        is slower than ``rest_speed`` and their mean kinetic energy (translation + rotation) is below
        ``rest_kinetic_energy``. True when no free sphere is left."""
        sc = self.scene
        free = (sc.active == 1) & (sc.imposed == 0)
        if not free.any():
            return True
        v2 = (sc.vel[free] ** 2).sum(axis=1)
        w2 = (sc.omega[free] ** 2).sum(axis=1)
        ke = 0.5 * (sc.mass[free] * v2 + sc.inertia[free] * w2).mean()
        return bool(v2.max() < self.cfg.rest_speed ** 2 and ke < self.cfg.rest_kinetic_energy)

    def _advance(self, duration: float, label: str, n: int, adaptive: bool = False) -> None:
        """Run ``duration`` [s]; with ``adaptive``, stop early once the pile has been at rest for
        ``rest_window`` and at least ``rest_min_time`` has passed."""
        cfg = self.cfg
        steps = int(round(duration / cfg.dt))
        start = self.scene.step
        min_steps = int(round(cfg.rest_min_time / cfg.dt))
        window = int(round(cfg.rest_window / cfg.dt))
        rest_since: list[int | None] = [None]

        def tick(scene: Scene) -> bool:
            done = scene.step - start
            if done % self._chunk == 0:
                self._flush_trace()
                self._record_frame(n)
                if self.progress is not None:
                    self.progress({"t": scene.time, "n": n, "stage": label, "step": scene.step})
            if not adaptive:
                return False
            if self.at_rest():
                if rest_since[0] is None:
                    rest_since[0] = scene.step
            else:
                rest_since[0] = None
            return done >= min_steps and rest_since[0] is not None and scene.step - rest_since[0] >= window

        self.scene.run(steps=steps, chunk=self._check if adaptive else self._chunk, callback=tick)
        self._flush_trace()

    def _flush_trace(self) -> None:
        """Move the loop's trace buffer to the run file: (t, E_kinetic, N_active), and the energy
        balance's terms when the scene keeps it (``loop.TRACE_COLUMNS``)."""
        rows = self.scene.take_trace()
        if self.writer is not None and len(rows):
            self.writer.add_trace(rows)

    def _record_frame(self, n: int) -> None:
        """Keep a frame (``_state``) in memory for the interval after extraction n."""
        if self.cfg.collapse_intervals == 0:
            return
        if n != self._frames_n:
            self._frames.append([])
            self._frames_n = n
        z, e, _ = scene_fields(self.scene, self.cfg.contact_threshold)
        self._frames[-1].append(self._state(n, z, e))

    def n_in_system(self) -> int:
        """N_in: spheres not (yet) migrated and not being extracted: inside the footprint or within
        the one-diameter margin around it. Counting the margin too keeps r = N_out/N_in <= 1."""
        sc = self.scene
        return int(((sc.active == 1) & (sc.imposed == 0)).sum())

    def inside_ids(self) -> np.ndarray:
        """Ids of the spheres in the scene whose centre lies within the fence's footprint."""
        sc = self.scene
        ok = (sc.active == 1) & (sc.imposed == 0) & self.fence.inside(sc.pos)
        return np.flatnonzero(ok)

    def _measure(self, n: int, n_in: int, step_start: int, extracted: int) -> dict[str, Any]:
        sc = self.scene
        z, e, _ = scene_fields(sc, self.cfg.contact_threshold)
        inside = self.inside_ids()
        migrated = (sc.removed_reason == L.MIGRATED) & (sc.removed_step > step_start) & (sc.removed_step <= sc.step)
        n_out = int(migrated.sum())
        f_floor, f_fence = sc.wall_loads()
        row = {
            "n": n, "t": round(sc.time, 9), "N_in": n_in, "N_out": n_out, "r": migration_ratio(n_out, n_in),
            "z_mean": float(z[inside].mean()) if inside.size else math.nan,
            "E_elastic": float(e[inside].sum()), "E_kinetic": sc.kinetic_energy(), "extracted_id": extracted,
            "N_active": int(sc.active.sum()), "F_floor": f_floor,
            "F_fence": f_fence, "step": sc.step,
        }
        if sc.tracks_energy:  # the energy balance's columns (the run file leaves them NaN otherwise)
            row.update(sc.energy_terms())
        self._last_fields = (z, e)
        return row

    def _state(self, n: int, z: np.ndarray, e: np.ndarray) -> dict[str, Any]:
        """The spheres in the scene now, labelled with extraction n: id, position, velocity, spin,
        z_i, E_i, the contact force [N] and torque [N m] of the last step, and the contacts
        (``contact_*``: kind, id1, id2, overlap, normal, fn, ft = |f_t|, sliding; see Scene.contacts;
        ids as int32 and the normal as float32, to keep the run file small)."""
        sc = self.scene
        ids = sc.ids
        c = sc.contacts()
        return {"n": n, "t": round(sc.time, 9), "step": sc.step, "id": ids.astype(np.int64),
                "position": sc.pos[ids].copy(), "velocity": sc.vel[ids].copy(), "spin": sc.omega[ids].copy(),
                "z": z[ids].astype(np.int64), "E": e[ids].copy(),
                "force": sc.force[ids].copy(), "torque": sc.torque[ids].copy(),
                "contact_kind": c.kind.astype(np.int8), "contact_id1": c.id1.astype(np.int32),
                "contact_id2": c.id2.astype(np.int32), "contact_overlap": c.overlap,
                "contact_normal": c.normal.astype(np.float32),
                "contact_fn": c.fn, "contact_ft": np.linalg.norm(c.ft, axis=1), "contact_sliding": c.sliding}

    def _snapshot(self, n: int, reason: str) -> dict[str, Any]:
        """A stored state: ``_state`` with the inside flags, at the last measurement."""
        snap = self._state(n, *self._last_fields)
        snap["reason"] = reason
        snap["inside"] = self.fence.inside(snap["position"])
        return snap

    def _keep_snapshot(self, snap: dict[str, Any]) -> None:
        self.snapshots_kept.append(snap)
        if self.writer is not None:
            self.writer.add_snapshot(snap)

    def run(self, out: str | Path | None = None, progress: Callable[[dict[str, Any]], None] | None = None) -> RunResult:
        """Run the whole protocol; write the run folder ``out`` if given. Ctrl-C keeps what was done."""
        from ..storage.output import RunWriter
        from ..storage.runlog import RunLog

        cfg = self.cfg
        self.progress = progress
        if out is not None:
            if self._resume is not None:
                header = (cfg.model_dump_json(), cfg.config_hash(), __version__)
                # frames are written at an avalanche: those of one before the checkpoint are final
                avalanches = [r["step"] for r in self.rows if r["r"] > cfg.avalanche_threshold]
                self.writer = RunWriter.reopen(out, len(self.rows), self.scene.time,
                                               fallback={"header": header, "rows": self.rows},
                                               frames_until_step=avalanches[-1] if avalanches else -1)
            else:
                self.writer = RunWriter(out, cfg.model_dump_json(), cfg.config_hash(), __version__)
            self.runlog = RunLog(out, append=self._resume is not None)
        self._log_header()
        self._t_wall0 = wallclock.perf_counter()  # until the kernels are ready, a stop counts the time as compiling
        try:
            shown = warnings.showwarning
            with warnings.catch_warnings():
                warnings.showwarning = self._logged_warning(shown)
                self._warming_up = True
                self.compile_time = warm_up_kernels(cfg)
                self._warming_up = False
                self.log(f"kernels ready in {self.compile_time:.1f} s (compiled on the first run, then loaded from "
                         "the disk cache)")
                self._t_wall0 = wallclock.perf_counter()
                self._notify("ready", 0 if self._resume is None else int(self._resume["n"]))
                self._protocol()
        except KeyboardInterrupt:
            self._finish("interrupted", None)
            raise
        except Exception as exc:  # recorded in the summary, then re-raised
            self._finish("failed", f"{type(exc).__name__}: {exc}")
            raise
        summary = self._finish("completed", None)
        if self.writer is not None:  # a finished run needs no restart
            (self.writer.folder / "checkpoint.npz").unlink(missing_ok=True)
        return RunResult(self.rows, summary, Path(out) if out is not None else None, self.snapshots_kept)

    # ------------------------------------------------------------------ run log and progress
    def log(self, text: str) -> None:
        """A line in run.log (at the current simulated time); nothing without a run folder."""
        if self.runlog is not None:
            self.runlog.write(text, self.scene.time)

    def _logged_warning(self, shown: Callable[..., None]) -> Callable[..., None]:
        """A ``warnings.showwarning`` that puts the warning into run.log and then shows it as ``shown`` does."""
        def show(message, category, filename, lineno, file=None, line=None) -> None:
            self.log(f"warning: {category.__name__}: {message}")
            shown(message, category, filename, lineno, file, line)
        return show

    def _log_header(self) -> None:
        cfg = self.cfg
        if self._resume is not None:
            self.log(f"resumed after extraction {self._resume['n']} (resume {self.resumes}), tiltdem {__version__}")
        else:
            changed = {k: v for k, v in cfg.model_dump(mode="json").items() if v != RunConfig.model_fields[k].default}
            order = "extraction_order" if cfg.extraction_order is not None else f"seed {cfg.seed}"
            self.log(f"tiltdem {__version__}: N0 = {cfg.n0}, theta = {cfg.theta:g} deg, mu = {cfg.mu:g}, "
                     f"h = {cfg.fence_height:g} d, kn = {cfg.kn:g} N/m, dt = {cfg.dt:g} s, {order}, "
                     f"{'adaptive' if cfg.adaptive_interval else 'fixed'} interval, threads = {cfg.threads}\n"
                     f"config hash {cfg.config_hash()}; not default: "
                     + (", ".join(f"{k} = {v}" for k, v in changed.items() if k != "extraction_order") or "nothing"))
        for text in self.warnings:
            self.log(f"warning: {text}")

    def _notify(self, stage: str, n: int) -> None:
        if self.progress is not None:
            self.progress({"t": self.scene.time, "n": n, "stage": stage, "step": self.scene.step})

    def _protocol(self) -> None:
        cfg = self.cfg
        sc = self.scene
        if self._resume is not None:
            self._extractions(int(self._resume["n"]))
            return
        n0 = sc.n_spheres
        self._advance(cfg.settle_time, "settle", 0)
        z, _, _ = scene_fields(sc, cfg.contact_threshold)
        inside = self.inside_ids()
        self.z_settle = float(z[inside].mean()) if inside.size else math.nan
        self.n_out_settle = int((sc.removed_reason == L.MIGRATED).sum())
        self.log(f"settled: z = {self.z_settle:.3f}, {self.n_out_settle} spheres migrated")
        t_shake = sc.time
        sc.set_container_motion((cfg.shake_velocity, 0.0, 0.0), period=cfg.shake_period, start=t_shake,
                                end=t_shake + cfg.shake_time)
        self._advance(cfg.shake_time, "shake", 0)
        self.log(f"shaken: {int((sc.removed_reason == L.MIGRATED).sum())} spheres migrated so far")
        self._advance(cfg.rest_time, "rest", 0)
        self._add_row(self._measure(0, n0, 0, -1))
        self._maybe_checkpoint(0)
        self._extractions(0)

    def _extractions(self, n: int) -> None:
        """Extractions n + 1, n + 2, ... until the avalanche, max_extractions or an empty box."""
        cfg = self.cfg
        sc = self.scene
        while not self._should_stop(n):
            candidates = self.inside_ids()
            chosen = self._next_sphere(n + 1, candidates)
            if chosen is None:
                self.stopped_by = "order_exhausted"
                break
            n += 1
            step_start = sc.step
            sc.impose_velocity(chosen, (0.0, 0.0, cfg.extraction_speed), remove_above=cfg.radius + cfg.diameter)
            n_in = self.n_in_system()  # just after the extraction, without the extracted sphere
            self._advance(cfg.interval, "extract", n, adaptive=cfg.adaptive_interval)
            self._add_row(self._measure(n, n_in, step_start, chosen))
            self._maybe_checkpoint(n)

    def _next_sphere(self, n: int, candidates: np.ndarray) -> int | None:
        """The sphere of extraction n: a random one of ``candidates`` (the seeded stream), or the next
        id of ``extraction_order`` (None when the order is used up). An id of the order that is not
        inside is an ExtractionOrderError, or is skipped (``extraction_order_missing = "skip"``)."""
        order = self.cfg.extraction_order
        if order is None:
            return int(candidates[self.rng.integers(candidates.size)])
        while self.order_pos < len(order):
            chosen = order[self.order_pos]
            self.order_pos += 1
            if chosen in candidates:
                return int(chosen)
            why = self._where_is(chosen)
            if self.cfg.extraction_order_missing == "error":
                raise ExtractionOrderError(f"extraction {n}: sphere {chosen} (entry {self.order_pos} of extraction_order) "
                                           f"is not inside the fence: {why}. Use extraction_order_missing = 'skip' "
                                           "to skip such ids")
            self.log(f"extraction {n}: skipped sphere {chosen} (entry {self.order_pos} of extraction_order): {why}")
        return None

    def _where_is(self, i: int) -> str:
        """Why sphere i is not a candidate for extraction, in words."""
        sc = self.scene
        reason = int(sc.removed_reason[i])
        if reason == L.EXTRACTED or sc.imposed[i]:
            return "it was extracted already"
        if reason == L.MIGRATED:
            return f"it migrated out of the box at t = {int(sc.removed_step[i]) * sc.dt:.3f} s"
        if not sc.active[i]:
            return "it was removed"
        return "it lies outside the fence's footprint (sliding out)"

    # ------------------------------------------------------------------ checkpoints
    def _maybe_checkpoint(self, n: int) -> None:
        every = self.cfg.checkpoint_every
        if self.writer is None or every == 0 or n % every != 0 or self._should_stop(n):
            return
        self.write_checkpoint(n)

    def write_checkpoint(self, n: int) -> Path:
        """Everything needed to continue after extraction n's interval, bit for bit (storage.checkpoint)."""
        from ..storage.checkpoint import write_checkpoint

        meta = {"version": __version__, "config_hash": self.cfg.config_hash(), "config": self.cfg.model_dump(mode="json"),
                "n": n, "step": self.scene.step, "rng": self.rng.bit_generator.state, "rows": self.rows,
                "z_settle": self.z_settle, "n_out_settle": self.n_out_settle, "frames_n": self._frames_n,
                "wall_time": self._wall_before + wallclock.perf_counter() - self._t_wall0, "resumes": self.resumes,
                "order_pos": self.order_pos, "compile_time": self._compile_before + self.compile_time}
        t0 = wallclock.perf_counter()
        path = write_checkpoint(self.writer.folder, self.scene.state(), meta, list(self._recent),
                                [list(group) for group in self._frames])
        self.checkpoint_time += wallclock.perf_counter() - t0
        self.checkpoints += 1
        self.log(f"checkpoint after extraction {n} ({wallclock.perf_counter() - t0:.2f} s)")
        return path

    @classmethod
    def resume(cls, folder: str | Path, config: RunConfig | None = None) -> "Experiment":
        """An experiment set to continue the run in ``folder`` from its checkpoint. ``config``, if
        given, must be the run's own (same hash); the checkpoint must come from this tiltdem version."""
        from ..storage.checkpoint import CheckpointError, read_checkpoint

        folder = Path(folder)
        scene_state, meta, recent, frames = read_checkpoint(folder)
        if meta["version"] != __version__:
            raise CheckpointError(f"{folder}: checkpoint written by tiltdem {meta['version']}, this is {__version__}: "
                                  "an exact restart needs the same version; start the run again")
        try:
            stored = RunConfig(**meta["config"])
        except ValidationError as exc:
            bad = ", ".join(str(e["loc"][0]) for e in exc.errors() if e.get("loc"))
            raise CheckpointError(f"{folder}: the checkpoint's config does not fit this tiltdem (parameters: {bad}): "
                                  "written by another build; start the run again") from None
        if stored.config_hash() != meta["config_hash"]:
            raise CheckpointError(f"{folder}: checkpoint's config does not match its hash: damaged, or written by "
                                  "an older build with other run parameters; start the run again")
        if config is not None and config.config_hash() != meta["config_hash"]:
            changed = [k for k, v in config.model_dump().items() if stored.model_dump().get(k) != v]
            raise CheckpointError(f"{folder}: checkpoint is from another config (differs in: {', '.join(changed)}); "
                                  "resume without changing parameters, or start a new run")
        exp = cls(stored)
        exp.scene.load_state(scene_state)
        exp.rng.bit_generator.state = meta["rng"]
        exp.rows = list(meta["rows"])
        exp.z_settle = meta["z_settle"]
        exp.n_out_settle = meta["n_out_settle"]
        exp._recent.extend(recent)
        for group in frames:
            exp._frames.append(group)
        exp._frames_n = meta["frames_n"]
        exp._wall_before = float(meta["wall_time"])
        exp.resumes = int(meta.get("resumes", 0)) + 1
        exp.order_pos = int(meta.get("order_pos", 0))
        exp._compile_before = float(meta.get("compile_time", 0.0))
        exp._resume = meta
        return exp

    def _finish(self, status: str, error: str | None) -> dict[str, Any]:
        if self._warming_up:  # stopped while compiling: that time was compiling, none was spent running
            self.compile_time = wallclock.perf_counter() - self._t_wall0
            self._t_wall0 = wallclock.perf_counter()
            self._warming_up = False
        summary = self._summary(status, error)
        if self.writer is not None:
            self.writer.close(summary)
        if self.runlog is not None:
            self.log(f"{status}: {outcome_line(summary)}" + (f"\nerror: {error}" if error else ""))
            self.runlog.close()
            self.runlog = None
        return summary

    def _add_row(self, row: dict[str, Any]) -> None:
        if self.runlog is not None:
            z = "-" if not math.isfinite(row["z_mean"]) else f"{row['z_mean']:.3f}"
            what = "initial state" if row["n"] == 0 else f"extraction {row['n']}: sphere {row['extracted_id']}"
            lasted = "" if not self.rows else f", interval {row['t'] - self.rows[-1]['t']:.3f} s"
            self.log(f"{what}: N_in = {row['N_in']}, N_out = {row['N_out']}, r = {row['r']:.3f}, z = {z}{lasted}")
        self.rows.append(row)
        if self.writer is not None:
            self.writer.add_row(row)
        n = row["n"]
        snap = None
        avalanche = row["r"] > self.cfg.avalanche_threshold
        if n == 0 or n % self.cfg.snapshot_every == 0 or avalanche:
            snap = self._snapshot(n, "avalanche" if avalanche else "regular")
            if avalanche:
                if self.writer is not None:
                    for frames in self._frames:
                        for frame in frames:
                            self.writer.add_frame(frame)
                self._frames.clear()
                self._frames_n = -1
                for old in self._recent:
                    old["reason"] = "before_avalanche"
                    self._keep_snapshot(old)
                self._recent.clear()
            self._keep_snapshot(snap)
        elif self.cfg.snapshots_before_avalanche > 0:
            self._recent.append(self._snapshot(n, "recent"))

    def _should_stop(self, n: int) -> bool:
        """True when the extractions end after extraction n; sets ``stopped_by``."""
        cfg = self.cfg
        if cfg.stop_after_avalanche and any(r["r"] > cfg.avalanche_threshold for r in self.rows):
            self.stopped_by = "avalanche"
            return True
        if self.inside_ids().size == 0:  # emptied, also by the last extraction max_extractions allows
            self.stopped_by = "empty"
            return True
        if cfg.max_extractions is not None and n >= cfg.max_extractions:
            self.stopped_by = "max_extractions"
            return True
        return False

    def _summary(self, status: str, error: str | None) -> dict[str, Any]:
        cfg = self.cfg
        rows = self.rows
        out = classify([r["n"] for r in rows], [r["N_in"] for r in rows], [r["N_out"] for r in rows],
                       [r["z_mean"] for r in rows], cfg.avalanche_threshold,
                       self.z_settle if self.n_out_settle == 0 else None) if rows else None
        stopped_by = self.stopped_by if status == "completed" else status
        regime = out.regime if out else None
        if regime == "none" and stopped_by != "empty":
            regime = None  # undecided: spheres were left and none of the intervals so far was an avalanche
        k_m = max(range(len(rows)), key=lambda k: rows[k]["r"]) if rows else None  # the first largest r
        summary = {
            "N0": cfg.n0, "theta": cfg.theta, "scale": cfg.scale, "mu": cfg.mu, "fence_height": cfg.fence_height,
            "kn": cfg.kn, "dt": cfg.dt, "seed": cfg.seed,
            "z0": rows[0]["z_mean"] if rows else None,
            "n_c": out.n_c if out else None, "z_c": out.z_c if out else None,
            "r_m": out.r_m if out else None,
            "n_at_r_m": rows[k_m]["n"] if k_m is not None else None,
            "N_out_at_r_m": rows[k_m]["N_out"] if k_m is not None else None,
            "regime": regime, "stopped_by": stopped_by,
            "n_extractions": rows[-1]["n"] if rows else 0,
            "steps": self.scene.step, "sim_time": round(self.scene.time, 9),
            "wall_time": self._wall_before + wallclock.perf_counter() - self._t_wall0,
            "compile_time": self._compile_before + self.compile_time, "version": __version__,
            "n_s": out.n_s if out else None, "z_settle": self.z_settle,
            "N_out0": rows[0]["N_out"] if rows else None,
            "status": status, "error": error, "config_hash": cfg.config_hash(),
            "neighbour_rebuilds": self.scene.neighbour_rebuilds,
            "protocol": "adaptive" if cfg.adaptive_interval else "fixed", "resumes": self.resumes,
            "checkpoints": self.checkpoints, "checkpoint_time": self.checkpoint_time,
            "config": cfg.model_dump(mode="json"),
        }
        return summary


def outcome_line(s: dict[str, Any]) -> str:
    """The one-line report of a run summary: regime (or why it is undecided), n_c, z_c, the largest
    migration, times."""
    def f3(x) -> str:
        return "-" if x is None or not math.isfinite(x) else f"{x:.3f}"

    if s.get("regime") is None:
        why = {"max_extractions": "stopped by max_extractions", "order_exhausted": "extraction_order used up",
               "interrupted": "interrupted", "failed": "failed"}.get(s.get("stopped_by"), "not finished")
        head = f"regime = undecided ({why} after {s['n_extractions']} extractions, no avalanche so far)"
    else:
        head = f"regime = {s['regime']}, n_c = {'none' if s['n_c'] is None else s['n_c']}, " \
               f"n_s = {'-' if s['n_s'] is None else s['n_s']}"
    largest = ""
    if s.get("regime") not in ("triggered", "instant") and (s.get("r_m") or 0.0) > NOTABLE_MIGRATION:
        largest = f" (largest migration: {s['N_out_at_r_m']} spheres left after extraction {s['n_at_r_m']})"
    return (f"{head}, z0 = {f3(s['z0'])}, z_c = {f3(s['z_c'])}, r_m = {f3(s['r_m'])}{largest}, "
            f"extractions = {s['n_extractions']}, sim time = {s['sim_time']:.1f} s, wall time = {s['wall_time']:.1f} s"
            + (f" (+ {s['compile_time']:.1f} s kernels)" if s.get("compile_time", 0) >= 5 else ""))


def run_experiment(config: RunConfig, out: str | Path | None = None,
                   progress: Callable[[dict[str, Any]], None] | None = None) -> RunResult:
    """Run the protocol for ``config``; write the run folder ``out`` if given."""
    return Experiment(config).run(out, progress)
