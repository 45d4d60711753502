"""The engine's state as a few named bundles: what the compiled loop reads and writes.

Each bundle is a ``typing.NamedTuple`` of NumPy arrays (and, for ``Params``, of scalars), which
Numba passes to kernels as one argument and whose fields kernels read by name. The arrays are
owned by ``engine.scene.Scene``, which builds the bundles (the functions below), replaces them
when the system grows, and is the only code outside ``engine/`` that touches them.

* ``Spheres``: one row per sphere id, SI.
* ``Pairs``: the Verlet list of sphere pairs and their contact state (capacity rows; the first
  ``Counts.n_pairs`` are in use, sorted by (i, j)).
* ``Walls``: the floor and the plates (axis-aligned boxes), with every sphere's contact state on
  each, and the (sphere, plate) candidate list.
* ``Params``: the constants of the step (time step, the contact coefficients, gravity, the
  container's motion, the removal box, what the loop computes). Immutable: ``Scene`` rebuilds it.
* ``Counts``: the loop's integer state (step, list sizes, rebuild flag, ...), each a one-element
  int64 array so that kernels can write it.
* ``Scratch``: index and slot arrays the loop rebuilds from the lists; never saved.
* ``Sleep``: which spheres sleep (not integrated; ``engine.sleep``), and the frozen forces on them.
* ``Trace``: the rows of the kinetic-energy (and energy-balance) trace.
* ``EnergyBook``: the energy balance's accumulators (``engine.energy``, saved) and its per-pair
  and per-sphere terms of a step (scratch).

The checkpoint schema is ``SAVED``: the fields of each bundle that a restart needs, written as
``"<bundle>.<field>"`` arrays by ``state_arrays`` and read back by ``Scene.load_state``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .columns import TRACE_COLUMNS

# Params.coef rows: the contact families (columns: contact.parameters.COEF_COLUMNS)
LAW_SPHERE, LAW_WALL = 0, 1
# the slots of a pair's share of force and torque in the threaded pair pass (engine.passes)
SLOT_SIZE = 7
# the most chunks the threaded pair pass splits the list into (one per thread; config.threads <= 256)
MAX_CHUNKS = 256
# per-sphere energy terms of a step (engine.energy's ES_* columns) and per-pair terms (EP_*)
ES_SIZE = 10
EP_SIZE = 6
N_TRACE = len(TRACE_COLUMNS)


class Spheres(NamedTuple):
    """Per-sphere arrays, row = sphere id (never reused; a removed sphere is only inactive)."""

    pos: np.ndarray             # (n, 3) centre [m]
    vel: np.ndarray             # (n, 3) velocity at the half step (leapfrog) [m/s]
    omega: np.ndarray           # (n, 3) angular velocity [rad/s]
    radius: np.ndarray          # (n,) [m]
    mass: np.ndarray            # (n,) [kg]
    inertia: np.ndarray         # (n,) moment of inertia [kg m^2]
    active: np.ndarray          # (n,) int8: 1 while in the scene
    imposed: np.ndarray         # (n,) int8: 1 if its velocity is imposed (an extraction)
    remove_above: np.ndarray    # (n,) removed once its centre is above this height [m] (inf: never)
    removed_step: np.ndarray    # (n,) int64: the step it left at (-1: still in)
    removed_reason: np.ndarray  # (n,) int8: engine.removal's KEPT, EXTRACTED, MIGRATED, REMOVED_BY_USER
    force: np.ndarray           # (n, 3) contact force of the last step [N]
    torque: np.ndarray          # (n, 3) contact torque of the last step [N m]
    pos_at_build: np.ndarray    # (n, 3) centre at the last neighbour-list build [m]


class Pairs(NamedTuple):
    """The sphere-sphere Verlet list: capacity rows, ``Counts.n_pairs`` in use, i < j, sorted."""

    i: np.ndarray       # (capacity,) int64 first sphere
    j: np.ndarray       # (capacity,) int64 second sphere
    shear: np.ndarray   # (capacity, 3) tangential spring force on j [N]
    normal: np.ndarray  # (capacity, 3) last step's contact normal from i to j (0: no contact yet)
    fn: np.ndarray      # (capacity,) last step's normal force magnitude [N]
    ft: np.ndarray      # (capacity, 3) last step's tangential force on j [N]


class Walls(NamedTuple):
    """The floor (the plane z = floor_z[0], normal +z) and the plates, with the spheres' contacts on them."""

    floor_z: np.ndarray       # (1,) height of the floor [m]
    floor_shear: np.ndarray   # (n, 3) tangential spring of each sphere on the floor [N]
    floor_fn: np.ndarray      # (n,) last step's normal force [N]
    floor_ft: np.ndarray      # (n, 3) last step's tangential force [N]
    box_lo: np.ndarray        # (p, 3) plate p's lower corner [m]
    box_hi: np.ndarray        # (p, 3) upper corner [m]
    box_moves: np.ndarray     # (p,) int8: 1 if the plate moves with the container
    box_disp: np.ndarray      # (p, 3) plate displacement since the last list build [m]
    plate_shear: np.ndarray   # (n, p, 3) tangential spring of sphere s on plate p [N]
    plate_normal: np.ndarray  # (n, p, 3) last step's normal (0: no contact yet)
    plate_fn: np.ndarray      # (n, p) last step's normal force [N]
    plate_ft: np.ndarray      # (n, p, 3) last step's tangential force [N]
    cand_s: np.ndarray        # (max(n p, 1),) int64 sphere of each (sphere, plate) candidate, sphere-major
    cand_p: np.ndarray        # (max(n p, 1),) int64 its plate


class Params(NamedTuple):
    """The step's constants (immutable; ``Scene`` builds a new one when one changes)."""

    dt: float                      # time step [s]
    skin: float                    # Verlet skin [m]
    cundall: float                 # YADE's global damping lambda [-]
    vmax: float                    # a sphere faster than this stops the loop as unstable [m/s]
    gravity: np.ndarray            # (3,) [m/s^2]
    coef: np.ndarray               # (2, 5) contact coefficients: rows LAW_SPHERE, LAW_WALL; columns COEF_COLUMNS
    has_floor: bool                # the floor exists
    floor_moves: bool              # the floor moves with the container
    shake_amplitude: np.ndarray    # (3,) container velocity amplitude [m/s]
    shake_period: float            # [s]; 0: constant velocity
    shake_start: float             # the container moves for shake_start <= t < shake_end [s]
    shake_end: float               # [s]
    kill_box: np.ndarray           # (4,) xmin, xmax, ymin, ymax [m]: spheres leaving it are removed
    kill_box_on: bool              # the removal box is in use
    threaded: bool                 # the threaded passes (engine.passes); the same bits as serial
    track_energy: bool             # keep the energy balance (engine.energy)
    trace_every: int               # record a trace row every so many steps (0: never)
    sleeping: bool                 # spheres at rest may sleep (engine.sleep)
    sleep_speed: float             # asleep after sleep_steps steps slower than this (and spin R) [m/s]
    sleep_steps: int               # [steps]
    sleep_imbalance: float         # ... with |F + m g| below this fraction of m |g| (|T| of m |g| R) [-]
    wake_imbalance: float          # a sleeping sphere wakes when its imbalance exceeds this fraction [-]


class Counts(NamedTuple):
    """The loop's integer state, each a (1,) int64 array."""

    step: np.ndarray        # steps done since the scene was built
    n_pairs: np.ndarray     # pairs in use in Pairs
    n_cand: np.ndarray      # (sphere, plate) candidates in use in Walls
    rebuild: np.ndarray     # 1: rebuild the lists before the next step
    n_rebuilds: np.ndarray  # list builds so far
    trace_n: np.ndarray     # trace rows recorded since the buffer was last emptied
    sphere_steps: np.ndarray  # sphere-steps integrated so far (active spheres, asleep ones not counted)
    n_asleep: np.ndarray    # spheres asleep now


class Scratch(NamedTuple):
    """Arrays the loop fills from the lists when it needs them (never saved)."""

    tmp_i: np.ndarray       # (capacity,) the new list of a rebuild, before its history is carried
    tmp_j: np.ndarray
    tmp_shear: np.ndarray   # (capacity, 3)
    tmp_normal: np.ndarray  # (capacity, 3)
    tmp_fn: np.ndarray      # (capacity,)
    tmp_ft: np.ndarray      # (capacity, 3)
    adj_start: np.ndarray   # (n + 1,) sphere s's pair slots are adj_start[s]:adj_start[s + 1] (threaded pass, sleep)
    slot: np.ndarray        # (capacity, 2) pair k's slots for its spheres i and j
    adj_pair: np.ndarray    # (2 capacity,) the pair of each slot
    contrib: np.ndarray     # (2 capacity, SLOT_SIZE) the pairs' shares of force and torque
    cand_start: np.ndarray  # (n + 1,) sphere s's plate candidates are cand_start[s]:cand_start[s + 1]
    chunk_start: np.ndarray  # (MAX_CHUNKS + 1,) the threaded pair pass's chunk c is pairs chunk_start[c]:chunk_start[c + 1]
    chunk_of: np.ndarray    # (n,) the chunk that holds all of sphere s's pairs (-1: pairs in several chunks, or none)
    owned_start: np.ndarray  # (MAX_CHUNKS + 1,) chunk c's spheres are owned[owned_start[c]:owned_start[c + 1]]
    owned: np.ndarray       # (n,) the spheres with chunk_of >= 0, by chunk


class Sleep(NamedTuple):
    """Sleeping spheres (``engine.sleep``): one row per sphere id. A sleeping sphere is not
    integrated (zero velocity and spin); its contacts with other sleeping spheres and with the walls
    are frozen: their stored forces are summed once into ``frozen_force``/``frozen_torque``, which
    the sphere pass adds to the forces of its awake contacts to test whether it must wake."""

    asleep: np.ndarray         # (n,) int8: 1 while asleep
    still_steps: np.ndarray    # (n,) int64: consecutive steps below the sleep thresholds
    wall_force: np.ndarray     # (n, 3) the walls' force on the sphere at its last integrated step [N]
    wall_torque: np.ndarray    # (n, 3) [N m]
    frozen_force: np.ndarray   # (n, 3) asleep: the force of its frozen contacts (walls, sleeping neighbours) [N]
    frozen_torque: np.ndarray  # (n, 3) [N m]
    change: np.ndarray         # (n,) int8 scratch: engine.sleep's FALL_ASLEEP or WAKE, set by the sphere pass
    mark: np.ndarray           # (n,) int8 scratch: frozen sums to recompute


class Trace(NamedTuple):
    """The trace buffer: (t, kinetic energy, active spheres, the energy terms), ``columns.TRACE_COLUMNS``."""

    rows: np.ndarray  # (capacity, N_TRACE); Counts.trace_n rows filled, NaN where not tracked


class EnergyBook(NamedTuple):
    """The energy balance: its accumulators (saved) and one step's terms (scratch)."""

    acc: np.ndarray       # (engine.energy.N_ENERGY,) cumulative works and losses [J] (engine.energy's E_*)
    e_pair: np.ndarray    # (capacity, EP_SIZE) per pair [J]
    e_sphere: np.ndarray  # (n, ES_SIZE) per sphere [J]
    e_wall: np.ndarray    # (n, p) each sphere's plate overlaps [m] (-1: no contact)
    vbar: np.ndarray      # (n, 6) v(n-1/2), w(n-1/2), then the mid-step vb, wb


# the checkpoint schema: per bundle, the fields a restart needs (Params.threaded is a choice of
# execution, not state: a resumed run may use other threads, with the same bits)
SAVED = {
    "spheres": Spheres._fields,
    "pairs": Pairs._fields,
    "walls": Walls._fields,
    "params": tuple(f for f in Params._fields if f != "threaded"),
    "counts": Counts._fields,
    "sleep": ("asleep", "still_steps", "wall_force", "wall_torque", "frozen_force", "frozen_torque"),
    "energy": ("acc",),
    "trace": ("rows",),
}
# the Pairs rows and the trace rows are sized by capacity: a restored state may have other lengths
CAPACITY_SIZED = {"pairs.i", "pairs.j", "pairs.shear", "pairs.normal", "pairs.fn", "pairs.ft", "trace.rows"}


def new_spheres(n: int) -> Spheres:
    """Zeroed arrays for n spheres (inactive, not imposed, never removed)."""
    return Spheres(pos=np.zeros((n, 3)), vel=np.zeros((n, 3)), omega=np.zeros((n, 3)), radius=np.zeros(n),
                   mass=np.zeros(n), inertia=np.zeros(n), active=np.zeros(n, dtype=np.int8),
                   imposed=np.zeros(n, dtype=np.int8), remove_above=np.full(n, np.inf),
                   removed_step=np.full(n, -1, dtype=np.int64), removed_reason=np.zeros(n, dtype=np.int8),
                   force=np.zeros((n, 3)), torque=np.zeros((n, 3)), pos_at_build=np.zeros((n, 3)))


def new_pairs(capacity: int) -> Pairs:
    return Pairs(i=np.zeros(capacity, dtype=np.int64), j=np.zeros(capacity, dtype=np.int64),
                 shear=np.zeros((capacity, 3)), normal=np.zeros((capacity, 3)), fn=np.zeros(capacity),
                 ft=np.zeros((capacity, 3)))


def new_walls(n: int, box_lo: np.ndarray, box_hi: np.ndarray, box_moves: np.ndarray, floor_z: float) -> Walls:
    """Walls for n spheres and the given plates, with no contact yet."""
    p = box_lo.shape[0]
    return Walls(floor_z=np.array([float(floor_z)]), floor_shear=np.zeros((n, 3)), floor_fn=np.zeros(n),
                 floor_ft=np.zeros((n, 3)), box_lo=box_lo, box_hi=box_hi, box_moves=box_moves,
                 box_disp=np.zeros((p, 3)), plate_shear=np.zeros((n, p, 3)), plate_normal=np.zeros((n, p, 3)),
                 plate_fn=np.zeros((n, p)), plate_ft=np.zeros((n, p, 3)),
                 cand_s=np.zeros(max(n * p, 1), dtype=np.int64), cand_p=np.zeros(max(n * p, 1), dtype=np.int64))


def new_counts() -> Counts:
    return Counts(*(np.zeros(1, dtype=np.int64) for _ in Counts._fields))


def new_scratch(n: int, capacity: int) -> Scratch:
    return Scratch(tmp_i=np.zeros(capacity, dtype=np.int64), tmp_j=np.zeros(capacity, dtype=np.int64),
                   tmp_shear=np.zeros((capacity, 3)), tmp_normal=np.zeros((capacity, 3)),
                   tmp_fn=np.zeros(capacity), tmp_ft=np.zeros((capacity, 3)),
                   adj_start=np.zeros(n + 1, dtype=np.int64), slot=np.zeros((capacity, 2), dtype=np.int64),
                   adj_pair=np.zeros(2 * capacity, dtype=np.int64),
                   contrib=np.zeros((2 * capacity, SLOT_SIZE)), cand_start=np.zeros(n + 1, dtype=np.int64),
                   chunk_start=np.zeros(MAX_CHUNKS + 1, dtype=np.int64), chunk_of=np.full(n, -1, dtype=np.int64),
                   owned_start=np.zeros(MAX_CHUNKS + 1, dtype=np.int64), owned=np.zeros(n, dtype=np.int64))


def new_sleep(n: int) -> Sleep:
    """n spheres, all awake."""
    return Sleep(asleep=np.zeros(n, dtype=np.int8), still_steps=np.zeros(n, dtype=np.int64),
                 wall_force=np.zeros((n, 3)), wall_torque=np.zeros((n, 3)), frozen_force=np.zeros((n, 3)),
                 frozen_torque=np.zeros((n, 3)), change=np.zeros(n, dtype=np.int8), mark=np.zeros(n, dtype=np.int8))


def new_energy_book(acc: np.ndarray, n: int, n_plates: int, capacity: int) -> EnergyBook:
    """The book around the accumulators ``acc``, with step terms sized for the scene."""
    return EnergyBook(acc=acc, e_pair=np.zeros((capacity, EP_SIZE)), e_sphere=np.zeros((n, ES_SIZE)),
                      e_wall=np.zeros((n, n_plates)), vbar=np.zeros((n, 6)))


def state_arrays(bundles: dict[str, tuple]) -> dict[str, np.ndarray]:
    """Copies of the ``SAVED`` fields of ``bundles`` ({"spheres": Spheres, ..., "trace": (rows,)}),
    keyed "<bundle>.<field>"; scalars as 0-d arrays."""
    out = {}
    for name, fields in SAVED.items():
        bundle = bundles[name]
        for field in fields:
            out[f"{name}.{field}"] = np.array(getattr(bundle, field))
    return out
