"""Analyses, figures, movies and ParaView export on a perfect lattice and on a small real run."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from tiltdem.analysis.fields import contact_split, pairs_within, psi6
from tiltdem.analysis.run import Run, RunFileError
from tiltdem.cli import main
from tiltdem.geometry.lattice import hexagonal_lattice

D = 0.04




# ---------------------------------------------------------------------- perfect lattice
def _bulk(lattice: np.ndarray) -> np.ndarray:
    x, y = lattice[:, 0], lattice[:, 1]
    return (x > x.min() + 0.9 * D) & (x < x.max() - 0.9 * D) & (y > y.min() + 0.5 * D) & (y < y.max() - 0.5 * D)


@pytest.mark.unit
def test_perfect_lattice_has_z6_and_psi6_one_in_the_bulk():
    lattice = hexagonal_lattice(2, D, gap=-1e-6 * D)  # neighbours overlap by 1e-6 d: every contact counts
    i, j, _ = pairs_within(lattice, D)
    z = np.bincount(i, minlength=len(lattice)) + np.bincount(j, minlength=len(lattice))
    split = contact_split(lattice, z, D)
    bulk = _bulk(lattice)
    assert bulk.sum() > 200
    assert np.all(split["z"][bulk] == 6)
    assert np.all(split["in_row"][bulk] == 2) and np.all(split["inter_row"][bulk] == 4)
    assert np.all(split["fence"] == 0)
    # every sphere's neighbours sit on the hexagonal lattice, edges included: psi6 = 1 to rounding
    np.testing.assert_allclose(psi6(lattice, D), 1.0, atol=1e-12)


@pytest.mark.unit
def test_touching_lattice_has_no_contacts_and_disorder_lowers_psi6():
    lattice = hexagonal_lattice(1, D, gap=1e-9 * D)
    assert len(pairs_within(lattice, D)[0]) == 0  # delta < 0: no contact (the rule is delta > 0)
    rng = np.random.default_rng(0)
    shaken = lattice + np.column_stack([rng.normal(0, 0.15 * D, (len(lattice), 2)), np.zeros(len(lattice))])
    assert psi6(shaken, D).mean() < 0.8 < psi6(lattice, D).mean()


# ---------------------------------------------------------------------- a real run
def test_run_reader(avalanche_run):
    run = Run(avalanche_run)
    s = run.summary
    assert s["regime"] == "triggered" and s["n_c"] is not None
    tab = run.table
    assert list(tab["n"]) == list(range(s["n_c"] + 1))
    assert tab["z_mean"].iloc[0] == pytest.approx(s["z0"])
    assert run.snapshot_numbers == list(range(s["n_c"] + 1))  # snapshot_every = 1 by default
    snap = run.snapshot(0)
    assert snap.position.shape == (90, 3) and snap.inside.sum() >= 80  # a few lean over the downhill fence
    # stored z_i = sphere-sphere contacts recomputed from the positions + fence contacts
    split = contact_split(snap.position, snap.z, run.d)
    assert np.all(split["in_row"] + split["inter_row"] <= snap.z)
    assert (split["fence"] > 0).sum() > 0
    assert psi6(snap.position, run.d).mean() > 0.99  # the shake keeps the hexagonal order
    # collapse frames: every frame_interval, up to the avalanche, from the last collapse_intervals intervals
    frames = run.frames()
    assert frames and {f.n for f in frames} <= set(range(s["n_c"] - 2, s["n_c"] + 1))
    assert np.all(np.diff([f.t for f in frames]) > 0)
    assert run.state_at(s["n_c"]).kind == "frame"
    trace = run.trace_around_collapse(before=1.0)
    assert len(trace) > 0 and trace["E_kinetic"].max() > 100 * trace["E_kinetic"].iloc[0]
    with pytest.raises(KeyError, match="stored"):
        run.snapshot(999)


def test_damaged_run_files_are_reported(avalanche_run, tmp_path):
    with pytest.raises(RunFileError, match="no such run folder"):
        Run(tmp_path / "nothing")
    broken = tmp_path / "broken"
    shutil.copytree(avalanche_run, broken)
    data = (broken / "run.h5").read_bytes()
    (broken / "run.h5").write_bytes(data[: len(data) // 3])  # truncated
    with pytest.raises(RunFileError, match="truncated or corrupt"):
        Run(broken)
    (broken / "run.h5").write_bytes(b"not an HDF5 file")
    with pytest.raises(RunFileError):
        Run(broken)
    other = tmp_path / "other"
    other.mkdir()
    with h5py.File(other / "run.h5", "w") as h5:
        h5.create_group("something")
    with pytest.raises(RunFileError, match="not a tiltdem run"):
        Run(other)
    shutil.copy(avalanche_run / "run.h5", other / "run.h5")
    (other / "summary.json").write_text("{ half")
    with pytest.raises(RunFileError, match="not valid JSON"):
        Run(other).summary


def _png_ok(path) -> None:
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.05  # not blank


@pytest.mark.parametrize("command", ["fig1", "fig3", "fig4", "energy"])
def test_single_run_figures(avalanche_run, tmp_path, command, capsys):
    out = tmp_path / f"{command}.png"
    assert main([command, str(avalanche_run), "--out", str(out)]) == 0
    _png_ok(out)


def test_fig5_and_pdf(avalanche_run, still_run, tmp_path):
    out = tmp_path / "fig5.png"
    assert main(["fig5", str(avalanche_run), str(still_run), "--out", str(out), "--pdf"]) == 0
    _png_ok(out)
    assert out.with_suffix(".pdf").read_bytes()[:4] == b"%PDF"


def test_figure_errors(still_run, capsys):
    assert main(["fig4", str(still_run)]) == 2
    assert "no avalanche" in capsys.readouterr().err
    assert main(["fig3", str(still_run), "--n", "0", "77"]) == 2
    assert "no snapshot at n = 77" in capsys.readouterr().err


def test_fields_command(avalanche_run, tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "f.csv"
    assert main(["fields", str(avalanche_run), "--n", "0", "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert len(df) == 90 and {"id", "z", "E", "psi6", "in_row", "inter_row", "fence"} <= set(df.columns)
    # the split's counts against the run's own z_i (the kernel's count, stored in the snapshot), and
    # the lattice's geometry: at most 2 neighbours in a row and 4 in the rows above and below
    snap = Run(avalanche_run).snapshot(0)
    split = df.set_index("id").loc[snap.id]
    np.testing.assert_array_equal((split["in_row"] + split["inter_row"] + split["fence"]).to_numpy(), snap.z)
    assert (df["in_row"] <= 2).all() and (df["inter_row"] <= 4).all() and (df["in_row"] == 2).any()


def test_movie(avalanche_run, tmp_path):
    import imageio_ffmpeg

    out = tmp_path / "movie.mp4"
    assert main(["movie", str(avalanche_run), "--out", str(out), "--quiet", "--width", "320"]) == 0
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = list(reader)
    assert len(frames) == len(Run(avalanche_run).states())
    w, h = meta["size"]
    assert w == 320 and h % 16 == 0
    first = np.frombuffer(frames[0], dtype=np.uint8)
    assert first.size == w * h * 3 and first.std() > 10


def test_paraview_export(avalanche_run, tmp_path):
    import meshio

    out = tmp_path / "pv"
    assert main(["export", str(avalanche_run), "--vtk", "--out", str(out), "--quiet"]) == 0
    run = Run(avalanche_run)
    root = ET.parse(out / "run.pvd").getroot()
    files = [d.get("file") for d in root.findall("./Collection/DataSet")]
    assert len(files) > run.summary["n_c"]
    assert (out / "contacts.pvd").exists()  # the contacts, beside (tests/test_paraview.py)
    first = meshio.read(out / files[0])
    assert first.points.shape == (90, 3)
    assert {"id", "radius", "z", "E", "velocity"} <= set(first.point_data)
    np.testing.assert_array_equal(first.point_data["z"].ravel(), run.snapshot(0).z)
    # world frame: the floor is tilted by theta, so sphere heights grow up the slope
    assert np.corrcoef(first.points[:, 1], first.points[:, 2])[0, 1] > 0.99
    walls = meshio.read(out / "walls.vtu")
    assert [c.type for c in walls.cells] == ["hexahedron", "quad"] and len(walls.cells[0].data) == 4
    for name in files[-3:]:
        piece = ET.parse(out / name).getroot().find("./UnstructuredGrid/Piece")
        if piece.get("NumberOfPoints") == "0":  # everything has left: valid VTK, but meshio cannot read it
            continue
        m = meshio.read(out / name)
        assert len(m.points) == len(m.point_data["id"]) == int(piece.get("NumberOfPoints"))


def test_run_summary_is_json(avalanche_run):
    assert json.loads((avalanche_run / "summary.json").read_text())["status"] == "completed"
