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
from typing import Callable, Iterator, Sequence

import numpy as np

from ..contact.parameters import ContactLaw
from ..errors import NumericalInstability
from . import energy as EN
from . import loop as L
from .forces import MU
from .neighbors import default_skin
from .passes import ES_SIZE, SLOT_SIZE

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

    Parameters: dt [s]; gravity [m/s^2] (3); contact: the law's coefficients; skin [m] of the
    Verlet lists (default 0.2 R of the first spheres added); cundall: YADE's global damping lambda
    (0 = off); vmax [m/s]: a sphere faster than this stops the run as unstable; trace_every: record
    (t, kinetic energy, active count) every so many steps (0 = off; up to TRACE_CAPACITY rows, read
    with ``trace_rows()``); threads: Numba threads for the
    step (> 1 selects the threaded passes of ``engine.passes``, which give the same bits;
    ``split_kernels`` forces the choice); energy_balance: keep the energy balance
    (``engine.energy``, ``energy_terms()``; costs time, leaves the trajectory as it is).
    """

    def __init__(self, dt: float, gravity: Sequence[float], contact: ContactLaw, skin: float | None = None,
                 cundall: float = 0.0, vmax: float = 100.0, trace_every: int = 0, threads: int = 1,
                 split_kernels: bool | None = None, energy_balance: bool = False):
        self.contact = contact
        self.counters = np.zeros(L.N_COUNTERS, dtype=np.int64)
        self.threads = int(threads)
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        # the threaded passes (engine.passes) for threads > 1; on request also with one thread
        self.counters[L.C_SPLIT] = int(self.threads > 1 if split_kernels is None else split_kernels)
        self.counters[L.C_REBUILD] = 1
        self.counters[L.C_ENERGY] = int(bool(energy_balance))
        self.energy = EN.new_accumulators()
        self.fparams = np.zeros(L.N_FPARAMS)
        self.fparams[L.F_DT] = dt
        self.fparams[L.F_CUNDALL] = cundall
        self.fparams[L.F_VMAX] = vmax
        self._skin = skin
        self.coef = np.array([[c.kn, c.kt, c.cn, c.ct, c.mu] for c in (contact.sphere, contact.wall)], dtype=np.float64)
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3).copy()
        self.motion = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        self.kill_box = np.zeros(5)
        self.floor_z = np.zeros(1)
        self._alloc_spheres(0)
        self.box_lo = np.zeros((0, 3))
        self.box_hi = np.zeros((0, 3))
        self.box_moves = np.zeros(0, dtype=np.int8)
        self.box_disp = np.zeros((0, 3))
        self._alloc_plate_state()
        self._alloc_pairs(0)
        self.trace = np.full((0, L.N_TRACE), np.nan)
        if trace_every > 0:
            self.enable_trace(trace_every, self.TRACE_CAPACITY)

    # ------------------------------------------------------------------ allocation
    def _alloc_spheres(self, n: int) -> None:
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.omega = np.zeros((n, 3))
        self.radius = np.zeros(n)
        self.mass = np.zeros(n)
        self.inertia = np.zeros(n)
        self.active = np.zeros(n, dtype=np.int8)
        self.imposed = np.zeros(n, dtype=np.int8)
        self.remove_above = np.full(n, np.inf)
        self.removed_step = np.full(n, -1, dtype=np.int64)
        self.removed_reason = np.zeros(n, dtype=np.int8)
        self.force = np.zeros((n, 3))
        self.torque = np.zeros((n, 3))
        self.pos_at_build = np.zeros((n, 3))
        self.floor_shear = np.zeros((n, 3))
        self.floor_fn = np.zeros(n)
        self.floor_ft = np.zeros((n, 3))

    def _alloc_plate_state(self) -> None:
        n, p = self.pos.shape[0], self.box_lo.shape[0]
        self.plate_shear = np.zeros((n, p, 3))
        self.plate_normal = np.zeros((n, p, 3))
        self.plate_fn = np.zeros((n, p))
        self.plate_ft = np.zeros((n, p, 3))
        self.cand_s = np.zeros(max(n * p, 1), dtype=np.int64)
        self.cand_p = np.zeros(max(n * p, 1), dtype=np.int64)
        self.counters[L.C_NCAND] = 0
        self.counters[L.C_REBUILD] = 1

    def _alloc_pairs(self, capacity: int) -> None:
        capacity = max(capacity, 16)
        self.pair_i = np.zeros(capacity, dtype=np.int64)
        self.pair_j = np.zeros(capacity, dtype=np.int64)
        self.pair_shear = np.zeros((capacity, 3))
        self.pair_normal = np.zeros((capacity, 3))
        self.pair_fn = np.zeros(capacity)
        self.pair_ft = np.zeros((capacity, 3))
        self.tmp_i = np.zeros(capacity, dtype=np.int64)
        self.tmp_j = np.zeros(capacity, dtype=np.int64)
        self.tmp_shear = np.zeros((capacity, 3))
        self.tmp_normal = np.zeros((capacity, 3))
        self._alloc_scratch()

    # rebuilt by the loop from the lists whenever it needs them: not part of the state
    SCRATCH = ("adj_start", "cand_start", "slot", "contrib", "e_pair", "e_sphere", "e_wall", "vbar")

    def _alloc_scratch(self) -> None:
        """The passes' index and slot arrays (engine.passes) and the energy balance's per-pair and
        per-sphere terms (engine.energy), sized for the spheres and pair capacity."""
        n, capacity = self.pos.shape[0], self.pair_i.shape[0]
        self.adj_start = np.zeros(n + 1, dtype=np.int64)
        self.cand_start = np.zeros(n + 1, dtype=np.int64)
        self.slot = np.zeros((capacity, 2), dtype=np.int64)
        self.contrib = np.zeros((2 * capacity, SLOT_SIZE))
        self.e_pair = np.zeros((capacity, EN.EP_SIZE))
        self.e_sphere = np.zeros((n, ES_SIZE))
        self.e_wall = np.zeros((n, self.box_lo.shape[0]))
        self.vbar = np.zeros((n, 6))

    def _grow_pairs(self, needed: int) -> None:
        old = (self.pair_i, self.pair_j, self.pair_shear, self.pair_normal, self.pair_fn, self.pair_ft)
        n_pairs = int(self.counters[L.C_NPAIRS])
        self._alloc_pairs(int(needed * 1.5) + 16)
        for new, o in zip((self.pair_i, self.pair_j, self.pair_shear, self.pair_normal, self.pair_fn, self.pair_ft), old):
            new[:n_pairs] = o[:n_pairs]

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
        n0 = self.pos.shape[0]
        old = {name: getattr(self, name) for name in _SPHERE_ARRAYS}
        self._alloc_spheres(n0 + k)
        for name, arr in old.items():
            getattr(self, name)[:n0] = arr
        self.pos[n0:] = positions
        if velocities is not None:
            self.vel[n0:] = np.asarray(velocities, dtype=np.float64).reshape(k, 3)
        if spins is not None:
            self.omega[n0:] = np.asarray(spins, dtype=np.float64).reshape(k, 3)
        self.radius[n0:] = radius
        self.mass[n0:] = mass
        self.inertia[n0:] = inertia
        self.active[n0:] = 1
        old_plate = (self.plate_shear, self.plate_normal, self.plate_fn, self.plate_ft)
        self._alloc_plate_state()
        for new, o in zip((self.plate_shear, self.plate_normal, self.plate_fn, self.plate_ft), old_plate):
            new[:n0] = o
        self._alloc_pairs_for(n0 + k)
        self._alloc_scratch()
        if self._skin is None:
            self._skin = default_skin(float(radius[0]))
        self.fparams[L.F_SKIN] = self._skin
        self.counters[L.C_REBUILD] = 1
        return np.arange(n0, n0 + k)

    def _alloc_pairs_for(self, n: int) -> None:
        if self.pair_i.shape[0] < 8 * n:
            self._grow_pairs(8 * n)

    def add_floor(self, z: float = 0.0, moves_with_container: bool = True) -> None:
        """An infinite floor plane at height z [m] with normal +z."""
        with self._energy_from_outside("initial"):
            self.counters[L.C_HAS_FLOOR] = 1
            self.floor_z[0] = z
            self.motion[6] = 1.0 if moves_with_container else 0.0

    def add_plate(self, lo: Sequence[float], hi: Sequence[float], moves_with_container: bool = True) -> int:
        """An axis-aligned box plate from corner lo to corner hi [m]; returns its index."""
        lo_a = np.asarray(lo, dtype=np.float64).reshape(1, 3)
        hi_a = np.asarray(hi, dtype=np.float64).reshape(1, 3)
        if np.any(hi_a <= lo_a):
            raise ValueError("plate corners must satisfy lo < hi on every axis")
        with self._energy_from_outside("initial"):
            self._add_plate(lo_a, hi_a, moves_with_container)
        return self.box_lo.shape[0] - 1

    def _add_plate(self, lo_a: np.ndarray, hi_a: np.ndarray, moves_with_container: bool) -> None:
        old_plate = (self.plate_shear, self.plate_normal, self.plate_fn, self.plate_ft)
        self.box_lo = np.vstack([self.box_lo, lo_a])
        self.box_hi = np.vstack([self.box_hi, hi_a])
        self.box_moves = np.append(self.box_moves, np.int8(1 if moves_with_container else 0))
        self.box_disp = np.zeros((self.box_lo.shape[0], 3))
        p_old = old_plate[1].shape[1]
        self._alloc_plate_state()
        for new, o in zip((self.plate_shear, self.plate_normal, self.plate_fn, self.plate_ft), old_plate):
            new[:, :p_old] = o
        self._alloc_scratch()

    def set_container_motion(self, amplitude: Sequence[float], period: float = 0.0, start: float = 0.0,
                             end: float = np.inf) -> None:
        """Velocity of the floor and moving plates: amplitude sin(2 pi (t - start)/period) [m/s] for
        start <= t < end (period 0: constant amplitude)."""
        self.motion[:3] = np.asarray(amplitude, dtype=np.float64).reshape(3)
        self.motion[3] = period
        self.motion[4] = start
        self.motion[5] = end

    def set_removal_box(self, xmin: float, xmax: float, ymin: float, ymax: float) -> None:
        """Spheres whose centre leaves this rectangle [m] are removed and counted as migrated."""
        self.kill_box[:] = (xmin, xmax, ymin, ymax, 1.0)

    def impose_velocity(self, ids, velocity: Sequence[float], remove_above: float | None = None) -> None:
        """Block all degrees of freedom of ``ids`` and move them at ``velocity`` [m/s] (spin set to 0);
        remove them once their centre is above ``remove_above`` [m]."""
        ids = np.atleast_1d(ids)
        with self._energy_from_outside("extraction"):  # the jump of their kinetic energy is the constraint's work
            self.imposed[ids] = 1
            self.vel[ids] = np.asarray(velocity, dtype=np.float64)
            self.omega[ids] = 0.0
        if remove_above is not None:
            self.remove_above[ids] = remove_above

    def remove(self, ids) -> None:
        """Remove spheres now (their contacts are erased at the next step)."""
        ids = np.atleast_1d(ids)
        ids = ids[self.active[ids] == 1]
        with self._energy_from_outside("removed"):
            self.active[ids] = 0
        self.removed_step[ids] = self.step
        self.removed_reason[ids] = L.REMOVED_BY_USER
        self.counters[L.C_REBUILD] = 1  # the lists must never hold removed spheres

    def rebuild_neighbours(self) -> None:
        """Ask for a neighbour-list rebuild before the next step (history is carried over)."""
        self.counters[L.C_REBUILD] = 1

    def refresh_neighbours(self) -> None:
        """Rebuild the neighbour lists now if they are out of date (used before measurements),
        keeping the last step's pair forces (a rebuild starts its pairs' fn and ft at zero, which the
        next step would overwrite; a measurement in between, e.g. right after a removal, must still
        see them). The trajectory does not depend on them."""
        if self.counters[L.C_REBUILD] == 0:
            return
        n_old = int(self.counters[L.C_NPAIRS])
        n = max(self.n_spheres, 1)
        old_keys = self.pair_i[:n_old].astype(np.int64) * n + self.pair_j[:n_old]
        order = np.argsort(old_keys)
        old_keys, old_fn, old_ft = old_keys[order], self.pair_fn[:n_old][order], self.pair_ft[:n_old][order]
        self._rebuild_lists()
        if n_old == 0:
            return
        n_new = int(self.counters[L.C_NPAIRS])
        keys = self.pair_i[:n_new].astype(np.int64) * n + self.pair_j[:n_new]
        at = np.minimum(np.searchsorted(old_keys, keys), n_old - 1)
        found = np.flatnonzero(old_keys[at] == keys)
        self.pair_fn[found] = old_fn[at[found]]
        self.pair_ft[found] = old_ft[at[found]]

    def _rebuild_lists(self) -> None:
        """Rebuild the pair and plate lists (growing the pair arrays as needed)."""
        while self.counters[L.C_REBUILD] != 0:
            ok, needed = L.rebuild(self.pos, self.radius, self.active, self.pos_at_build, self.fparams[L.F_SKIN],
                                   self.pair_i, self.pair_j, self.pair_shear, self.pair_normal, self.pair_fn,
                                   self.pair_ft, self.tmp_i, self.tmp_j, self.tmp_shear, self.tmp_normal,
                                   self.box_lo, self.box_hi, self.cand_s, self.cand_p, self.counters)
            if ok:
                self.box_disp[:] = 0.0
            else:
                self._grow_pairs(int(needed))

    # ------------------------------------------------------------------ running
    @property
    def dt(self) -> float:
        """The time step [s]."""
        return float(self.fparams[L.F_DT])

    @dt.setter
    def dt(self, value: float) -> None:
        """Change the time step [s] between runs (no stability check: the loop's vmax stops a blow-up)."""
        value = float(value)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"dt must be a finite time step > 0 s, got {value!r}")
        self.fparams[L.F_DT] = value

    @property
    def neighbour_rebuilds(self) -> int:
        """How many times the neighbour lists were rebuilt so far."""
        return int(self.counters[L.C_NREBUILDS])

    @property
    def step(self) -> int:
        return int(self.counters[L.C_STEP])

    @property
    def time(self) -> float:
        return self.step * self.dt

    TRACE_CAPACITY = 20_000  # rows of the trace that Scene(trace_every=...) keeps (then it stops; see enable_trace)

    def trace_rows(self) -> np.ndarray:
        """The trace rows recorded so far (``loop.TRACE_COLUMNS``), a copy."""
        return self.trace[:int(self.counters[L.C_TRACE_N])].copy()

    def take_trace(self) -> np.ndarray:
        """The trace rows recorded since the last call (a copy), and empty the buffer: (t, E_kinetic,
        N_active), then the energy balance's terms when the scene keeps it (``loop.TRACE_COLUMNS``)."""
        m = int(self.counters[L.C_TRACE_N])
        rows = self.trace[:m, :(L.N_TRACE if self.tracks_energy else 3)].copy()
        self.counters[L.C_TRACE_N] = 0
        return rows

    def enable_trace(self, every: int, capacity: int) -> None:
        """Record (t, kinetic energy, active count, the energy balance's terms) every ``every``
        steps, up to ``capacity`` rows (``loop.TRACE_COLUMNS``; the energy terms NaN unless tracked)."""
        self.counters[L.C_TRACE_EVERY] = every
        self.counters[L.C_TRACE_N] = 0
        self.trace = np.full((capacity, L.N_TRACE), np.nan)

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
            done = self._run_compiled(todo)
            remaining -= done
            into_chunk += done
            status = int(self.counters[L.C_STATUS])
            if status == L.PAIRS_FULL:  # grow the lists and finish the same chunk: callbacks stay on the grid
                self._grow_pairs(int(self.counters[L.C_BAD]))
                continue
            into_chunk = 0
            if status == L.UNSTABLE:
                i = int(self.counters[L.C_BAD])
                raise NumericalInstability(
                    f"numerical instability at step {self.step} (t = {self.time:.6f} s): sphere {i} has "
                    f"velocity {self.vel[i].tolist()} m/s at {self.pos[i].tolist()} m; reduce dt or check the "
                    f"contact stiffness", sphere=i, step=self.step)
            if callback is not None and callback(self):
                break
        return total - remaining

    def _run_compiled(self, n_steps: int) -> int:
        if self.counters[L.C_ENERGY] and math.isnan(self.energy[EN.E_INITIAL]):
            self._start_energy()
        if self.counters[L.C_SPLIT]:
            import numba

            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        return L.run_steps(
            n_steps, self.counters, self.fparams, self.coef, self.gravity, self.motion, self.kill_box,
            self.pos, self.vel, self.omega, self.radius, self.mass, self.inertia, self.active, self.imposed,
            self.remove_above, self.removed_step, self.removed_reason, self.force, self.torque, self.pos_at_build,
            self.pair_i, self.pair_j, self.pair_shear, self.pair_normal, self.pair_fn, self.pair_ft,
            self.tmp_i, self.tmp_j, self.tmp_shear, self.tmp_normal,
            self.floor_z, self.floor_shear, self.floor_fn, self.floor_ft,
            self.box_lo, self.box_hi, self.box_moves, self.box_disp, self.plate_shear, self.plate_normal,
            self.plate_fn, self.plate_ft, self.cand_s, self.cand_p, self.trace, self.adj_start, self.slot,
            self.cand_start, self.contrib, self.energy, self.e_pair, self.e_sphere, self.e_wall, self.vbar)

    # ------------------------------------------------------------------ energy balance
    @property
    def tracks_energy(self) -> bool:
        """Whether the loop keeps the energy balance (``energy_balance`` of the constructor)."""
        return bool(self.counters[L.C_ENERGY])

    def _state_energy(self) -> tuple[float, float, float, float, float]:
        """(E_kin_trans, E_kin_rot, E_el_normal, E_el_tangential, E_grav) [J] now (engine.energy)."""
        return EN.state_energy(self.pos, self.vel, self.omega, self.radius, self.mass, self.inertia, self.active,
                               self.gravity, self.dt, self.coef, self.pair_i, self.pair_j, int(self.counters[L.C_NPAIRS]),
                               self.pair_shear, bool(self.counters[L.C_HAS_FLOOR]), float(self.floor_z[0]),
                               self.floor_shear, self.box_lo, self.box_hi, self.plate_shear)

    def _start_energy(self) -> None:
        """Start the balance here: zero works, the energy now as the initial energy."""
        self.refresh_neighbours()  # the rebuild the first step would do, so that E_el counts every contact
        k_t, k_r, e_n, e_t, e_g = self._state_energy()
        self.energy[:] = 0.0
        self.energy[EN.E_INITIAL] = k_t + k_r + e_n + e_t + e_g
        self.energy[EN.E_INITIAL_KE_EL] = k_t + k_r + e_n + e_t
        self.energy[EN.E_INITIAL_EL] = e_n + e_t

    @contextlib.contextmanager
    def _energy_from_outside(self, to: str) -> Iterator[None]:
        """Book the change of the scene's energy that the block makes (spheres or walls added, a
        velocity imposed, spheres removed from Python) to the balance term ``to``: "initial",
        "extraction" or "removed". Nothing to book before the balance has started."""
        if not (self.tracks_energy and not math.isnan(self.energy[EN.E_INITIAL])):
            yield
            return
        before = self._state_energy()
        yield
        after = self._state_energy()
        d_total = sum(after) - sum(before)
        d_el = (after[2] + after[3]) - (before[2] + before[3])
        if to == "initial":
            self.energy[EN.E_INITIAL] += d_total
            self.energy[EN.E_INITIAL_KE_EL] += d_total - (after[4] - before[4])
            self.energy[EN.E_INITIAL_EL] += d_el
        elif to == "extraction":
            self.energy[EN.W_EXTRACTION] += d_total
        elif to == "removed":
            self.energy[EN.E_REMOVED] -= d_total
            self.energy[EN.E_REMOVED_EL] -= d_el
        else:
            raise ValueError(f"unknown energy term {to!r}")

    def energy_terms(self) -> dict[str, float]:
        """The energy balance now (``engine.energy.COLUMNS``, J): state functions, cumulative works
        and losses since the first step, the integrator's error, the residual and its scale. All NaN
        for a scene that does not track energy (or has not run yet)."""
        out = np.full(EN.N_COLUMNS, np.nan)
        if self.tracks_energy and not math.isnan(self.energy[EN.E_INITIAL]):
            EN.energy_row(out, 0, self.energy, *self._state_energy())
        return dict(zip(EN.COLUMNS, out.tolist()))

    # ------------------------------------------------------------------ exact restarts
    def state(self) -> dict[str, np.ndarray]:
        """Copies of every array the loop reads or writes (springs, lists, counters, ...), less its
        scratch: with ``load_state`` on a scene built the same way, the run continues bit for bit."""
        out = {name: value.copy() for name, value in self._arrays().items() if name not in self.SCRATCH}
        out["_skin"] = np.array(np.nan if self._skin is None else self._skin)
        return out

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore ``state()``: refuses a state that lacks one of this scene's arrays or whose arrays
        have another dtype or shape (pair capacity aside); keys it does not know are ignored."""
        mine = set(self._arrays()) - set(self.SCRATCH)
        missing = mine - set(state)
        if missing:
            raise ValueError(f"scene state lacks {sorted(missing)}")
        for name in mine:
            old, new = getattr(self, name), np.asarray(state[name])
            if new.dtype != old.dtype or (new.ndim != old.ndim):
                raise ValueError(f"scene state array {name!r} has dtype {new.dtype}/{new.ndim}-d, expected {old.dtype}")
            capacity_sized = name == "trace" or name.startswith(("pair_", "tmp_"))
            if not capacity_sized and new.shape != old.shape:
                raise ValueError(f"scene state array {name!r} has shape {new.shape}, expected {old.shape}")
            setattr(self, name, new.copy())
        self._alloc_scratch()  # for the restored pair capacity
        skin = float(state["_skin"])
        self._skin = None if np.isnan(skin) else skin

    def _arrays(self) -> dict[str, np.ndarray]:
        return {name: value for name, value in vars(self).items() if isinstance(value, np.ndarray)}

    # ------------------------------------------------------------------ reading
    @property
    def n_spheres(self) -> int:
        """Spheres ever added (ids 0 .. n_spheres - 1)."""
        return int(self.pos.shape[0])

    @property
    def ids(self) -> np.ndarray:
        """Ids of the spheres still in the scene."""
        return np.flatnonzero(self.active)

    @property
    def positions(self) -> np.ndarray:
        """Centres [m] of the spheres in the scene, in id order (a copy)."""
        return self.pos[self.active == 1].copy()

    @property
    def velocities(self) -> np.ndarray:
        """Velocities [m/s] (half-step, leapfrog) of the spheres in the scene, in id order."""
        return self.vel[self.active == 1].copy()

    @property
    def spins(self) -> np.ndarray:
        """Angular velocities [rad/s] of the spheres in the scene, in id order."""
        return self.omega[self.active == 1].copy()

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy [J] of the spheres in the scene."""
        return float(L.kinetic_energy(self.vel, self.omega, self.mass, self.inertia, self.active))

    def contacts(self) -> Contacts:
        """All contacts with delta >= 0 at the current positions, with forces from the last step."""
        self.refresh_neighbours()
        rows: list[tuple] = []
        n_pairs = int(self.counters[L.C_NPAIRS])
        if n_pairs:
            i, j = self.pair_i[:n_pairs], self.pair_j[:n_pairs]
            d = self.pos[j] - self.pos[i]
            dist = np.linalg.norm(d, axis=1)
            delta = self.radius[i] + self.radius[j] - dist
            keep = (delta >= 0) & (self.active[i] == 1) & (self.active[j] == 1)
            k = np.flatnonzero(keep)
            rows.append((np.zeros(k.size, int), i[k], j[k], delta[k], d[k] / dist[k, None],
                         self.pair_fn[k], self.pair_ft[k], self._sliding(self.pair_fn[k], self.pair_shear[k], 0)))
        if self.counters[L.C_HAS_FLOOR]:
            delta = self.radius - (self.pos[:, 2] - self.floor_z[0])
            k = np.flatnonzero((delta >= 0) & (self.active == 1))
            nrm = np.tile([0.0, 0.0, 1.0], (k.size, 1))
            rows.append((np.ones(k.size, int), np.full(k.size, -1), k, delta[k], nrm, self.floor_fn[k], self.floor_ft[k],
                         self._sliding(self.floor_fn[k], self.floor_shear[k], 1)))
        for p in range(self.box_lo.shape[0]):
            closest = np.clip(self.pos, self.box_lo[p], self.box_hi[p])
            d = self.pos - closest
            dist = np.linalg.norm(d, axis=1)
            normal = d / np.where(dist > 0, dist, 1.0)[:, None]
            inside = np.flatnonzero(dist == 0)
            if inside.size:  # centre inside the box: out through the nearest face, as the kernel
                gaps = np.hstack([self.pos[inside] - self.box_lo[p], self.box_hi[p] - self.pos[inside]])
                face = gaps.argmin(axis=1)
                normal[inside] = 0.0
                normal[inside, face % 3] = np.where(face < 3, -1.0, 1.0)
                dist[inside] = -gaps.min(axis=1)
            delta = self.radius - dist
            k = np.flatnonzero((delta >= 0) & (self.active == 1))
            rows.append((np.full(k.size, 2), np.full(k.size, p), k, delta[k], normal[k],
                         self.plate_fn[k, p], self.plate_ft[k, p], self._sliding(self.plate_fn[k, p], self.plate_shear[k, p], 1)))
        if not rows:
            e = np.zeros(0)
            return Contacts(e.astype(int), e.astype(int), e.astype(int), e, np.zeros((0, 3)), e, np.zeros((0, 3)),
                            e.astype(bool))
        cols = list(zip(*rows))
        return Contacts(*(np.concatenate(c) for c in cols))

    def _sliding(self, fn: np.ndarray, spring: np.ndarray, law: int) -> np.ndarray:
        """Contacts.sliding for normal forces fn [N] and stored springs (n, 3) [N]; law 0 sphere, 1 wall."""
        cap = self.coef[law, MU] * fn  # mu N
        return (fn > 0) & (np.linalg.norm(spring, axis=1) >= (1.0 - SLIDING_RTOL) * cap)


_SPHERE_ARRAYS = ("pos", "vel", "omega", "radius", "mass", "inertia", "active", "imposed", "remove_above",
                  "removed_step", "removed_reason", "force", "torque", "pos_at_build", "floor_shear",
                  "floor_fn", "floor_ft")
