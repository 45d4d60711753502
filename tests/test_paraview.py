"""The contact network in snapshots and frames, and the ParaView export (binary and ASCII VTU) read back with meshio.

Tolerances: what the writer stores is compared bit for bit (float64 or float32 through zlib, or
ASCII through repr or 9 digits, is exact; a single-precision export is compared with the float32 of
the stored values); overlaps recomputed from positions to 1e-12 relative, the rounding of a few
float operations; wall contact points to 1e-6 relative (1e-5 with single-precision points), as the
stored normal is float32; the sliding flag's own tolerance is SLIDING_RTOL = 1e-9.
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET

import h5py
import meshio
import numpy as np
import pytest
from conftest import MASS, RADIUS

from tiltdem import Scene
from tiltdem.analysis.run import Run
from tiltdem.cli import main
from tiltdem.config import RunConfig
from tiltdem.engine.scene import SLIDING_RTOL
from tiltdem.geometry.frame import to_world
from tiltdem.protocol.experiment import Experiment
from tiltdem.storage.vtk import BLOCK_SIZE, VTK_LINE, VTK_VERTEX, export_run, write_vtu

# a still pile: settle, shake, rest, two extractions (a few seconds of wall time)
STILL = dict(scale=1, theta=10.0, settle_time=0.2, shake_time=0.2, rest_time=0.1, interval=0.3, max_extractions=2)


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """(experiment after its run, run folder): the scene is left at the last snapshot's instant."""
    out = tmp_path_factory.mktemp("still")
    exp = Experiment(RunConfig.build(**STILL))
    exp.run(out)
    return exp, out


# ---------------------------------------------------------------------- the sliding flag
@pytest.mark.unit
def test_sliding_flag_while_a_sphere_slides_then_rolls(law):
    """A sphere launched at v0 without spin slides on the floor (|f_t| = mu f_n) until it rolls,
    after t = 2 v0 / (7 mu g) (a solid sphere), and then sticks."""
    g, v0 = 9.8, 0.1
    sc = Scene(dt=1e-6, gravity=(0, 0, -g), contact=law)
    sc.add_spheres([[0, 0, RADIUS - MASS * g / law.wall.kn]], radius=RADIUS, mass=MASS, velocities=[[v0, 0, 0]])
    sc.add_floor(0.0)
    t_roll = 2 * v0 / (7 * law.wall.mu * g)  # 4.2 ms
    sc.run(time=0.3 * t_roll)
    c = sc.contacts()
    assert list(c.kind) == [1] and c.sliding.tolist() == [True]
    assert np.linalg.norm(c.ft[0]) == pytest.approx(law.wall.mu * c.fn[0], rel=SLIDING_RTOL)
    sc.run(time=3 * t_roll)
    c = sc.contacts()
    assert c.sliding.tolist() == [False]
    assert np.linalg.norm(c.ft[0]) < 0.1 * law.wall.mu * c.fn[0]  # rolling on a flat floor needs little friction
    # rolling speed after the sliding phase, 5/7 v0 for a rigid sphere; 1e-2 for what the soft contact's
    # spring and damping take during the slip and the roll
    assert sc.velocities[0, 0] == pytest.approx(5 / 7 * v0, rel=1e-2)


# ---------------------------------------------------------------------- what a snapshot holds
def test_snapshot_contacts_are_the_scenes(still):
    exp, out = still
    sc = exp.scene
    with Run(out) as run:
        n = run.snapshot_numbers[-1]
        st = run.snapshot(n)
        assert st.step == sc.step  # the run ended on this snapshot
        c = sc.contacts()
        stored = st.contacts
        for key in ("kind", "id1", "id2", "overlap", "fn", "sliding"):
            np.testing.assert_array_equal(getattr(stored, key), getattr(c, key), err_msg=key)
        np.testing.assert_array_equal(stored.normal, c.normal.astype(np.float32))  # stored as float32
        np.testing.assert_array_equal(stored.ft, np.linalg.norm(c.ft, axis=1))
        np.testing.assert_array_equal(st.spin, sc.omega[st.id])
        np.testing.assert_array_equal(st.force, sc.force[st.id])
        np.testing.assert_array_equal(st.torque, sc.torque[st.id])
        # independent of the neighbour lists: every pair of spheres closer than 2R, by brute force
        pos = st.position
        i, j = np.triu_indices(len(pos), 1)
        delta = 2 * RADIUS - np.linalg.norm(pos[j] - pos[i], axis=1)
        touching = delta >= 0
        pairs = stored.kind == 0
        assert sorted(zip(st.id[i[touching]], st.id[j[touching]])) == sorted(zip(stored.id1[pairs], stored.id2[pairs]))
        assert pairs.sum() > 100 and (stored.kind == 1).sum() > len(pos) // 2  # a pile, most on the floor
        floor = stored.kind == 1
        index = {int(s): k for k, s in enumerate(st.id)}
        z = pos[[index[int(s)] for s in stored.id2[floor]], 2]
        np.testing.assert_allclose(stored.overlap[floor], RADIUS - z, rtol=1e-12)
        assert np.all(stored.overlap >= 0) and np.all(stored.fn >= 0) and np.all(stored.ft >= 0)
        # sliding: the spring at the cap, so the total tangential force is then mu f_n (no viscous part)
        mu = np.where(stored.kind == 0, exp.cfg.contact_law().sphere.mu, exp.cfg.contact_law().wall.mu)
        np.testing.assert_allclose(stored.ft[stored.sliding], (mu * stored.fn)[stored.sliding], rtol=1e-9)
        # the net contact force on a sphere is at most the sum of its contacts' force magnitudes
        magnitude = np.hypot(stored.fn, stored.ft)
        bound = np.zeros(sc.n_spheres)
        np.add.at(bound, stored.id2, magnitude)
        np.add.at(bound, stored.id1[pairs], magnitude[pairs])
        assert np.all(np.linalg.norm(st.force, axis=1) <= bound[st.id] * (1 + 1e-12))
        # the pile is at rest: the contact forces carry its weight (to 1e-3 of it: what still moves)
        weight = len(pos) * MASS * np.asarray(exp.cfg.gravity_vector())
        np.testing.assert_allclose(st.force.sum(axis=0), -weight, atol=1e-3 * np.linalg.norm(weight))


def test_frames_hold_spin_force_and_contacts(tmp_path):
    # a run whose avalanche is seen: the frames of the last intervals are written
    cfg = RunConfig.build(scale=1, theta=26.0, settle_time=0.5, shake_time=0.5, rest_time=0.3, interval=1.0, seed=1,
                          max_extractions=30)
    Experiment(cfg).run(tmp_path)
    with Run(tmp_path) as run:
        frames = run.frames()
        assert frames, "no avalanche: no frames to check"
        for f in frames[::5]:
            assert f.spin.shape == f.force.shape == f.torque.shape == f.position.shape
            assert len(f.contacts) > 0 or len(f.id) == 0
            assert set(f.contacts.id2) <= set(f.id)
        assert any(f.contacts.sliding.any() for f in frames)  # the avalanche slides


# ---------------------------------------------------------------------- the VTU writer
def _flat(values: np.ndarray) -> np.ndarray:
    """meshio gives one-component arrays as (n, 1)."""
    return values[:, 0] if values.ndim == 2 and values.shape[1] == 1 else values


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.unit
def test_vtu_round_trip_through_meshio(tmp_path, binary):
    """write_vtu keeps double precision unless asked (float32 is export_run's default, tested below)."""
    rng = np.random.default_rng(3)
    n = 5000  # the vectors (120 kB) span four zlib blocks
    points = rng.normal(size=(n, 3))
    point_data = {"id": np.arange(n, dtype=np.int64), "E": rng.random(n) * 1e-7, "velocity": rng.normal(size=(n, 3)),
                  "kind": rng.integers(0, 3, n).astype(np.int8), "sliding": rng.random(n) < 0.5}
    lines = rng.integers(0, n, size=(50, 2))
    types = np.array([VTK_VERTEX] * n + [VTK_LINE] * 50)
    conn = np.concatenate([np.arange(n), lines.ravel()])
    offsets = np.concatenate([np.arange(1, n + 1), n + 2 * np.arange(1, 51)])
    path = tmp_path / "grid.vtu"
    write_vtu(path, points, types, conn, offsets, point_data, field_data={"t": 1.25}, binary=binary)
    head = path.read_bytes()[:400].decode(errors="replace")
    assert ('compressor="vtkZLibDataCompressor"' in head) == binary
    m = meshio.read(path)
    np.testing.assert_array_equal(m.points, points)
    for key, values in point_data.items():
        np.testing.assert_array_equal(_flat(m.point_data[key]), values, err_msg=key)
    assert [c.type for c in m.cells] == ["vertex", "line"]
    np.testing.assert_array_equal(m.cells[1].data, lines)
    assert float(m.field_data["t"].ravel()[0]) == 1.25


@pytest.mark.unit
def test_vtk_zlib_header_layout(tmp_path):
    """Decode an array by hand, as VTK does: base64 of the UInt64 header [blocks, block size, last
    partial size, compressed sizes], then base64 of the blocks; one exact block has partial size 0."""
    import base64
    import zlib

    values = np.arange(BLOCK_SIZE // 8, dtype=np.float64)  # exactly one full block
    path = tmp_path / "one.vtu"
    write_vtu(path, np.zeros((len(values), 3)), np.full(len(values), VTK_VERTEX), np.arange(len(values)),
              np.arange(1, len(values) + 1), {"v": values})
    root = ET.parse(path).getroot()
    assert root.get("compressor") == "vtkZLibDataCompressor" and root.get("header_type") == "UInt64"
    text = next(a for a in root.iter("DataArray") if a.get("Name") == "v").text.strip()
    header = np.frombuffer(base64.b64decode(text[:44]), "<u8")  # 4 items, 32 bytes: 44 characters
    assert header[:3].tolist() == [1, BLOCK_SIZE, 0]
    block = base64.b64decode(text[44:])
    assert len(block) == header[3]
    np.testing.assert_array_equal(np.frombuffer(zlib.decompress(block), "<f8"), values)


# ---------------------------------------------------------------------- the export of a run
def _read_export(folder):
    """(sphere files, contact files) of an export, in PVD order."""
    def files(pvd):
        return [d.get("file") for d in ET.parse(folder / pvd).getroot().findall("./Collection/DataSet")]
    return files("run.pvd"), files("contacts.pvd") if (folder / "contacts.pvd").exists() else []


@pytest.mark.parametrize("frame, float32", [("world", True), ("plane", True), ("world", False)])
def test_export_spheres_and_contacts(still, tmp_path, frame, float32):
    _, out = still
    sizes = {}

    def same(actual, expected, what=""):
        """Bit for bit what was written: float arrays as float32 in a single-precision export."""
        expected = np.asarray(expected)
        if float32 and expected.dtype.kind == "f":
            expected = expected.astype(np.float32)
        assert actual.dtype.kind == expected.dtype.kind, what
        np.testing.assert_array_equal(actual, expected, err_msg=what)

    for binary in (True, False):
        folder = tmp_path / ("bin" if binary else "ascii")
        with Run(out) as run:
            done = export_run(run, folder, frame=frame, binary=binary, float32=float32)
            states = [run.snapshot(n) for n in run.snapshot_numbers]
            theta = run.config.theta
        assert done.note is None and done.contacts_pvd is not None
        sizes[binary] = done.bytes
        spheres, contacts = _read_export(folder)
        assert len(spheres) == len(contacts) == len(states)

        def rot(p):
            return to_world(p, theta) if frame == "world" else p

        for st, sname, cname in zip(states, spheres, contacts):
            m = meshio.read(folder / sname)
            same(m.points, rot(st.position), "points")
            assert m.points.dtype == (np.float32 if float32 else np.float64)
            pd = {k: _flat(v) for k, v in m.point_data.items()}
            for key in ("id", "z", "E"):
                same(pd[key], getattr(st, key), key)
            for key in ("velocity", "spin", "force", "torque"):
                same(pd[key], rot(getattr(st, key)), key)
            c = meshio.read(folder / cname)
            sc = st.contacts
            cd = {k: _flat(v[0]) for k, v in c.cell_data.items()}
            wall = sc.kind != 0
            same(cd["id_i"], np.where(wall, sc.id2, sc.id1), "id_i")
            same(cd["id_j"], np.where(wall, -1, sc.id2), "id_j")
            same(cd["kind"], sc.kind, "kind")
            same(cd["plate"], np.where(sc.kind == 2, sc.id1, -1), "plate")
            for key in ("overlap", "fn", "ft"):
                same(cd[key], getattr(sc, key), key)
            same(cd["sliding"], sc.sliding.astype(np.uint8), "sliding")
            same(_flat(c.point_data["fn"]), np.repeat(sc.fn, 2), "point fn")  # for a Tube's radius
            ends = c.points[c.cells[0].data]  # (M, 2, 3)
            index = {int(s): k for k, s in enumerate(st.id)}
            same(ends[:, 0], rot(st.position[[index[int(s)] for s in cd["id_i"]]]), "line starts")
            same(ends[~wall, 1], rot(st.position[[index[int(s)] for s in sc.id2[~wall]]]), "pair line ends")
            # a wall line runs from the centre to the wall: length R - overlap, along the normal (stored
            # as float32: its length is 1 to 1e-7; single-precision points add 3e-8 m, 2e-6 R)
            length = np.linalg.norm(ends[wall, 1].astype(float) - ends[wall, 0], axis=1)
            np.testing.assert_allclose(length, RADIUS - sc.overlap[wall], rtol=1e-5 if float32 else 1e-6)
            if frame == "plane":  # the floor contact points lie on the floor, z = 0 (to 1e-7 R)
                np.testing.assert_allclose(ends[sc.kind == 1, 1, 2], 0.0, atol=1e-7 * RADIUS)
    assert sizes[True] < 0.5 * sizes[False]


def test_export_of_an_old_run_without_contacts(still, tmp_path, capsys):
    _, out = still
    old = tmp_path / "old"
    shutil.copytree(out, old)
    with h5py.File(old / "run.h5", "a") as f:  # as written before contacts, force and torque were stored
        for group in list(f["snapshots"].values()) + list(f["frames"].values()):
            for key in ("contacts", "force", "torque"):
                del group[key]
    assert main(["export", str(old), "--vtk", "--out", str(tmp_path / "pv"), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "no contacts stored" in printed and "contacts.pvd" not in printed
    spheres, contacts = _read_export(tmp_path / "pv")
    assert contacts == [] and len(spheres) == len(Run(old).snapshot_numbers)
    m = meshio.read(tmp_path / "pv" / spheres[0])
    assert {"id", "radius", "z", "E", "velocity", "spin"} <= set(m.point_data) and "force" not in m.point_data


def test_export_cli_ascii(still, tmp_path, capsys):
    _, out = still
    assert main(["export", str(out), "--vtk", "--ascii", "--no-frames", "--out", str(tmp_path), "--quiet"]) == 0
    assert "ASCII" in capsys.readouterr().out
    spheres, contacts = _read_export(tmp_path)
    text = (tmp_path / contacts[0]).read_text()
    assert 'format="ascii"' in text and "compressor" not in text
    with Run(out) as run:
        assert len(meshio.read(tmp_path / contacts[0]).cells[0].data) == len(run.snapshot(0).contacts)
