"""The scene API: spheres, a floor, plates, a moving container; run it and read it back.

A ``Scene`` owns the arrays the compiled loop works on. Sphere ids are array indices: stable for
the whole life of the scene and never reused; a removed sphere keeps its id and is only marked
inactive. Everything is SI. Example, a head-on collision::

    from tiltdem import Scene, ContactLaw
    law = ContactLaw.from_restitution(mass=2.93e-3, kn=1e4, e_n=0.7, mu=0.7)
    sc = Scene(dt=1e-6, gravity=(0, 0, 0), contact=law)
    sc.add_spheres([[0, 0, 0], [0.0400001, 0, 0]], radius=0.02, mass=2.93e-3,
                   velocities=[[0.5, 0, 0], [-0.5, 0, 0]])
    sc.run(time=2e-3)
    print(sc.velocities)
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..contact.parameters import ContactLaw
from ..errors import NumericalInstability
from ..numerics import prepare_kernels
from . import energy as EN
from . import loop as L
from . import state as S
from .neighbors import default_skin

# relative tolerance of the sliding test (Contacts.sliding): a cut spring equals the cap to rounding
SLIDING_RTOL = 1e-9


@dataclass(frozen=True)
class Contacts:
    """The contacts of a scene at one instant (delta >= 0), one row each.

    kind: 0 sphere-sphere, 1 sphere-floor, 2 sphere-plate. id1 is the first sphere (or the floor
    (-1) / plate index for walls, see ``kind``), id2 the sphere. overlap [m], normal (from 1 to 2),
    fn [N] normal force magnitude, ft [N] tangential force on body 2, both from the last step.
    sliding: the contact slid at the last step, i.e. its stored tangential spring |F_s| was cut to
    the Coulomb cap: fn > 0 and |F_s| >= (1 - ``SLIDING_RTOL``) mu fn (mu of the sphere or the wall
    law). A sticking contact has |F_s| <= mu fn; its total ft adds the viscous shear and may exceed
    mu fn, which is why the test is on the spring.
    """

    kind: np.ndarray
    id1: np.ndarray
    id2: np.ndarray
    overlap: np.ndarray
    normal: np.ndarray
    fn: np.ndarray
    ft: np.ndarray
    sliding: np.ndarray

    def __len__(self) -> int:
        return int(self.kind.shape[0])


class Scene:
    """A DEM scene in the plane's frame (floor z = floor_z, any gravity vector).

    Parameters: dt [s] (> 0); gravity [m/s^2] (3); contact: the law's coefficients; skin [m] of
    the Verlet lists (default 0.2 R of the first spheres added); cundall: YADE's global damping
    lambda in [0, 1) (0 = off); vmax [m/s]: a sphere faster than this stops the run as unstable;
    trace_every: record (t, kinetic energy, active count) every so many steps (0 = off; up to
    TRACE_CAPACITY rows, read with ``take_trace()`` or ``trace_rows()``); threads: Numba threads
    for the step (> 1 selects the threaded passes of ``engine.passes``, which give the same bits);
    threaded_passes: force the threaded passes on (True, e.g. on one thread, to compare them) or
    off (False); energy_balance: keep the energy balance (``engine.energy``, ``energy_terms()``;
    costs time, leaves the trajectory as it is).

    The state lives in the named bundles of ``engine.state`` (``spheres``, ``pairs``, ``walls``,
    ``params``, ``counts``, ...): read them, change them only through the methods.
    """

    def __init__(self, dt: float, gravity: Sequence[float], contact: ContactLaw, skin: float | None = None,
                 cundall: float = 0.0, vmax: float = 100.0, trace_every: int = 0, threads: int = 1,
                 threaded_passes: bool | None = None, energy_balance: bool = False):
        prepare_kernels()  # before any kernel runs: fresh kernel caches, the threading layer (numerics)
        gravity_a = np.asarray(gravity, dtype=np.float64).reshape(-1).copy()
        _check(math.isfinite(float(dt)) and float(dt) > 0.0, "dt", dt, "must be a finite time step > 0 s")
        _check(gravity_a.shape == (3,) and bool(np.isfinite(gravity_a).all()), "gravity", gravity,
               "must be 3 finite components [m/s^2]")
        _check(skin is None or (math.isfinite(float(skin)) and float(skin) > 0.0), "skin", skin, "must be > 0 m")
        _check(0.0 <= float(cundall) < 1.0, "cundall", cundall, "must be in [0, 1)")
        _check(float(vmax) > 0.0, "vmax", vmax, "must be > 0 m/s (inf: no blow-up check)")
        _check(int(trace_every) >= 0, "trace_every", trace_every, "must be >= 0 steps")
        _check(int(threads) >= 1, "threads", threads, "must be >= 1")
        self.contact = contact
        self.threads = int(threads)
        self._skin = None if skin is None else float(skin)
        self.params = S.Params(
            dt=float(dt), skin=0.0 if skin is None else float(skin), cundall=float(cundall), vmax=float(vmax),
            gravity=gravity_a, coef=contact.coefficient_table(), has_floor=False, floor_moves=True,
            shake_amplitude=np.zeros(3), shake_period=0.0, shake_start=0.0, shake_end=0.0, kill_box=np.zeros(4),
            kill_box_on=False, threaded=bool(self.threads > 1 if threaded_passes is None else threaded_passes),
            track_energy=bool(energy_balance), trace_every=0, sleeping=False, sleep_speed=0.0, sleep_steps=0,
            sleep_imbalance=0.0, wake_imbalance=0.0)
        self._sleep_time = 0.0  # [s] (set_sleeping)
        # what advances the state: None, the compiled CPU loop (engine.loop.run_steps); else a callable
        # stepper(scene, n_steps) -> (steps done, why, detail) with run_steps's meaning, which must do
        # all n_steps unless it stops for UNSTABLE or PAIRS_FULL (tiltdem.ensemble steps on a GPU)
        self.stepper: Callable[["Scene", int], tuple[int, int, int]] | None = None
        self.counts = S.new_counts()
        self.counts.rebuild[0] = 1
        self.spheres = S.new_spheres(0)
        self.sleep = S.new_sleep(0)
        self.walls = S.new_walls(0, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int8), 0.0)
        self.pairs = S.new_pairs(16)
        self._new_scratch(EN.new_accumulators())
        self.trace = S.Trace(rows=np.full((0, S.N_TRACE), np.nan))
        if trace_every > 0:
            self.enable_trace(int(trace_every), self.TRACE_CAPACITY)

    # ------------------------------------------------------------------ allocation
    def _new_scratch(self, acc: np.ndarray | None = None) -> None:
        """The loop's scratch and the energy balance's step terms, sized for the spheres, plates and
        pair capacity, around the accumulators ``acc`` (default: the book's, kept)."""
        n, capacity = self.n_spheres, self.pairs.i.shape[0]
        self.scratch = S.new_scratch(n, capacity)
        self.book = S.new_energy_book(self.book.acc if acc is None else acc, n, self.walls.box_lo.shape[0], capacity)

    def _grow_pairs(self, needed: int) -> None:
        """Room for ``needed`` pairs and more; the pairs in use keep their state."""
        n_pairs = self.n_pairs
        old = self.pairs
        self.pairs = S.new_pairs(max(int(needed * 1.5) + 16, 16))
        for new, o in zip(self.pairs, old):
            new[:n_pairs] = o[:n_pairs]
        self._new_scratch()

    def set_threads(self, threads: int, threaded_passes: bool | None = None) -> None:
        """Run the next steps on ``threads`` Numba threads (> 1: the threaded passes, or as
        ``threaded_passes`` says); the trajectory's bits do not depend on it."""
        _check(int(threads) >= 1, "threads", threads, "must be >= 1")
        self.threads = int(threads)
        self._set_params(threaded=bool(self.threads > 1 if threaded_passes is None else threaded_passes))

    def _set_params(self, **changes) -> None:
        self.params = self.params._replace(**changes)

    # ------------------------------------------------------------------ building
    def add_spheres(self, positions, radius, mass, velocities=None, spins=None, inertia=None) -> np.ndarray:
        """Add spheres; returns their ids. radius [m] and mass [kg] scalar or per sphere;
        velocities [m/s] and spins [rad/s] default to zero; inertia [kg m^2] defaults to (2/5) m R^2."""
        positions = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        k = positions.shape[0]
        if positions.shape[1] != 3:
            raise ValueError("positions must have shape (n, 3)")
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (k,))
        mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (k,))
        if np.any(radius <= 0) or np.any(mass <= 0):
            raise ValueError("radius and mass must be positive")
        inertia = 0.4 * mass * radius**2 if inertia is None else np.broadcast_to(np.asarray(inertia, float), (k,))
        with self._energy_from_outside("initial"):
            return self._add_spheres(positions, radius, mass, velocities, spins, inertia)

    def _add_spheres(self, positions, radius, mass, velocities, spins, inertia) -> np.ndarray:
        k = positions.shape[0]
        n0 = self.n_spheres
        old, old_walls = self.spheres, self.walls
        sp = S.new_spheres(n0 + k)
        for new, o in zip(sp, old):
            new[:n0] = o
        sp.pos[n0:] = positions
        if velocities is not None:
            sp.vel[n0:] = np.asarray(velocities, dtype=np.float64).reshape(k, 3)
        if spins is not None:
            sp.omega[n0:] = np.asarray(spins, dtype=np.float64).reshape(k, 3)
        sp.radius[n0:] = radius
        sp.mass[n0:] = mass
        sp.inertia[n0:] = inertia
        sp.active[n0:] = 1
        self.spheres = sp
        old_sleep = self.sleep
        self.sleep = S.new_sleep(n0 + k)
        for new, o in zip(self.sleep, old_sleep):
            new[:n0] = o
        self.wake()
        self._new_walls(old_walls, n0, old_walls.box_lo.shape[0])
        if self.pairs.i.shape[0] < 8 * (n0 + k):
            self._grow_pairs(8 * (n0 + k))
        self._new_scratch()
        if self._skin is None:
            self._skin = default_skin(float(radius[0]))
        self._set_params(skin=self._skin)
        return np.arange(n0, n0 + k)

    def _new_walls(self, old: S.Walls, n_old: int, p_old: int, box_lo=None, box_hi=None, box_moves=None) -> None:
        """Walls for the current spheres and the plates (``box_*``, default the old ones), keeping
        the first ``n_old`` spheres' contacts on the floor and on the first ``p_old`` plates; the
        plate candidates are rebuilt before the next step."""
        w = S.new_walls(self.n_spheres, old.box_lo if box_lo is None else box_lo,
                        old.box_hi if box_hi is None else box_hi, old.box_moves if box_moves is None else box_moves,
                        float(old.floor_z[0]))
        for name in ("floor_shear", "floor_fn", "floor_ft"):
            getattr(w, name)[:n_old] = getattr(old, name)[:n_old]
        for name in ("plate_shear", "plate_normal", "plate_fn", "plate_ft"):
            getattr(w, name)[:n_old, :p_old] = getattr(old, name)[:n_old, :p_old]
        self.walls = w
        self.counts.n_cand[0] = 0
        self.counts.rebuild[0] = 1

    def add_floor(self, z: float = 0.0, moves_with_container: bool = True) -> None:
        """An infinite floor plane at height z [m] with normal +z."""
        self.wake()
        with self._energy_from_outside("initial"):
            self._set_params(has_floor=True, floor_moves=bool(moves_with_container))
            self.walls.floor_z[0] = z

    def add_plate(self, lo: Sequence[float], hi: Sequence[float], moves_with_container: bool = True) -> int:
        """An axis-aligned box plate from corner lo to corner hi [m]; returns its index."""
        lo_a = np.asarray(lo, dtype=np.float64).reshape(1, 3)
        hi_a = np.asarray(hi, dtype=np.float64).reshape(1, 3)
        if np.any(hi_a <= lo_a):
            raise ValueError("plate corners must satisfy lo < hi on every axis")
        self.wake()
        with self._energy_from_outside("initial"):
            w = self.walls
            p_old = w.box_lo.shape[0]
            self._new_walls(w, self.n_spheres, p_old, np.vstack([w.box_lo, lo_a]), np.vstack([w.box_hi, hi_a]),
                            np.append(w.box_moves, np.int8(1 if moves_with_container else 0)))
            self._new_scratch()
        return self.walls.box_lo.shape[0] - 1

    def set_container_motion(self, amplitude: Sequence[float], period: float = 0.0, start: float = 0.0,
                             end: float = np.inf) -> None:
        """Velocity of the floor and moving plates: amplitude sin(2 pi (t - start)/period) [m/s] for
        start <= t < end (period 0: constant amplitude)."""
        amplitude_a = np.asarray(amplitude, dtype=np.float64).reshape(-1)
        _check(amplitude_a.shape == (3,) and bool(np.isfinite(amplitude_a).all()), "amplitude", amplitude,
               "must be 3 finite components [m/s]")
        _check(math.isfinite(period) and period >= 0.0, "period", period, "must be >= 0 s (0: constant velocity)")
        _check(start <= end, "end", end, f"must be >= start = {start!r} s")
        self.wake()
        self._set_params(shake_amplitude=np.asarray(amplitude, dtype=np.float64).reshape(3).copy(),
                         shake_period=float(period), shake_start=float(start), shake_end=float(end))

    def set_gravity(self, gravity: Sequence[float]) -> None:
        """Change g [m/s^2] (3 components, the plane's frame) from the next step on: e.g. tilt the
        plane during a run (results/quasi_static_tilt.py)."""
        gravity_a = np.asarray(gravity, dtype=np.float64).reshape(-1).copy()
        _check(gravity_a.shape == (3,) and bool(np.isfinite(gravity_a).all()), "gravity", gravity,
               "must be 3 finite components [m/s^2]")
        self._set_params(gravity=gravity_a)

    def set_removal_box(self, xmin: float, xmax: float, ymin: float, ymax: float) -> None:
        """Spheres whose centre leaves this rectangle [m] are removed and counted as migrated."""
        _check(xmin < xmax and ymin < ymax, "removal box", (xmin, xmax, ymin, ymax), "needs xmin < xmax and ymin < ymax")
        self.wake()  # a sleeper does not test the box
        self._set_params(kill_box=np.array([xmin, xmax, ymin, ymax], dtype=np.float64), kill_box_on=True)

    def impose_velocity(self, ids, velocity: Sequence[float], remove_above: float | None = None) -> None:
        """Block all degrees of freedom of ``ids`` and move them at ``velocity`` [m/s] (spin set to 0);
        remove them once their centre is above ``remove_above`` [m]."""
        ids = np.atleast_1d(ids)
        sp = self.spheres
        self.wake()  # the whole pile: the extraction's elastic wave crosses it within ~20 ms
        with self._energy_from_outside("extraction"):  # the jump of their kinetic energy is the constraint's work
            sp.imposed[ids] = 1
            sp.vel[ids] = np.asarray(velocity, dtype=np.float64)
            sp.omega[ids] = 0.0
        if remove_above is not None:
            sp.remove_above[ids] = remove_above

    def remove(self, ids) -> None:
        """Remove spheres now (their contacts are erased at the next step)."""
        sp = self.spheres
        ids = np.atleast_1d(ids)
        ids = ids[sp.active[ids] == 1]
        self.wake()
        with self._energy_from_outside("removed"):
            sp.active[ids] = 0
        sp.removed_step[ids] = self.step
        sp.removed_reason[ids] = L.REMOVED_BY_USER
        self.counts.rebuild[0] = 1  # the lists must never hold removed spheres

    def rebuild_neighbours(self) -> None:
        """Ask for a neighbour-list rebuild before the next step (history is carried over)."""
        self.counts.rebuild[0] = 1

    def refresh_neighbours(self) -> None:
        """Rebuild the neighbour lists now if they are out of date (used before measurements). A
        rebuild carries every pair's spring and last forces, so a measurement right after a removal
        still sees them; the trajectory does not depend on when the lists are rebuilt."""
        while self.counts.rebuild[0] != 0:
            ok, needed = L.rebuild(self.spheres, self.pairs, self.walls, self.params.skin, self.counts, self.scratch)
            if not ok:
                self._grow_pairs(int(needed))

    # ------------------------------------------------------------------ running
    @property
    def dt(self) -> float:
        """The time step [s]."""
        return self.params.dt

    @dt.setter
    def dt(self, value: float) -> None:
        """Change the time step [s] between runs (no stability check: the loop's vmax stops a blow-up)."""
        value = float(value)
        _check(math.isfinite(value) and value > 0.0, "dt", value, "must be a finite time step > 0 s")
        self._set_params(dt=value)
        if self.params.sleeping:  # the same sleep time in seconds
            self._set_params(sleep_steps=max(1, int(round(self._sleep_time / value))))

    @property
    def step(self) -> int:
        return int(self.counts.step[0])

    @property
    def time(self) -> float:
        return self.step * self.dt

    @property
    def n_pairs(self) -> int:
        """Pairs in the Verlet list (``pairs`` rows in use)."""
        return int(self.counts.n_pairs[0])

    @property
    def neighbour_rebuilds(self) -> int:
        """How many times the neighbour lists were rebuilt so far."""
        return int(self.counts.n_rebuilds[0])

    TRACE_CAPACITY = 20_000  # rows of the trace that Scene(trace_every=...) keeps (then it stops; see enable_trace)

    def trace_rows(self) -> np.ndarray:
        """The trace rows recorded so far (``loop.TRACE_COLUMNS``), a copy."""
        return self.trace.rows[:int(self.counts.trace_n[0])].copy()

    def take_trace(self) -> np.ndarray:
        """The trace rows recorded since the last call (a copy), and empty the buffer: (t, E_kinetic,
        N_active), then the energy balance's terms when the scene keeps it (``loop.TRACE_COLUMNS``)."""
        m = int(self.counts.trace_n[0])
        rows = self.trace.rows[:m, :(S.N_TRACE if self.tracks_energy else 3)].copy()
        self.counts.trace_n[0] = 0
        return rows

    def enable_trace(self, every: int, capacity: int) -> None:
        """Record (t, kinetic energy, active count, the energy balance's terms) every ``every``
        steps, up to ``capacity`` rows (``loop.TRACE_COLUMNS``; the energy terms NaN unless tracked)."""
        _check(int(every) >= 0, "every", every, "must be >= 0 steps")
        self._set_params(trace_every=int(every))
        self.counts.trace_n[0] = 0
        self.trace = S.Trace(rows=np.full((int(capacity), S.N_TRACE), np.nan))

    def run(self, time: float | None = None, steps: int | None = None, chunk: int = 0,
            callback: Callable[["Scene"], bool | None] | None = None) -> int:
        """Advance by ``time`` [s] (rounded to whole steps) or ``steps``. With ``chunk`` > 0 the loop
        returns to Python every ``chunk`` steps to call ``callback(scene)`` (progress, checks); a
        callback that returns True stops the run there. Returns the number of steps done."""
        if (time is None) == (steps is None):
            raise ValueError("give exactly one of time or steps")
        if steps is None:
            steps = int(round(time / self.dt))
        remaining = int(steps)
        total = remaining
        chunk = remaining if chunk <= 0 else chunk
        into_chunk = 0  # steps done of the current chunk (a pair-list overflow stops the loop inside one)
        while remaining > 0:
            todo = min(chunk - into_chunk, remaining)
            done, why, detail = self._run_compiled(todo)
            remaining -= done
            into_chunk += done
            if why == L.PAIRS_FULL:  # grow the lists and finish the same chunk: callbacks stay on the grid
                self._grow_pairs(int(detail))
                continue
            into_chunk = 0
            if why == L.UNSTABLE:
                i = int(detail)
                sp = self.spheres
                raise NumericalInstability(
                    f"numerical instability at step {self.step} (t = {self.time:.6f} s): sphere {i} has "
                    f"velocity {sp.vel[i].tolist()} m/s at {sp.pos[i].tolist()} m; reduce dt or check the "
                    f"contact stiffness", sphere=i, step=self.step)
            if callback is not None and callback(self):
                break
        return total - remaining

    def _run_compiled(self, n_steps: int) -> tuple[int, int, int]:
        if self.tracks_energy and not self._energy_started:
            self._start_energy()
        if self.stepper is not None:
            done, why, detail = self.stepper(self, n_steps)
            return int(done), int(why), int(detail)
        return self.run_steps_cpu(n_steps)

    def run_steps_cpu(self, n_steps: int) -> tuple[int, int, int]:
        """``n_steps`` steps of the compiled CPU loop (``engine.loop.run_steps``): (done, why, detail)."""
        n_chunks = 1
        if self.params.threaded:
            import numba

            n_chunks = min(self.threads, numba.config.NUMBA_NUM_THREADS)
            numba.set_num_threads(n_chunks)
        done, why, detail = L.run_steps(n_steps, self.params, self.counts, self.spheres, self.pairs, self.walls,
                                        self.scratch, self.book, self.trace, self.sleep, n_chunks)
        return int(done), int(why), int(detail)

    # ------------------------------------------------------------------ sleeping spheres
    def set_sleeping(self, on: bool, speed: float = 2e-9, time: float = 0.05, imbalance: float = 1e-5,
                     wake: float = 1e-4) -> None:
        """Let spheres at rest sleep (``engine.sleep``): a free sphere slower than ``speed`` [m/s]
        (its spin times its radius too) with a net force below ``imbalance`` times its weight for
        ``time`` [s] stops being integrated, until its net force exceeds ``wake`` times its weight.
        Off (``on`` False) wakes every sphere. Not with the energy balance (a sphere put to sleep
        loses its last kinetic energy, which the balance has no term for)."""
        if not on:
            self.wake()
            self._set_params(sleeping=False)
            return
        if self.tracks_energy:
            raise ValueError("sleeping spheres cannot be used with the energy balance (energy_balance = True)")
        _check(math.isfinite(speed) and speed > 0.0, "speed", speed, "must be > 0 m/s")
        _check(math.isfinite(time) and time > 0.0, "time", time, "must be > 0 s")
        _check(math.isfinite(imbalance) and imbalance > 0.0, "imbalance", imbalance, "must be > 0 (of the weight)")
        _check(math.isfinite(wake) and wake >= imbalance, "wake", wake, f"must be >= imbalance = {imbalance!r}")
        self._sleep_time = float(time)
        self._set_params(sleeping=True, sleep_speed=float(speed), sleep_steps=max(1, int(round(time / self.dt))),
                         sleep_imbalance=float(imbalance), wake_imbalance=float(wake))

    def wake(self) -> None:
        """Wake every sleeping sphere."""
        L.wake_all(self.sleep, self.counts)

    @property
    def asleep(self) -> np.ndarray:
        """Per sphere id: True while it sleeps (a copy)."""
        return self.sleep.asleep.astype(bool)

    @property
    def sphere_steps(self) -> int:
        """Sphere-steps integrated so far (the active spheres of every step, less the sleeping ones)."""
        return int(self.counts.sphere_steps[0])

    # ------------------------------------------------------------------ energy balance
    @property
    def tracks_energy(self) -> bool:
        """Whether the loop keeps the energy balance (``energy_balance`` of the constructor)."""
        return self.params.track_energy

    @property
    def energy(self) -> np.ndarray:
        """The energy balance's accumulators [J] (``engine.energy``'s E_* indices; read only)."""
        return self.book.acc

    @property
    def _energy_started(self) -> bool:
        """The balance is kept and has its initial energy (set at the first step)."""
        return self.tracks_energy and not math.isnan(self.book.acc[EN.E_INITIAL])

    def _state_energy(self) -> tuple[float, float, float, float, float]:
        """(E_kin_trans, E_kin_rot, E_el_normal, E_el_tangential, E_grav) [J] now (engine.energy)."""
        return EN.state_energy(self.spheres, self.pairs, self.n_pairs, self.walls, self.params)

    def _start_energy(self) -> None:
        """Start the balance here: zero works, the energy now as the initial energy."""
        self.refresh_neighbours()  # the rebuild the first step would do, so that E_el counts every contact
        k_t, k_r, e_n, e_t, e_g = self._state_energy()
        acc = self.book.acc
        acc[:] = 0.0
        acc[EN.E_INITIAL] = k_t + k_r + e_n + e_t + e_g
        acc[EN.E_INITIAL_KE_EL] = k_t + k_r + e_n + e_t
        acc[EN.E_INITIAL_EL] = e_n + e_t

    @contextlib.contextmanager
    def _energy_from_outside(self, to: str) -> Iterator[None]:
        """Book the change of the scene's energy that the block makes (spheres or walls added, a
        velocity imposed, spheres removed from Python) to the balance term ``to``: "initial",
        "extraction" or "removed". Nothing to book before the balance has started."""
        if not self._energy_started:
            yield
            return
        before = self._state_energy()
        yield
        after = self._state_energy()
        acc = self.book.acc
        d_total = sum(after) - sum(before)
        d_el = (after[2] + after[3]) - (before[2] + before[3])
        if to == "initial":
            acc[EN.E_INITIAL] += d_total
            acc[EN.E_INITIAL_KE_EL] += d_total - (after[4] - before[4])
            acc[EN.E_INITIAL_EL] += d_el
        elif to == "extraction":
            acc[EN.W_EXTRACTION] += d_total
        elif to == "removed":
            acc[EN.E_REMOVED] -= d_total
            acc[EN.E_REMOVED_EL] -= d_el
        else:
            raise ValueError(f"unknown energy term {to!r}")

    def energy_terms(self) -> dict[str, float]:
        """The energy balance now (``engine.energy.COLUMNS``, J): state functions, cumulative works
        and losses since the first step, the integrator's error, the residual and its scale. All NaN
        for a scene that does not track energy (or has not run yet)."""
        out = np.full(EN.N_COLUMNS, np.nan)
        if self._energy_started:
            EN.energy_row(out, 0, self.book.acc, *self._state_energy())
        return dict(zip(EN.COLUMNS, out.tolist()))

    # ------------------------------------------------------------------ exact restarts
    def _bundles(self) -> dict[str, tuple]:
        return {"spheres": self.spheres, "pairs": self.pairs, "walls": self.walls, "params": self.params,
                "counts": self.counts, "sleep": self.sleep, "energy": self.book, "trace": self.trace}

    def state(self) -> dict[str, np.ndarray]:
        """Copies of the state the loop reads and writes (``engine.state.SAVED``: "spheres.pos",
        "pairs.shear", "counts.step", ...; no scratch): with ``load_state`` on a scene built the
        same way, the run continues bit for bit (on any number of threads)."""
        out = S.state_arrays(self._bundles())
        out["skin_default"] = np.array(np.nan if self._skin is None else self._skin)
        return out

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore ``state()``. Refuses (ValueError) a state whose keys are not exactly this scene's
        (a state from another tiltdem, or not a scene state), or whose arrays have another dtype or
        shape (the pair and trace capacities aside)."""
        mine = S.state_arrays(self._bundles())
        wanted = set(mine) | {"skin_default"}
        if set(state) != wanted:
            missing, unknown = sorted(wanted - set(state)), sorted(set(state) - wanted)
            raise ValueError(f"not a state of this scene: lacks {missing}, has unknown {unknown}")
        for name, old in mine.items():
            new = np.asarray(state[name])
            if new.dtype != old.dtype or new.ndim != old.ndim:
                raise ValueError(f"scene state array {name!r} has dtype {new.dtype}/{new.ndim}-d, expected "
                                 f"{old.dtype}/{old.ndim}-d")
            if name not in S.CAPACITY_SIZED and new.shape != old.shape:
                raise ValueError(f"scene state array {name!r} has shape {new.shape}, expected {old.shape}")

        def bundle(kind, name):
            return kind(**{f: np.array(state[f"{name}.{f}"]) for f in kind._fields})

        self.spheres = bundle(S.Spheres, "spheres")
        self.pairs = bundle(S.Pairs, "pairs")
        self.walls = bundle(S.Walls, "walls")
        self.counts = bundle(S.Counts, "counts")
        self.trace = bundle(S.Trace, "trace")
        sleep = S.new_sleep(self.spheres.pos.shape[0])
        self.sleep = sleep._replace(**{f: np.array(state[f"sleep.{f}"]) for f in S.SAVED["sleep"]})
        types = {f: type(getattr(self.params, f)) for f in S.SAVED["params"]}
        self.params = self.params._replace(**{
            f: (np.array(state[f"params.{f}"]) if types[f] is np.ndarray else types[f](state[f"params.{f}"][()]))
            for f in S.SAVED["params"]})
        self._sleep_time = self.params.sleep_steps * self.params.dt
        self._new_scratch(np.array(state["energy.acc"]))  # for the restored pair capacity
        skin = float(state["skin_default"])
        self._skin = None if np.isnan(skin) else skin

    # ------------------------------------------------------------------ reading
    @property
    def n_spheres(self) -> int:
        """Spheres ever added (ids 0 .. n_spheres - 1)."""
        return int(self.spheres.pos.shape[0])

    @property
    def ids(self) -> np.ndarray:
        """Ids of the spheres still in the scene."""
        return np.flatnonzero(self.spheres.active)

    @property
    def positions(self) -> np.ndarray:
        """Centres [m] of the spheres in the scene, in id order (a copy)."""
        return self.spheres.pos[self.spheres.active == 1].copy()

    @property
    def velocities(self) -> np.ndarray:
        """Velocities [m/s] (half-step, leapfrog) of the spheres in the scene, in id order."""
        return self.spheres.vel[self.spheres.active == 1].copy()

    @property
    def spins(self) -> np.ndarray:
        """Angular velocities [rad/s] of the spheres in the scene, in id order."""
        return self.spheres.omega[self.spheres.active == 1].copy()

    # every sphere's array by id, inactive ones included (views of ``spheres``: read, do not write)
    pos = property(lambda self: self.spheres.pos, doc="(n, 3) centres [m], by id")
    vel = property(lambda self: self.spheres.vel, doc="(n, 3) half-step velocities [m/s], by id")
    omega = property(lambda self: self.spheres.omega, doc="(n, 3) angular velocities [rad/s], by id")
    radius = property(lambda self: self.spheres.radius, doc="(n,) radii [m], by id")
    mass = property(lambda self: self.spheres.mass, doc="(n,) masses [kg], by id")
    inertia = property(lambda self: self.spheres.inertia, doc="(n,) moments of inertia [kg m^2], by id")
    active = property(lambda self: self.spheres.active, doc="(n,) 1 while in the scene, by id")
    imposed = property(lambda self: self.spheres.imposed, doc="(n,) 1 if its velocity is imposed, by id")
    removed_step = property(lambda self: self.spheres.removed_step, doc="(n,) the step it left at (-1: in)")
    removed_reason = property(lambda self: self.spheres.removed_reason,
                              doc="(n,) why it left (engine.removal: KEPT, EXTRACTED, MIGRATED, REMOVED_BY_USER)")
    force = property(lambda self: self.spheres.force, doc="(n, 3) last step's contact forces [N], by id")
    torque = property(lambda self: self.spheres.torque, doc="(n, 3) last step's contact torques [N m], by id")

    def wall_loads(self) -> tuple[float, float]:
        """The last step's total normal force [N] of the spheres in the scene on the floor, and on
        the plates (all of them)."""
        inside = self.spheres.active == 1
        return float(self.walls.floor_fn[inside].sum()), float(self.walls.plate_fn[inside].sum())

    def plates(self) -> tuple[np.ndarray, np.ndarray]:
        """The plates' corners now: (lo, hi), each (p, 3) [m] (copies)."""
        return self.walls.box_lo.copy(), self.walls.box_hi.copy()

    def neighbour_lists(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The lists after ``refresh_neighbours``: (pair_i, pair_j, cand_s, cand_p) (copies): the
        sphere pairs of the Verlet list (i < j) and the (sphere, plate) candidates."""
        self.refresh_neighbours()
        n_cand = int(self.counts.n_cand[0])
        return (self.pairs.i[:self.n_pairs].copy(), self.pairs.j[:self.n_pairs].copy(),
                self.walls.cand_s[:n_cand].copy(), self.walls.cand_p[:n_cand].copy())

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy [J] of the spheres in the scene."""
        sp = self.spheres
        return float(L.kinetic_energy(sp.vel, sp.omega, sp.mass, sp.inertia, sp.active))

    def contacts(self) -> Contacts:
        """All contacts with delta >= 0 at the current positions, with forces from the last step."""
        self.refresh_neighbours()
        return contacts_of(self.spheres, self.pairs, self.walls, self.n_pairs, self.params.has_floor, self.contact)

    def capture(self) -> dict[str, Any]:
        """What the reading methods of this instant need, copied (``SceneAt`` reads it back): the
        spheres' positions, velocities, spins, last forces and torques, the pairs of the lists with
        their last forces and springs, the floor's and plates' (0.26 ms at 90 spheres, against 2.4 ms
        to compute the contacts and fields: ``CollapseFrames`` captures and computes them only if
        the frames are written). Arrays and JSON scalars, so a checkpoint can hold it."""
        self.refresh_neighbours()
        sp, pr, w = self.spheres, self.pairs, self.walls
        m, c = self.n_pairs, int(self.counts.n_cand[0])
        out: dict[str, Any] = {"t": self.time, "step": self.step, "has_floor": bool(self.params.has_floor)}
        for name in CAPTURED_SPHERES:
            out["spheres_" + name] = getattr(sp, name).copy()
        for name in CAPTURED_PAIRS:
            out["pairs_" + name] = getattr(pr, name)[:m].copy()
        for name in CAPTURED_WALLS:
            out["walls_" + name] = getattr(w, name).copy()
        for name in CAPTURED_CANDIDATES:
            out["walls_" + name] = getattr(w, name)[:c].copy()
        return out

    @staticmethod
    def _sliding(fn: np.ndarray, spring: np.ndarray, mu: float) -> np.ndarray:
        """Contacts.sliding for normal forces fn [N] and stored springs (n, 3) [N] of a law with friction mu."""
        cap = mu * fn  # mu N
        return (fn > 0) & (np.linalg.norm(spring, axis=1) >= (1.0 - SLIDING_RTOL) * cap)


# what Scene.capture copies of each bundle
CAPTURED_SPHERES = ("pos", "vel", "omega", "radius", "active", "force", "torque")
CAPTURED_PAIRS = ("i", "j", "fn", "ft", "shear")
CAPTURED_WALLS = ("floor_z", "floor_fn", "floor_ft", "floor_shear", "box_lo", "box_hi", "plate_fn", "plate_ft",
                  "plate_shear")
CAPTURED_CANDIDATES = ("cand_s", "cand_p")  # the (sphere, plate) candidates in use


def contacts_of(sp, pr, w, n_pairs: int, has_floor: bool, contact: ContactLaw) -> Contacts:
    """``Scene.contacts`` of the bundles ``sp``, ``pr``, ``w`` (or their captured fields) with up-to-date lists."""
    pos, radius, active = sp.pos, sp.radius, sp.active
    rows: list[tuple] = []
    if n_pairs:
        i, j = pr.i[:n_pairs], pr.j[:n_pairs]
        d = pos[j] - pos[i]
        dist = np.linalg.norm(d, axis=1)
        delta = radius[i] + radius[j] - dist
        keep = (delta >= 0) & (active[i] == 1) & (active[j] == 1)
        k = np.flatnonzero(keep)
        rows.append((np.zeros(k.size, int), i[k], j[k], delta[k], d[k] / dist[k, None],
                     pr.fn[k], pr.ft[k], Scene._sliding(pr.fn[k], pr.shear[k], contact.sphere.mu)))
    if has_floor:
        delta = radius - (pos[:, 2] - w.floor_z[0])
        k = np.flatnonzero((delta >= 0) & (active == 1))
        nrm = np.tile([0.0, 0.0, 1.0], (k.size, 1))
        rows.append((np.ones(k.size, int), np.full(k.size, -1), k, delta[k], nrm, w.floor_fn[k], w.floor_ft[k],
                     Scene._sliding(w.floor_fn[k], w.floor_shear[k], contact.wall.mu)))
    for p in range(w.box_lo.shape[0]):
        closest = np.clip(pos, w.box_lo[p], w.box_hi[p])
        d = pos - closest
        dist = np.linalg.norm(d, axis=1)
        normal = d / np.where(dist > 0, dist, 1.0)[:, None]
        inside = np.flatnonzero(dist == 0)
        if inside.size:  # centre inside the box: out through the nearest face, as the kernel
            gaps = np.hstack([pos[inside] - w.box_lo[p], w.box_hi[p] - pos[inside]])
            face = gaps.argmin(axis=1)
            normal[inside] = 0.0
            normal[inside, face % 3] = np.where(face < 3, -1.0, 1.0)
            dist[inside] = -gaps.min(axis=1)
        delta = radius - dist
        k = np.flatnonzero((delta >= 0) & (active == 1))
        rows.append((np.full(k.size, 2), np.full(k.size, p), k, delta[k], normal[k], w.plate_fn[k, p],
                     w.plate_ft[k, p], Scene._sliding(w.plate_fn[k, p], w.plate_shear[k, p], contact.wall.mu)))
    if not rows:
        e = np.zeros(0)
        return Contacts(e.astype(int), e.astype(int), e.astype(int), e, np.zeros((0, 3)), e, np.zeros((0, 3)),
                        e.astype(bool))
    cols = list(zip(*rows))
    return Contacts(*(np.concatenate(c) for c in cols))


class SceneAt:
    """A scene as ``Scene.capture`` saw it: the reading methods that ``observers.sphere_state`` and
    ``measure.contacts.scene_fields`` use (ids, positions, velocities, spins, force, torque, contacts,
    neighbour_lists, plates, time, step), giving what the scene's own gave at that instant, to the bit."""

    def __init__(self, captured: dict[str, Any], contact: ContactLaw):
        self.contact = contact
        self.time = float(captured["t"])
        self.step = int(captured["step"])
        self.has_floor = bool(captured["has_floor"])
        self.spheres = SimpleNamespace(**{k: captured["spheres_" + k] for k in CAPTURED_SPHERES})
        self.pairs = SimpleNamespace(**{k: captured["pairs_" + k] for k in CAPTURED_PAIRS})
        self.walls = SimpleNamespace(**{k: captured["walls_" + k] for k in CAPTURED_WALLS + CAPTURED_CANDIDATES})
        self.n_pairs = int(self.pairs.i.shape[0])

    # Scene's own reading methods, on the captured bundles
    pos, radius, active, force, torque = Scene.pos, Scene.radius, Scene.active, Scene.force, Scene.torque
    ids, positions, velocities, spins, plates = Scene.ids, Scene.positions, Scene.velocities, Scene.spins, Scene.plates

    def contacts(self) -> Contacts:
        return contacts_of(self.spheres, self.pairs, self.walls, self.n_pairs, self.has_floor, self.contact)

    def neighbour_lists(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        w = self.walls
        return self.pairs.i.copy(), self.pairs.j.copy(), w.cand_s.copy(), w.cand_p.copy()


def _check(ok: bool, name: str, value, rule: str) -> None:
    """Refuse a bad Scene argument with a message naming it and its allowed range."""
    if not ok:
        raise ValueError(f"{name} = {value!r}: {rule}")
