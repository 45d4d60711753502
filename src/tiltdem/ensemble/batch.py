"""Steps of many scenes at once on the device: pack their state, launch, unpack.

The ``engine.scene.Scene`` of each replica stays the state's owner and the truth between launches:
``advance_round`` packs the state of every scene it is given into arrays with the replica as first
index (``Batch``), launches the kernel (``kernel.advance_kernel``: one thread block per replica),
and copies the result back into each scene. Neighbour lists are rebuilt on the host, by the
scene's own code (``Scene.refresh_neighbours``), before the launch in which they are needed: the
kernel stops a replica after the step that made a rebuild necessary (a removal, a sphere moved
more than skin/2), as the CPU loop rebuilds before its next step. So a replica's trajectory is the
CPU step's, up to the rounding of the device's arithmetic (its own fused multiply-adds).

Packing the whole state at every launch costs host time and transfers (measured by
``benchmarks/bench_gpu.py``). An ensemble packs into host arrays it keeps from launch to launch
(``Buffers``, through its ``Launcher``), so a launch copies the state without allocating it anew
(still allocated per launch: the small per-replica arrays, the slots' scratch, which the host never
touches, and the device arrays); keeping the state on the device between launches is the next step
once a GPU has measured it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..engine import loop as L
from ..engine.passes import build_adjacency, build_candidate_start
from . import kernel as K

# the CPU loop's codes (engine.loop) for what ``advance`` returns
OK, UNSTABLE = L.OK, L.UNSTABLE


def device_eligible(scene, n_steps: int) -> bool:
    """Whether the next ``n_steps`` steps of ``scene`` can run on the device: no sleeping spheres, no
    energy balance, and the container does not move during them (the shake runs on the CPU)."""
    p = scene.params
    if p.sleeping or p.track_energy:
        return False
    if not np.any(p.shake_amplitude != 0.0):
        return True
    t0 = scene.step * p.dt
    t1 = (scene.step + n_steps) * p.dt
    return not (t0 < p.shake_end and t1 > p.shake_start)


@dataclass
class Batch:
    """The packed state of R scenes (arrays on the host, replica first), in the kernel's argument order."""

    fpar: np.ndarray
    ipar: np.ndarray
    coef: np.ndarray
    gravity: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    pos_at_build: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    remove_above: np.ndarray
    active: np.ndarray
    imposed: np.ndarray
    removed_step: np.ndarray
    removed_reason: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    pair_shear: np.ndarray
    pair_normal: np.ndarray
    pair_fn: np.ndarray
    pair_ft: np.ndarray
    slot: np.ndarray
    adj_start: np.ndarray
    contrib: np.ndarray
    floor_shear: np.ndarray
    floor_fn: np.ndarray
    floor_ft: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    plate_shear: np.ndarray
    plate_normal: np.ndarray
    plate_fn: np.ndarray
    plate_ft: np.ndarray
    cand_start: np.ndarray
    cand_p: np.ndarray
    trace_rows: np.ndarray
    out: np.ndarray

    def arrays(self) -> list[np.ndarray]:
        return [getattr(self, f) for f in self.__dataclass_fields__]


# what the kernel writes, copied back after a launch (the rest is only read)
WRITTEN = ("pos", "vel", "omega", "force", "torque", "active", "removed_step", "removed_reason", "pair_shear",
           "pair_normal", "pair_fn", "pair_ft", "floor_shear", "floor_fn", "floor_ft", "plate_shear", "plate_normal",
           "plate_fn", "plate_ft", "trace_rows", "out")


class Buffers:
    """Host arrays for packed batches, kept from one launch to the next: a pack writes into them
    instead of allocating its hundreds of megabytes (and paying their first-touch page faults) every
    launch. Each array handed out is a C-contiguous prefix of a kept flat buffer, which grows by a
    quarter when a launch needs more. What one launch packed is overwritten by the next pack."""

    def __init__(self):
        self._flat: dict[str, np.ndarray] = {}

    def array(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """An uninitialised array of ``shape`` and ``dtype`` for the field ``name``."""
        size = math.prod(shape)
        flat = self._flat.get(name)
        if flat is None or flat.dtype != np.dtype(dtype) or flat.size < size:
            flat = np.empty(size + size // 4, dtype=dtype)
            self._flat[name] = flat
        return flat[:size].reshape(shape)


def _stack(arrays: list[np.ndarray], out: np.ndarray) -> np.ndarray:
    """Arrays of one shape but their first axis stacked into ``out`` (replica first): each array's
    first ``out.shape[1]`` rows, the rest of its row block zero."""
    rows = out.shape[1]
    if all(a.shape == out.shape[1:] for a in arrays):
        return np.stack(arrays, out=out)  # the per-sphere arrays: one copy
    for r, a in enumerate(arrays):
        k = min(a.shape[0], rows)
        out[r, :k] = a[:k]
        out[r, k:] = 0
    return out


def pack(scenes: list, steps: list[int], buffers: Buffers | None = None) -> Batch:
    """The state of ``scenes`` (one size and plate count, lists up to date) for ``steps`` steps each,
    in ``buffers`` (fresh arrays without)."""
    n = scenes[0].n_spheres
    p = scenes[0].walls.box_lo.shape[0]
    for sc in scenes:
        if sc.n_spheres != n or sc.walls.box_lo.shape[0] != p:
            raise ValueError("an ensemble's scenes must have the same number of spheres and plates")
    R = len(scenes)
    n_pairs = [int(sc.counts.n_pairs[0]) for sc in scenes]
    n_cand = [int(sc.counts.n_cand[0]) for sc in scenes]
    P = max(1, max(n_pairs))
    C = max(1, max(n_cand))
    fpar = np.zeros((R, K.N_FPAR))
    ipar = np.zeros((R, K.N_IPAR), dtype=np.int64)
    for r, sc in enumerate(scenes):
        pr = sc.params
        fpar[r, K.F_DT] = pr.dt
        fpar[r, K.F_CUNDALL] = pr.cundall
        fpar[r, K.F_VMAX2] = pr.vmax * pr.vmax
        fpar[r, K.F_HALF_SKIN2] = (0.5 * pr.skin) ** 2
        fpar[r, K.F_XMIN:K.F_YMAX + 1] = pr.kill_box
        fpar[r, K.F_FLOOR_Z] = sc.walls.floor_z[0]
        ipar[r, K.I_STEPS] = steps[r]
        ipar[r, K.I_STEP0] = sc.step
        ipar[r, K.I_NPAIRS] = n_pairs[r]
        ipar[r, K.I_HAS_FLOOR] = int(pr.has_floor)
        ipar[r, K.I_KILL_BOX_ON] = int(pr.kill_box_on)
        ipar[r, K.I_TRACE_EVERY] = pr.trace_every
    every = [sc.params.trace_every for sc in scenes]
    trace_cap = max([s // e + 1 for s, e in zip(steps, every) if e > 0] or [1])
    sp = [sc.spheres for sc in scenes]
    pr_ = [sc.pairs for sc in scenes]
    w = [sc.walls for sc in scenes]
    sx = [sc.scratch for sc in scenes]

    buffers = buffers if buffers is not None else Buffers()

    def field(items, name, rows=None):
        arrays = [getattr(x, name) for x in items]
        shape = arrays[0].shape if rows is None else (rows,) + arrays[0].shape[1:]
        return _stack(arrays, buffers.array(name, (R,) + shape, arrays[0].dtype))

    return Batch(
        fpar=fpar, ipar=ipar, coef=np.stack([sc.params.coef for sc in scenes]),
        gravity=np.stack([sc.params.gravity for sc in scenes]),
        pos=field(sp, "pos"), vel=field(sp, "vel"), omega=field(sp, "omega"), force=field(sp, "force"),
        torque=field(sp, "torque"), pos_at_build=field(sp, "pos_at_build"), radius=field(sp, "radius"),
        mass=field(sp, "mass"), inertia=field(sp, "inertia"), remove_above=field(sp, "remove_above"),
        active=field(sp, "active"), imposed=field(sp, "imposed"), removed_step=field(sp, "removed_step"),
        removed_reason=field(sp, "removed_reason"),
        pair_i=field(pr_, "i", P), pair_j=field(pr_, "j", P), pair_shear=field(pr_, "shear", P),
        pair_normal=field(pr_, "normal", P), pair_fn=field(pr_, "fn", P), pair_ft=field(pr_, "ft", P),
        slot=field(sx, "slot", P), adj_start=field(sx, "adj_start"), contrib=np.empty((R, 2 * P, K.S_C + 3), np.float64),
        floor_shear=field(w, "floor_shear"), floor_fn=field(w, "floor_fn"), floor_ft=field(w, "floor_ft"),
        box_lo=field(w, "box_lo"), box_hi=field(w, "box_hi"), plate_shear=field(w, "plate_shear"),
        plate_normal=field(w, "plate_normal"), plate_fn=field(w, "plate_fn"), plate_ft=field(w, "plate_ft"),
        cand_start=field(sx, "cand_start"), cand_p=field(w, "cand_p", C),
        trace_rows=np.full((R, trace_cap, 3), np.nan), out=np.zeros((R, K.N_OUT), dtype=np.int64))


def unpack(batch: Batch, scenes: list) -> list[tuple[int, int, int]]:
    """Copy a launch's results back into ``scenes``; per scene (steps done, why, detail) as the CPU
    loop returns them (``engine.loop``: OK or UNSTABLE with the sphere)."""
    results = []
    for r, sc in enumerate(scenes):
        s, pr, w = sc.spheres, sc.pairs, sc.walls
        m = int(sc.counts.n_pairs[0])
        for name in ("pos", "vel", "omega", "force", "torque", "active", "removed_step", "removed_reason"):
            getattr(s, name)[:] = getattr(batch, name)[r]
        pr.shear[:m] = batch.pair_shear[r, :m]
        pr.normal[:m] = batch.pair_normal[r, :m]
        pr.fn[:m] = batch.pair_fn[r, :m]
        pr.ft[:m] = batch.pair_ft[r, :m]
        for name in ("floor_shear", "floor_fn", "floor_ft", "plate_shear", "plate_normal", "plate_fn", "plate_ft"):
            getattr(w, name)[:] = getattr(batch, name)[r]
        done, why, detail, n_trace, integrated = (int(v) for v in batch.out[r])
        sc.counts.step[0] += done
        sc.counts.sphere_steps[0] += integrated
        if n_trace:
            rows = sc.trace.rows
            m0 = int(sc.counts.trace_n[0])
            k = min(n_trace, rows.shape[0] - m0)
            if k > 0:
                rows[m0:m0 + k, :3] = batch.trace_rows[r, :k]
                sc.counts.trace_n[0] = m0 + k
        if why == K.STOP_UNSTABLE:
            results.append((done, UNSTABLE, detail))
        else:
            if detail:  # the lists must be rebuilt before the next step
                sc.counts.rebuild[0] = 1
            results.append((done, OK, 0))
    return results


def prepare(scene) -> None:
    """Up-to-date lists for ``scene`` (rebuilt on the host if a removal or a displacement asked for
    it) and the slot and candidate indices the kernel reads."""
    scene.refresh_neighbours()
    n = scene.n_spheres
    build_adjacency(n, scene.pairs.i, scene.pairs.j, scene.counts.n_pairs[0], scene.scratch.adj_start,
                    scene.scratch.slot, scene.scratch.adj_pair)
    build_candidate_start(n, scene.walls.cand_s, scene.counts.n_cand[0], scene.scratch.cand_start)


def launch(batch: Batch, threads_per_block: int) -> None:
    """Run the kernel on ``batch`` (in place: the written arrays come back into it)."""
    from numba import cuda

    kern = K.advance_kernel()
    names = list(batch.__dataclass_fields__)
    # the slots are scratch the kernel writes before it reads them: allocated there, never copied
    dev = [cuda.device_array(a.shape, a.dtype) if name == "contrib" else cuda.to_device(a)
           for name, a in zip(names, batch.arrays())]
    kern[len(batch.ipar), threads_per_block](*dev)
    for name, d in zip(names, dev):
        if name in WRITTEN:
            d.copy_to_host(getattr(batch, name))  # into the packed array (a kept buffer)


def advance_round(scenes: list, steps: list[int], threads_per_block: int = 128,
                  buffers: Buffers | None = None) -> list[tuple[int, int, int]]:
    """One launch: every scene up to ``steps`` steps (fewer where its lists must be rebuilt, or it
    became unstable), packed into ``buffers`` (fresh arrays without). Returns per scene (done, why, detail)."""
    for sc in scenes:
        prepare(sc)
    batch = pack(scenes, steps, buffers)
    launch(batch, threads_per_block)
    return unpack(batch, scenes)


class Launcher:
    """``advance_round`` with the host buffers kept from launch to launch (one per ensemble: its
    launches are one at a time, and each unpacks before the next packs)."""

    def __init__(self):
        self.buffers = Buffers()

    def __call__(self, scenes: list, steps: list[int], threads_per_block: int = 128) -> list[tuple[int, int, int]]:
        return advance_round(scenes, steps, threads_per_block, self.buffers)


def advance(scenes: list, steps: list[int], threads_per_block: int = 128) -> list[tuple[int, int, int]]:
    """Every scene by exactly its ``steps`` (or until it is unstable), in as many launches as its
    list rebuilds need. Returns per scene (done, why, detail), as ``engine.loop.run_steps``."""
    left = list(steps)
    result = [(0, OK, 0)] * len(scenes)
    live = [r for r in range(len(scenes)) if left[r] > 0]
    while live:
        out = advance_round([scenes[r] for r in live], [left[r] for r in live], threads_per_block)
        nxt = []
        for r, (done, why, detail) in zip(live, out):
            left[r] -= done
            result[r] = (result[r][0] + done, why, detail)
            if why == OK and left[r] > 0:
                nxt.append(r)
        live = nxt
    return result
