"""ParaView export without VTK: a PVD collection with one VTU per stored state, plus the fence and floor.

Each sphere is a VTK_VERTEX point carrying ``radius`` [m], ``id``, ``z`` (lateral contacts), ``E`` [J]
and ``velocity`` [m/s]; in ParaView, a Glyph filter (glyph type Sphere, scale array ``radius``,
scale factor 2, since the source sphere has radius 0.5) shows the spheres at their size. Coordinates are in the
world frame by default (z up, the floor tilted by theta about x), or in the plane frame.
The XML is VTK's UnstructuredGrid format 0.1 with ASCII data arrays.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Literal, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

from ..geometry.frame import box_corners, to_world

VTK_VERTEX, VTK_QUAD, VTK_HEXAHEDRON = 1, 9, 12


def _array(name: str | None, values: np.ndarray, components: int = 1) -> str:
    values = np.asarray(values)
    if values.dtype.kind in "iub":
        vtype, text = "Int64", " ".join(str(int(v)) for v in values.ravel())
    else:
        vtype, text = "Float64", " ".join(repr(float(v)) for v in values.ravel())
    attr = f' Name={quoteattr(name)}' if name else ""
    return (f'<DataArray type="{vtype}"{attr} NumberOfComponents="{components}" format="ascii">\n'
            f'{text}\n</DataArray>\n')


def write_vtu(path: Path, points: np.ndarray, cells: Sequence[tuple[int, Sequence[int]]],
              point_data: dict[str, np.ndarray], field_data: dict[str, float] | None = None) -> None:
    """An UnstructuredGrid file: ``cells`` as (vtk cell type, point indices)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    conn = np.array([i for _, idx in cells for i in idx], dtype=np.int64)
    offsets = np.cumsum([len(idx) for _, idx in cells]).astype(np.int64)
    types = np.array([t for t, _ in cells], dtype=np.int64)
    parts = ['<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">\n'
             "<UnstructuredGrid>\n"]
    if field_data:
        parts.append("<FieldData>\n")
        for k, v in field_data.items():
            parts.append(_array(k, np.array([v], dtype=float)).replace("<DataArray", '<DataArray NumberOfTuples="1"', 1))
        parts.append("</FieldData>\n")
    parts.append(f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(cells)}">\n')
    parts.append("<PointData>\n")
    for name, values in point_data.items():
        values = np.asarray(values)
        parts.append(_array(name, values, 1 if values.ndim == 1 else values.shape[1]))
    parts.append("</PointData>\n<Points>\n")
    parts.append(_array(None, points, 3))
    parts.append("</Points>\n<Cells>\n")
    parts.append(_array("connectivity", conn))
    parts.append(_array("offsets", offsets))
    parts.append(_array("types", types))
    parts.append("</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(parts))
    tmp.replace(path)


def export_run(run, out: str | Path, frame: Literal["world", "plane"] = "world", include_frames: bool = True,
               progress: Callable[[int, int], None] | None = None) -> Path:
    """Write ``out``/run.pvd, ``out``/walls.vtu and one ``state_XXXXX.vtu`` per snapshot (and collapse frame)."""
    from ..figures.movie import movie_states

    if frame not in ("world", "plane"):
        raise ValueError(f"frame must be 'world' or 'plane', got {frame!r}")
    cfg = run.config
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rot = (lambda p: to_world(p, cfg.theta)) if frame == "world" else (lambda p: np.asarray(p, float).reshape(-1, 3))

    # the fence plates (hexahedra) and the floor (a quad one diameter beyond the fence)
    fence, d = run.fence, cfg.diameter
    pts, cells = [], []
    for lo, hi in fence.plates():
        base = len(pts) * 8
        pts.append(box_corners(lo, hi))
        cells.append((VTK_HEXAHEDRON, list(range(base, base + 8))))
    floor = fence.floor_corners(2 * d)
    all_pts = np.vstack(pts + [floor])
    cells.append((VTK_QUAD, list(range(len(all_pts) - 4, len(all_pts)))))
    part = np.array([1] * (8 * len(pts)) + [0] * 4, dtype=np.int64)  # per point: 1 fence, 0 floor
    write_vtu(out / "walls.vtu", rot(all_pts), cells, {"fence": part})

    states = movie_states(run) if include_frames else [run.snapshot(n) for n in run.snapshot_numbers]
    entries = []
    for k, st in enumerate(states):
        name = f"state_{k:05d}.vtu"
        n_pts = len(st.id)
        vel = st.velocity if frame == "plane" else to_world(st.velocity, cfg.theta)
        write_vtu(out / name, rot(st.position), [(VTK_VERTEX, [i]) for i in range(n_pts)],
                  {"id": st.id, "radius": np.full(n_pts, cfg.radius), "z": st.z, "E": st.E, "velocity": vel},
                  {"n": float(st.n), "t": st.t})
        entries.append((st.t, name))
        if progress is not None:
            progress(k + 1, len(states))
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "<Collection>"]
    for t, name in entries:
        lines.append(f'<DataSet timestep="{t!r}" group="" part="0" file="{name}"/>')
        lines.append(f'<DataSet timestep="{t!r}" group="" part="1" file="walls.vtu"/>')
    lines += ["</Collection>", "</VTKFile>"]
    pvd = out / "run.pvd"
    pvd.write_text("\n".join(lines) + "\n")
    return pvd
