"""The paper's protocol on a built scene: settle, shake, rest, then one extraction at a time until the
avalanche (docs/physics.md, "Protocol"). Time line (defaults):

    0 s ─ settle ─ 1 s ─ shake ─ 3 s ─ rest ─ 4 s ─ extraction 1 ─ 7 s ─ extraction 2 ─ ...

Measurements after each extraction n (n = 0 is the initial stage) are taken at the end of its
interval: z_mean and E over the spheres inside the footprint; N_in(n) is counted just after the
extraction (every sphere not yet migrated, see ``n_in_system``), N_out(n) is the number of spheres
that migrated out during the interval.

``Protocol`` writes nothing. It tells ``events`` (the experiment's observers, ``observers.Observers``)
what happens: ``chunk(n, stage)`` every ``cadence.chunk`` steps, ``stage_end(n, stage)`` after each
stage and interval, ``row(row, fields)`` after each measurement and ``note(text)`` for the run log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import RunConfig
from ..engine import loop as L
from ..engine.scene import Scene
from ..errors import TiltdemError
from ..geometry.lattice import Fence
from ..measure.contacts import scene_fields
from ..measure.regime import migration_ratio

# why the extractions ended (summary["stopped_by"]); only "avalanche" and "empty" decide the regime
STOPPED_BY = ("avalanche", "empty", "max_extractions", "order_exhausted", "interrupted", "failed")


class ExtractionOrderError(TiltdemError, ValueError):
    """An id of ``extraction_order`` is not inside the fence when its turn comes."""


def _multiple(steps: int, of: int) -> int:
    """``steps`` rounded down to a whole multiple of ``of`` (at least ``of``)."""
    return max(of, steps - steps % of)


@dataclass(frozen=True)
class Cadence:
    """Where the loop returns to Python [steps]: the trace's sampling, the adaptive interval's rest
    checks, and the chunks (frames, trace, progress). Both are whole multiples of the trace sampling,
    and, adaptive, the chunk of the check, so that frames fall on checks."""

    trace: int
    check: int
    chunk: int

    @classmethod
    def of(cls, cfg: RunConfig) -> "Cadence":
        trace = max(1, int(round(cfg.trace_interval / cfg.dt)))
        check = _multiple(int(round(cfg.rest_check_every / cfg.dt)), trace)
        chunk = _multiple(int(round(cfg.frame_interval / cfg.dt)), trace)
        if cfg.adaptive_interval:
            chunk = _multiple(chunk, check)
        return cls(trace, check, chunk)


class Protocol:
    """The stages and extractions of one run of ``cfg`` on ``scene``, told to ``events``."""

    def __init__(self, cfg: RunConfig, scene: Scene, fence: Fence, events):
        self.cfg = cfg
        self.scene = scene
        self.fence = fence
        self.events = events
        self.cadence = Cadence.of(cfg)
        scene.enable_trace(self.cadence.trace, self.cadence.chunk // self.cadence.trace + 2)
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(cfg.seed).spawn(1)[0]))
        self.order_pos = 0  # next entry of cfg.extraction_order
        self.rows: list[dict[str, Any]] = []  # the measurements, one per extraction (n = 0 first)
        self.z_settle: float | None = None  # z at the end of settling (the z_c of instant avalanches)
        self.n_out_settle = 0  # spheres that migrated during settling
        self.stopped_by: str | None = None  # see STOPPED_BY

    # ------------------------------------------------------------------ the protocol
    def run(self, after: int | None = None) -> None:
        """The whole protocol; with ``after`` = n (a resumed run), the extractions after extraction n."""
        if after is not None:
            self.extractions(after)
            return
        cfg = self.cfg
        sc = self.scene
        n0 = sc.n_spheres
        self.advance(cfg.settle_time, "settle", 0, tilt_time=cfg.tilt_time)
        z, _, _ = scene_fields(sc, cfg.contact_threshold * cfg.diameter)
        inside = self.inside_ids()
        self.z_settle = float(z[inside].mean()) if inside.size else math.nan
        self.n_out_settle = int((sc.removed_reason == L.MIGRATED).sum())
        self.events.note(f"settled: z = {self.z_settle:.3f}, {self.n_out_settle} spheres migrated")
        t_shake = sc.time
        sc.set_container_motion((cfg.shake_velocity, 0.0, 0.0), period=cfg.shake_period, start=t_shake,
                                end=t_shake + cfg.shake_time)
        self.advance(cfg.shake_time, "shake", 0)
        self.events.note(f"shaken: {int((sc.removed_reason == L.MIGRATED).sum())} spheres migrated so far")
        self.advance(cfg.rest_time, "rest", 0)
        self._record(0, n0, 0, -1)
        self.extractions(0)

    def extractions(self, n: int) -> None:
        """Extractions n + 1, n + 2, ... until the avalanche, max_extractions or an empty box."""
        cfg = self.cfg
        sc = self.scene
        if cfg.sleeping:  # never in the stages (the shake; the initial states are shared without it)
            sc.set_sleeping(True, cfg.sleep_speed, cfg.sleep_time, cfg.sleep_imbalance, cfg.wake_imbalance)
        while (why := self.stop_reason(n)) is None:
            chosen = self.next_sphere(n + 1, self.inside_ids())
            if chosen is None:
                why = "order_exhausted"
                break
            n += 1
            step_start = sc.step
            sc.impose_velocity(chosen, (0.0, 0.0, cfg.extraction_speed), remove_above=cfg.radius + cfg.diameter)
            n_in = self.n_in_system()  # just after the extraction, without the extracted sphere
            self.advance(cfg.interval, "extract", n, adaptive=cfg.adaptive_interval)
            self._record(n, n_in, step_start, chosen)
        self.stopped_by = why

    def advance(self, duration: float, stage: str, n: int, adaptive: bool = False, tilt_time: float = 0.0) -> None:
        """Run ``duration`` [s]; with ``adaptive``, stop early once the pile has been at rest for
        ``rest_window`` and at least ``rest_min_time`` has passed; with ``tilt_time`` [s], the plane
        tilts from 0 to theta over its first ``tilt_time``, g turned every trace sample (the angle
        at the sample's start), then held at theta."""
        cfg = self.cfg
        chunk = self.cadence.chunk
        start = self.scene.step
        min_steps = int(round(cfg.rest_min_time / cfg.dt))
        window = int(round(cfg.rest_window / cfg.dt))
        rest_since: list[int | None] = [None]
        tilt_steps = int(round(tilt_time / cfg.dt))
        tilting = [tilt_steps > 0]
        if tilting[0]:
            self.scene.set_gravity(cfg.gravity_vector(0.0))

        def tick(scene: Scene) -> bool:
            done = scene.step - start
            if tilting[0]:  # the plane tilting; exactly theta from the end of the tilt on
                tilting[0] = done < tilt_steps
                scene.set_gravity(cfg.gravity_vector(cfg.theta * done / tilt_steps if tilting[0] else None))
            if done % chunk == 0:
                self.events.chunk(n, stage)
            if not adaptive:
                return False
            if self.at_rest():
                if rest_since[0] is None:
                    rest_since[0] = scene.step
            else:
                rest_since[0] = None
            return done >= min_steps and rest_since[0] is not None and scene.step - rest_since[0] >= window

        steps = int(round(duration / cfg.dt))
        every = self.cadence.check if adaptive else (self.cadence.trace if tilt_steps > 0 else chunk)
        self.scene.run(steps=steps, chunk=every, callback=tick)
        self.events.stage_end(n, stage)

    def at_rest(self) -> bool:
        """The adaptive interval's criterion at this instant: the fastest free (not imposed) sphere
        is slower than ``rest_speed`` and their mean kinetic energy (translation + rotation) is below
        ``rest_kinetic_energy``. True when no free sphere is left."""
        sc = self.scene
        free = (sc.active == 1) & (sc.imposed == 0)
        if not free.any():
            return True
        v2 = (sc.vel[free] ** 2).sum(axis=1)
        if not v2.max() < self.cfg.rest_speed ** 2:  # moving (or NaN): the energy need not be computed
            return False
        w2 = (sc.omega[free] ** 2).sum(axis=1)
        ke = 0.5 * (sc.mass[free] * v2 + sc.inertia[free] * w2).mean()
        return bool(ke < self.cfg.rest_kinetic_energy)

    def stop_reason(self, n: int) -> str | None:
        """Why the extractions end after extraction n (see STOPPED_BY), or None if they go on."""
        cfg = self.cfg
        if cfg.stop_after_avalanche and any(r["r"] > cfg.avalanche_threshold for r in self.rows):
            return "avalanche"
        if self.inside_ids().size == 0:  # emptied, also by the last extraction max_extractions allows
            return "empty"
        if cfg.max_extractions is not None and n >= cfg.max_extractions:
            return "max_extractions"
        return None

    # ------------------------------------------------------------------ measuring
    def n_in_system(self) -> int:
        """N_in: spheres not (yet) migrated and not being extracted: inside the footprint or within
        the one-diameter margin around it. Counting the margin too keeps r = N_out/N_in <= 1."""
        sc = self.scene
        return int(((sc.active == 1) & (sc.imposed == 0)).sum())

    def inside_ids(self) -> np.ndarray:
        """Ids of the spheres in the scene whose centre lies within the fence's footprint."""
        sc = self.scene
        ids = sc.ids
        return ids[(sc.imposed[ids] == 0) & self.fence.inside(sc.positions)]

    def _record(self, n: int, n_in: int, step_start: int, extracted: int) -> None:
        """Measure the end of interval n, keep the row, and tell the observers (``exp.rows`` holds it)."""
        row, fields = self.measure(n, n_in, step_start, extracted)
        self.rows.append(row)
        self.events.row(row, fields)

    def measure(self, n: int, n_in: int, step_start: int, extracted: int) -> tuple[dict[str, Any], tuple]:
        """The table row of extraction n (``storage.output.COLUMNS``) and the fields it was measured
        from: (z_i, E_i [J]) of every sphere, by id."""
        sc = self.scene
        z, e, _ = scene_fields(sc, self.cfg.contact_threshold * self.cfg.diameter)
        inside = self.inside_ids()
        migrated = (sc.removed_reason == L.MIGRATED) & (sc.removed_step > step_start) & (sc.removed_step <= sc.step)
        n_out = int(migrated.sum())
        f_floor, f_fence = sc.wall_loads()
        row = {
            "n": n, "t": round(sc.time, 9), "N_in": n_in, "N_out": n_out, "r": migration_ratio(n_out, n_in),
            "z_mean": float(z[inside].mean()) if inside.size else math.nan,
            "E_elastic": float(e[inside].sum()), "E_kinetic": sc.kinetic_energy(), "extracted_id": extracted,
            "N_active": int(sc.active.sum()), "F_floor": f_floor,
            "F_fence": f_fence, "step": sc.step, "sphere_steps": sc.sphere_steps, "N_asleep": int(sc.asleep.sum()),
        }
        if sc.tracks_energy:  # the energy balance's columns (the run file leaves them NaN otherwise)
            row.update(sc.energy_terms())
        return row, (z, e)

    # ------------------------------------------------------------------ which sphere
    def next_sphere(self, n: int, candidates: np.ndarray) -> int | None:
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
            why = self.where_is(chosen)
            if self.cfg.extraction_order_missing == "error":
                raise ExtractionOrderError(f"extraction {n}: sphere {chosen} (entry {self.order_pos} of extraction_order) "
                                           f"is not inside the fence: {why}. Use extraction_order_missing = 'skip' "
                                           "to skip such ids")
            self.events.note(f"extraction {n}: skipped sphere {chosen} (entry {self.order_pos} of extraction_order): {why}")
        return None

    def where_is(self, i: int) -> str:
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

    # ------------------------------------------------------------------ exact restarts
    def state(self) -> dict[str, Any]:
        """The protocol's part of a checkpoint (JSON): the random stream, the rows, the settling."""
        return {"rng": self.rng.bit_generator.state, "rows": self.rows, "z_settle": self.z_settle,
                "n_out_settle": self.n_out_settle, "order_pos": self.order_pos}

    def load_state(self, meta: dict[str, Any]) -> None:
        """Continue from a checkpoint's ``state()`` (after the scene's ``load_state``)."""
        # the trace buffer as this config sizes it (a resume may change frame_interval); a checkpoint
        # is taken after a stage's end, which empties the buffer, so nothing is lost
        self.scene.enable_trace(self.cadence.trace, self.cadence.chunk // self.cadence.trace + 2)
        self.rng.bit_generator.state = meta["rng"]
        self.rows = list(meta["rows"])
        self.z_settle = meta["z_settle"]
        self.n_out_settle = meta["n_out_settle"]
        self.order_pos = int(meta.get("order_pos", 0))
