"""Probe (issue 13): can LLVM vectorise the sphere-sphere law if its inputs and outputs live in blocks
on the stack? Not the engine's code: two blocked pair passes, checked against ``forces.pair_forces``
bit for bit on the settled monolayer, then timed against it in alternating rounds.

    python benchmarks/probe_blocked_pairs.py [--scale 3] [--rounds 5] [--phases]   # TILTDEM_PROBE_BLOCK=32: pairs per block

* ``fused``: one loop per block of pairs reads the spheres and the pair state and computes the law;
  its results go to a stack block (``alloca_block``), then a scalar loop stores the pair state and
  adds the forces in list order. Stores to a stack block cannot alias the engine's arrays, so LLVM
  vectorises this loop, with AVX-512 gathers for the indirect reads.
* ``staged``: the same, but a scalar loop first copies the law's 23 inputs of the block into a
  second stack block (the ``break`` on a negative sphere index, which never happens, keeps LLVM
  from vectorising that copy with gathers); the law then runs vectorised over contiguous rows.
  ``--phases`` times the copy alone, the copy and the law, and the whole pass.

The law is ``forces.sphere_pair_law`` written without branches (the Coulomb cap and the clamp as
selects), so the non-touching pairs of a block compute a value that the store loop ignores.
Results: docs/performance.md ("The step, pass by pass").
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # before Numba is imported: one thread, as the engine's serial step

import numpy as np  # noqa: E402
from numba import carray, njit  # noqa: E402
from numba.core import cgutils, types  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

from tiltdem.contact.law import rotate_shear  # noqa: E402
from tiltdem.engine import forces  # noqa: E402

BLOCK = int(os.environ.get("TILTDEM_PROBE_BLOCK", "32"))  # pairs per block (read at import: a compile-time size)
N_OUT, N_IN = 15, 23  # rows of the result and input blocks
O_NX, O_NY, O_NZ, O_A1, O_A2, O_FN, O_SX, O_SY, O_SZ, O_TX, O_TY, O_TZ, O_DELTA, O_SLIP, O_TOUCH = range(N_OUT)
PROBE = dict(cache=False, error_model="numpy", fastmath={"contract"})  # the engine's options, uncached


def _stack_doubles(count):
    @intrinsic
    def alloca(typingctx):
        def codegen(context, builder, signature, args):
            return cgutils.alloca_once(builder, context.get_value_type(types.float64), size=count)
        return types.CPointer(types.float64)(), codegen
    return alloca


alloca_out = _stack_doubles(N_OUT * BLOCK)
alloca_in = _stack_doubles(N_IN * BLOCK)


@njit(inline="always", **PROBE)
def law_selects(dx, dy, dz, r2, ri, rj, vix, viy, viz, vjx, vjy, vjz, wix, wiy, wiz, wjx, wjy, wjz,
                nox, noy, noz, fsx, fsy, fsz, kn, kt, cn, ct, mu, dt):
    """``forces.sphere_pair_law`` with ``viscoelastic_force_slip`` written out with selects for its
    branches (the spring's rotation is the engine's ``rotate_shear``); the same operations in the
    same order, so the same bits. (Numba's inliner refuses a function of more than 30 arguments,
    hence 1/kt computed here.)"""
    inv_kt = 1.0 / kt if kt > 0.0 else 0.0
    dist = math.sqrt(r2)
    inv = 1.0 / dist
    nx = dx * inv
    ny = dy * inv
    nz = dz * inv
    delta = ri + rj - dist
    a1 = ri - 0.5 * delta
    a2 = -(rj - 0.5 * delta)
    vx = (vix + a1 * (wiy * nz - wiz * ny)) - (vjx + a2 * (wjy * nz - wjz * ny))
    vy = (viy + a1 * (wiz * nx - wix * nz)) - (vjy + a2 * (wjz * nx - wjx * nz))
    vz = (viz + a1 * (wix * ny - wiy * nx)) - (vjz + a2 * (wjx * ny - wjy * nx))
    wsum_n = nox * (wix + wjx) + noy * (wiy + wjy) + noz * (wiz + wjz)
    gx, gy, gz = rotate_shear(fsx, fsy, fsz, nox, noy, noz, nx, ny, nz, wsum_n, dt)
    vn = nx * vx + ny * vy + nz * vz
    vsx = vx - vn * nx
    vsy = vy - vn * ny
    vsz = vz - vn * nz
    gx += kt * dt * vsx
    gy += kt * dt * vsy
    gz += kt * dt * vsz
    fn = kn * delta + cn * vn
    fn = fn if fn > 0.0 else 0.0
    cap = mu * fn
    fs2 = gx * gx + gy * gy + gz * gz
    capped = fs2 > cap * cap
    norm = math.sqrt(fs2)
    scale = cap / norm if capped else 1.0
    visc = 0.0 if capped else ct
    gx *= scale
    gy *= scale
    gz *= scale
    slip = cap * (norm - cap) * inv_kt if capped else 0.0
    return nx, ny, nz, a1, a2, fn, gx, gy, gz, gx + visc * vsx, gy + visc * vsy, gz + visc * vsz, delta, slip


@njit(inline="always", **PROBE)
def put_result(out, t, r2, rsum, nx, ny, nz, a1, a2, fn, sx, sy, sz, tx, ty, tz, delta, slip):
    out[O_NX, t] = nx
    out[O_NY, t] = ny
    out[O_NZ, t] = nz
    out[O_A1, t] = a1
    out[O_A2, t] = a2
    out[O_FN, t] = fn
    out[O_SX, t] = sx
    out[O_SY, t] = sy
    out[O_SZ, t] = sz
    out[O_TX, t] = tx
    out[O_TY, t] = ty
    out[O_TZ, t] = tz
    out[O_DELTA, t] = delta
    out[O_SLIP, t] = slip
    out[O_TOUCH, t] = 1.0 if r2 <= rsum * rsum else 0.0


@njit(inline="always", **PROBE)
def store_block(out, k0, m, pairs, force, torque):
    """The block's pairs in list order: the engine's ``forces.store_pair`` (state stored, forces
    added) or ``forces.erase_pair``."""
    for t in range(m):
        k = k0 + t
        if out[O_TOUCH, t] != 0.0:
            forces.store_pair(k, pairs.i[k], pairs.j[k], pairs, force, torque, out[O_NX, t], out[O_NY, t],
                              out[O_NZ, t], out[O_A1, t], out[O_A2, t], out[O_FN, t], out[O_SX, t], out[O_SY, t],
                              out[O_SZ, t], out[O_TX, t], out[O_TY, t], out[O_TZ, t])
        else:
            forces.erase_pair(k, pairs.shear, pairs.normal, pairs.fn, pairs.ft)


@njit(**PROBE)
def pair_forces_fused(spheres, pairs, n_pairs, c, dt, phases):
    pos, vel, omega, radius, force, torque = (spheres.pos, spheres.vel, spheres.omega, spheres.radius, spheres.force,
                                              spheres.torque)
    pair_i, pair_j, pair_shear, pair_normal = pairs.i, pairs.j, pairs.shear, pairs.normal
    kn, kt, cn, ct, mu = c[0], c[1], c[2], c[3], c[4]
    out = carray(alloca_out(), (N_OUT, BLOCK))
    for k0 in range(0, n_pairs, BLOCK):
        m = min(BLOCK, n_pairs - k0)
        for t in range(m):  # vectorised by LLVM, with gathers
            k = k0 + t
            i = pair_i[k]
            j = pair_j[k]
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            dz = pos[j, 2] - pos[i, 2]
            r2 = dx * dx + dy * dy + dz * dz
            nx, ny, nz, a1, a2, fn, sx, sy, sz, tx, ty, tz, delta, slip = law_selects(
                dx, dy, dz, r2, radius[i], radius[j], vel[i, 0], vel[i, 1], vel[i, 2], vel[j, 0], vel[j, 1], vel[j, 2],
                omega[i, 0], omega[i, 1], omega[i, 2], omega[j, 0], omega[j, 1], omega[j, 2],
                pair_normal[k, 0], pair_normal[k, 1], pair_normal[k, 2], pair_shear[k, 0], pair_shear[k, 1],
                pair_shear[k, 2], kn, kt, cn, ct, mu, dt)
            put_result(out, t, r2, radius[i] + radius[j], nx, ny, nz, a1, a2, fn, sx, sy, sz, tx, ty, tz, delta, slip)
        if phases < 3:
            force[0, 0] += out[O_FN, 0]  # keeps the loop alive
            continue
        store_block(out, k0, m, pairs, force, torque)


@njit(**PROBE)
def pair_forces_staged(spheres, pairs, n_pairs, c, dt, phases):
    pos, vel, omega, radius, force, torque = (spheres.pos, spheres.vel, spheres.omega, spheres.radius, spheres.force,
                                              spheres.torque)
    pair_i, pair_j, pair_shear, pair_normal = pairs.i, pairs.j, pairs.shear, pairs.normal
    kn, kt, cn, ct, mu = c[0], c[1], c[2], c[3], c[4]
    out = carray(alloca_out(), (N_OUT, BLOCK))
    inp = carray(alloca_in(), (N_IN, BLOCK))
    for k0 in range(0, n_pairs, BLOCK):
        m = min(BLOCK, n_pairs - k0)
        for t in range(m):  # scalar copy of the inputs
            k = k0 + t
            i = pair_i[k]
            j = pair_j[k]
            if i < 0:
                break
            inp[0, t] = pos[j, 0] - pos[i, 0]
            inp[1, t] = pos[j, 1] - pos[i, 1]
            inp[2, t] = pos[j, 2] - pos[i, 2]
            inp[3, t] = radius[i]
            inp[4, t] = radius[j]
            for q in range(3):
                inp[5 + q, t] = vel[i, q]
                inp[8 + q, t] = vel[j, q]
                inp[11 + q, t] = omega[i, q]
                inp[14 + q, t] = omega[j, q]
                inp[17 + q, t] = pair_normal[k, q]
                inp[20 + q, t] = pair_shear[k, q]
        if phases < 2:
            force[0, 0] += inp[3, 0]
            continue
        for t in range(m):  # the law, vectorised over contiguous rows
            dx, dy, dz = inp[0, t], inp[1, t], inp[2, t]
            r2 = dx * dx + dy * dy + dz * dz
            ri, rj = inp[3, t], inp[4, t]
            nx, ny, nz, a1, a2, fn, sx, sy, sz, tx, ty, tz, delta, slip = law_selects(
                dx, dy, dz, r2, ri, rj, inp[5, t], inp[6, t], inp[7, t], inp[8, t], inp[9, t], inp[10, t],
                inp[11, t], inp[12, t], inp[13, t], inp[14, t], inp[15, t], inp[16, t],
                inp[17, t], inp[18, t], inp[19, t], inp[20, t], inp[21, t], inp[22, t], kn, kt, cn, ct, mu, dt)
            put_result(out, t, r2, ri + rj, nx, ny, nz, a1, a2, fn, sx, sy, sz, tx, ty, tz, delta, slip)
        if phases < 3:
            force[0, 0] += out[O_FN, 0]
            continue
        store_block(out, k0, m, pairs, force, torque)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=int, default=3)
    p.add_argument("--steps", type=int, default=2000, help="pair passes per timing")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--phases", action="store_true", help="also time the staged pass's phases")
    a = p.parse_args()
    from tiltdem import numerics
    from tiltdem.config import RunConfig
    from tiltdem.protocol.setup import build_scene

    numerics.prepare_kernels()
    scene, _ = build_scene(RunConfig.build(scale=a.scale))
    scene.run(steps=5000)
    n, n_pairs = scene.n_spheres, int(scene.counts.n_pairs[0])
    sp, pr, prm = scene.spheres, scene.pairs, scene.params
    saved = {name: [np.copy(x) for x in getattr(scene, name)] for name in ("spheres", "pairs")}

    def restore():
        for name, arrays in saved.items():
            for live, copy in zip(getattr(scene, name), arrays):
                live[...] = copy

    @njit
    def engine(k, spheres, pairs, n_pairs, coef, dt, phases):
        for _ in range(k):
            spheres.force[:] = 0.0
            spheres.torque[:] = 0.0
            forces.pair_forces(spheres, pairs, n_pairs, coef, dt)

    def passes(kernel):
        @njit
        def run(k, spheres, pairs, n_pairs, coef, dt, phases):
            for _ in range(k):
                spheres.force[:] = 0.0
                spheres.torque[:] = 0.0
                kernel(spheres, pairs, n_pairs, coef[0], dt, phases)
        return run

    variants = {"engine": engine, "fused": passes(pair_forces_fused), "staged": passes(pair_forces_staged)}
    results = {}
    for name, run in variants.items():
        restore()
        run(3, sp, pr, n_pairs, prm.coef, prm.dt, 3)
        results[name] = [x.copy() for x in (sp.force, sp.torque, pr.shear, pr.normal, pr.fn, pr.ft)]
    print(f"N = {n}, {n_pairs} pairs, block {BLOCK}; after 3 passes, largest difference from the engine's pass:")
    for name in ("fused", "staged"):
        diffs = [float(np.abs(x - y).max()) for x, y in zip(results["engine"], results[name])]
        print(f"  {name}: force, torque, shear, normal, fn, ft: {diffs}")
    for name, kernel in (("fused", pair_forces_fused), ("staged", pair_forces_staged)):
        asm = "".join(kernel.inspect_asm().values())
        print(f"  {name}: {len(re.findall('zmm', asm))} zmm operands, {len(re.findall('gather', asm))} gathers, "
              f"{len(re.findall('vsqrtpd', asm))} packed square roots")
    timed = [(name, run, 3) for name, run in variants.items()]
    if a.phases:
        timed += [("staged: copy", variants["staged"], 1), ("staged: copy + law", variants["staged"], 2)]
    rows: dict[str, list[float]] = {}
    for _ in range(a.rounds):
        for name, run, phases in timed:
            restore()
            t0 = time.perf_counter()
            run(a.steps, sp, pr, n_pairs, prm.coef, prm.dt, phases)
            rows.setdefault(name, []).append((time.perf_counter() - t0) / a.steps * 1e9 / n_pairs)
    print("ns per pair, per round (alternating) and the fastest:")
    for name, values in rows.items():
        print(f"  {name:20s} {' '.join(f'{v:5.1f}' for v in values)}   fastest {min(values):.1f}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
