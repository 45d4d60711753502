"""ParaView export without VTK: PVD collections of VTU files, one per stored state, plus the walls.

``export_run(run, out)`` writes, for every snapshot and collapse frame k (time = simulated time):

* ``state_XXXXX.vtu``, listed in ``run.pvd``: each sphere a VTK_VERTEX point with point data ``id``,
  ``radius`` [m], ``z`` (lateral contacts), ``E`` [J], ``velocity`` [m/s], ``spin`` [rad/s],
  ``force`` [N] and ``torque`` [N m] (the sums of the contact forces and torques on the sphere at
  the last step; gravity and damping not included). In ParaView, a Glyph filter (glyph type
  Sphere, scale array ``radius``, scale factor 2, since the source sphere has radius 0.5) shows the
  spheres at their size.
* ``contacts_XXXXX.vtu``, listed in ``contacts.pvd``: each touching contact (overlap >= 0) a
  VTK_LINE, from centre to centre for two spheres, from the sphere's centre to the contact point
  on the wall (the point of the floor or plate nearest the centre) for the fence and the floor.
  Cell data: ``id_i`` (the sphere; the first of a pair), ``id_j`` (the second sphere, -1 for a
  wall), ``kind`` (0 sphere-sphere, 1 floor, 2 fence), ``plate`` (fence plate 0-3, else -1),
  ``overlap`` [m], ``fn`` and ``ft`` [N] (|normal| and |tangential| force), ``sliding`` (1 where the
  tangential spring is at the Coulomb cap, see ``Scene.contacts``). Every line has its own two
  points, which carry ``fn`` and ``ft`` as point data too (for a Tube filter's radius).
* ``walls.vtu`` once: the four fence plates as hexahedra and the floor as a quad (point data
  ``fence``: 1 fence, 0 floor).

Two collections rather than one with parts, so that ParaView opens the spheres and the contacts as
two sources, each with its own filter (Glyph, Tube). Coordinates and vectors are in the world frame
by default (z up, the floor tilted by theta about x), or in the plane frame. Run files written
before the contacts were stored give spheres only (``VtkExport.note`` says so).

The files are VTK XML UnstructuredGrid, version 1.0. Binary by default: every data array inline
(``format="binary"``), zlib-compressed in VTK's ``vtkZLibDataCompressor`` layout (a UInt64 header
[number of blocks, block size, size of the last partial block (0: full), compressed size of each
block], then the blocks of at most 32 KiB), header and blocks each base64-encoded. Inline rather
than a raw ``AppendedData`` section, which would save the base64 third but which meshio's reader
mismatches (it rewrites the offsets as it goes); ParaView reads both. ``binary=False`` writes ASCII
arrays instead. ``export_run`` writes floats in single precision by default (7 significant digits,
what ParaView renders with anyway: positions to 3e-8 m; half the size of double precision), or in
double with ``float32=False``; the run file keeps double precision. Written with numpy, zlib,
base64 and the standard library only.
"""

from __future__ import annotations

import base64
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal
from xml.sax.saxutils import quoteattr

import numpy as np

from ..geometry.frame import box_corners, to_world

VTK_VERTEX, VTK_LINE, VTK_QUAD, VTK_HEXAHEDRON = 1, 3, 9, 12
BLOCK_SIZE = 32768  # uncompressed bytes per zlib block, VTK's default
KIND_SPHERE, KIND_FLOOR, KIND_FENCE = 0, 1, 2  # contacts ``kind`` (Scene.contacts)

_VTK_TYPES = {"f8": "Float64", "f4": "Float32", "i8": "Int64", "i4": "Int32", "i2": "Int16", "i1": "Int8",
              "u8": "UInt64", "u4": "UInt32", "u2": "UInt16", "u1": "UInt8", "b1": "UInt8"}


def _as_vtk(values) -> tuple[np.ndarray, str]:
    """(little-endian C-contiguous array, VTK type name); bool becomes UInt8 0/1."""
    a = np.asarray(values)
    if a.dtype == bool:
        a = a.astype(np.uint8)
    key = f"{a.dtype.kind}{a.dtype.itemsize}"
    if key not in _VTK_TYPES:
        raise TypeError(f"no VTK type for numpy dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")), _VTK_TYPES[key]


def compressed_binary(data: bytes) -> str:
    """``data`` as an inline zlib-compressed VTK array: the base64 of the UInt64 header [number of
    blocks, block size, size of the last partial block (0: full), compressed size of each block],
    then the base64 of the compressed blocks (encoded apart, as VTK writes them)."""
    blocks = [zlib.compress(data[k:k + BLOCK_SIZE]) for k in range(0, len(data), BLOCK_SIZE)]
    header = np.array([len(blocks), BLOCK_SIZE, len(data) % BLOCK_SIZE] + [len(b) for b in blocks], dtype="<u8")
    return base64.b64encode(header.tobytes()).decode() + base64.b64encode(b"".join(blocks)).decode()


class _Writer:
    """The XML of one VTU, its arrays binary (inline, compressed) or ASCII; floats in double or,
    with ``float32``, single precision."""

    def __init__(self, binary: bool, float32: bool = False):
        self.binary = binary
        self.float32 = float32
        self.parts: list[str] = []

    def array(self, name: str | None, values, components: int = 1, extra: str = "") -> None:
        values = np.asarray(values)
        if self.float32 and values.dtype.kind == "f":
            values = values.astype(np.float32)
        a, vtype = _as_vtk(values)
        attr = (f" Name={quoteattr(name)}" if name else "") + extra
        head = f'<DataArray type="{vtype}"{attr} NumberOfComponents="{components}"'
        if self.binary:
            self.parts.append(f'{head} format="binary">\n{compressed_binary(a.tobytes())}\n</DataArray>\n')
            return
        if a.dtype == np.float32:
            text = " ".join(f"{float(v):.9g}" for v in a.ravel())  # 9 digits: the float32 back exactly
        elif a.dtype.kind == "f":
            text = " ".join(repr(float(v)) for v in a.ravel())
        else:
            text = " ".join(str(int(v)) for v in a.ravel())
        self.parts.append(f'{head} format="ascii">\n{text}\n</DataArray>\n')

    def data(self, tag: str, arrays: dict[str, np.ndarray]) -> None:
        self.parts.append(f"<{tag}>\n")
        for name, values in arrays.items():
            values = np.asarray(values)
            self.array(name, values, 1 if values.ndim == 1 else values.shape[1])
        self.parts.append(f"</{tag}>\n")


def write_vtu(path: Path, points: np.ndarray, types: np.ndarray, connectivity: np.ndarray, offsets: np.ndarray,
              point_data: dict[str, np.ndarray], cell_data: dict[str, np.ndarray] | None = None,
              field_data: dict[str, float] | None = None, binary: bool = True, float32: bool = False) -> int:
    """An UnstructuredGrid file: cell k has type ``types[k]`` and the points
    ``connectivity[offsets[k-1]:offsets[k]]`` (VTK's layout: ``offsets`` are the ends). Point and
    cell data arrays of shape (n,) or (n, components); ``float32`` writes every float array (points
    included) in single precision. Returns the bytes written."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    w = _Writer(binary, float32)
    header = 'type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64"'
    if binary:
        header += ' compressor="vtkZLibDataCompressor"'
    w.parts.append(f'<?xml version="1.0"?>\n<VTKFile {header}>\n<UnstructuredGrid>\n')
    if field_data:
        w.parts.append("<FieldData>\n")
        for k, v in field_data.items():
            w.array(k, np.array([v], dtype=np.float64), extra=' NumberOfTuples="1"')
        w.parts.append("</FieldData>\n")
    w.parts.append(f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(types)}">\n')
    w.data("PointData", point_data)
    if cell_data:
        w.data("CellData", cell_data)
    w.parts.append("<Points>\n")
    w.array(None, points, 3)
    w.parts.append("</Points>\n<Cells>\n")
    w.array("connectivity", np.asarray(connectivity, dtype=np.int64))
    w.array("offsets", np.asarray(offsets, dtype=np.int64))
    w.array("types", np.asarray(types, dtype=np.uint8))
    w.parts.append("</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n")
    data = "".join(w.parts).encode()
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return len(data)


def write_pvd(path: Path, entries: list[tuple[float, str]]) -> int:
    """A PVD collection: one dataset per (time [s], file name). Returns the bytes written."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "<Collection>"]
    lines += [f'<DataSet timestep="{t!r}" group="" part="0" file={quoteattr(name)}/>' for t, name in entries]
    lines += ["</Collection>", "</VTKFile>"]
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return len(text)


def contact_lines(st, radius: float) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """For a State with contacts: (line ends (2M, 3) [m], plane frame: start and end of contact k
    at 2k and 2k + 1; point data; cell data). A line starts at the sphere (the first of a pair) and
    ends at the other sphere's centre, or at the point of the wall nearest the centre:
    centre - (R - overlap) n."""
    c = st.contacts
    index = np.full(int(st.id.max(initial=-1)) + 1, -1, dtype=np.int64)  # sphere id -> row of the state
    index[st.id] = np.arange(len(st.id))
    wall = c.kind != KIND_SPHERE
    sphere_id = np.where(wall, c.id2, c.id1)  # id_i: the sphere, the first of a pair
    other_id = np.where(wall, -1, c.id2)
    start = st.position[index[sphere_id]]
    end = st.position[index[c.id2]]
    end[wall] -= (radius - c.overlap[wall])[:, None] * c.normal[wall]
    ends = np.stack([start, end], axis=1).reshape(-1, 3)
    # each line has its own two points, so that point data can carry the contact's force to a Tube
    point_data = {"fn": np.repeat(c.fn, 2), "ft": np.repeat(c.ft, 2)}
    cell_data = {"id_i": sphere_id.astype(np.int64), "id_j": other_id.astype(np.int64),
                 "kind": c.kind.astype(np.int8), "plate": np.where(c.kind == KIND_FENCE, c.id1, -1).astype(np.int8),
                 "overlap": c.overlap, "fn": c.fn, "ft": c.ft, "sliding": c.sliding.astype(np.uint8)}
    return ends, point_data, cell_data


@dataclass(frozen=True)
class VtkExport:
    """What ``export_run`` wrote: the collections, the number of states, the total size [bytes]
    and a note (e.g. spheres only for an old run file) or None."""

    pvd: Path
    contacts_pvd: Path | None
    walls: Path
    states: int
    bytes: int
    note: str | None = None


def export_run(run, out: str | Path, frame: Literal["world", "plane"] = "world", include_frames: bool = True,
               progress: Callable[[int, int], None] | None = None, binary: bool = True,
               float32: bool = True) -> VtkExport:
    """Write ``out``/run.pvd, ``out``/contacts.pvd, ``out``/walls.vtu and one ``state_XXXXX.vtu`` and
    ``contacts_XXXXX.vtu`` per snapshot (and collapse frame); binary (zlib) or ASCII, floats in single
    precision (``float32``, the default) or double."""
    if frame not in ("world", "plane"):
        raise ValueError(f"frame must be 'world' or 'plane', got {frame!r}")
    cfg = run.config
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def rot(p):
        return to_world(p, cfg.theta) if frame == "world" else np.asarray(p, float).reshape(-1, 3)

    # the fence plates (hexahedra) and the floor (a quad one diameter beyond the fence)
    fence, d = run.fence, cfg.diameter
    plates = [box_corners(lo, hi) for lo, hi in fence.plates()]
    all_pts = np.vstack(plates + [fence.floor_corners(2 * d)])
    n_hex = len(plates)
    types = np.array([VTK_HEXAHEDRON] * n_hex + [VTK_QUAD])
    offsets = np.append(8 * np.arange(1, n_hex + 1), 8 * n_hex + 4)
    part = np.array([1] * (8 * n_hex) + [0] * 4, dtype=np.int64)  # per point: 1 fence, 0 floor
    fmt = dict(binary=binary, float32=float32)
    size = write_vtu(out / "walls.vtu", rot(all_pts), types, np.arange(len(all_pts)), offsets, {"fence": part}, **fmt)

    states = run.states() if include_frames else [run.snapshot(n) for n in run.snapshot_numbers]
    spheres, contacts = [], []
    for k, st in enumerate(states):
        n_pts = len(st.id)
        fields = {"n": float(st.n), "t": st.t}
        data = {"id": st.id, "radius": np.full(n_pts, cfg.radius), "z": st.z, "E": st.E, "velocity": rot(st.velocity)}
        for key in ("spin", "force", "torque"):
            if getattr(st, key) is not None:
                data[key] = rot(getattr(st, key))
        name = f"state_{k:05d}.vtu"
        size += write_vtu(out / name, rot(st.position), np.full(n_pts, VTK_VERTEX), np.arange(n_pts),
                          np.arange(1, n_pts + 1), data, field_data=fields, **fmt)
        spheres.append((st.t, name))
        if st.contacts is not None:
            ends, point_data, cell_data = contact_lines(st, cfg.radius)
            m = len(st.contacts)
            name = f"contacts_{k:05d}.vtu"
            size += write_vtu(out / name, rot(ends), np.full(m, VTK_LINE), np.arange(2 * m), 2 * np.arange(1, m + 1),
                              point_data, cell_data, fields, **fmt)
            contacts.append((st.t, name))
        if progress is not None:
            progress(k + 1, len(states))
    pvd = out / "run.pvd"
    size += write_pvd(pvd, spheres)
    contacts_pvd, note = None, None
    (out / "contacts.pvd").unlink(missing_ok=True)
    if contacts:
        contacts_pvd = out / "contacts.pvd"
        size += write_pvd(contacts_pvd, contacts)
    if len(contacts) < len(states):
        note = (f"{run.h5_path}: {len(states) - len(contacts)} of {len(states)} states have no contacts stored "
                "(written before tiltdem stored them): spheres only for those")
    return VtkExport(pvd, contacts_pvd, out / "walls.vtu", len(states), size, note)
