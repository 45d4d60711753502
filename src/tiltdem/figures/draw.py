"""Drawing spheres and the fence: top views in the plane frame (units of d) and a tilted 3-D view."""

from __future__ import annotations

import numpy as np
from matplotlib.collections import EllipseCollection, PatchCollection
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

from ..geometry.frame import box_corners, to_world
from ..geometry.lattice import Fence

Z_CMAP = ListedColormap(["#3b0f70", "#5c2a9d", "#2c7fb8", "#41b6c4", "#7fcdbb", "#fdae61", "#d7191c"], name="z")
Z_NORM = BoundaryNorm(np.arange(-0.5, 7.5, 1.0), Z_CMAP.N)


def random_colours(ids: np.ndarray, seed: int = 12345) -> np.ndarray:
    """A fixed random RGB colour per sphere id (the same sphere keeps its colour in every panel)."""
    rng = np.random.default_rng(seed)
    table = rng.uniform(0.15, 0.95, size=(int(ids.max()) + 1 if ids.size else 1, 3))
    return table[ids]


def spheres_top(ax, position: np.ndarray, d: float, values=None, colours=None, cmap=None, norm=None,
                edge: float = 0.2) -> EllipseCollection:
    """Discs of diameter d at the centres' (x, y), in units of d; coloured by ``values`` or ``colours``."""
    xy = position[:, :2] / d
    coll = EllipseCollection(widths=np.ones(len(xy)), heights=np.ones(len(xy)), angles=np.zeros(len(xy)),
                             units="xy", offsets=xy, offset_transform=ax.transData,
                             edgecolors="k", linewidths=edge)
    if values is not None:
        coll.set_array(np.asarray(values, dtype=float))
        coll.set_cmap(cmap)
        coll.set_norm(norm)
    elif colours is not None:
        coll.set_facecolors(colours)
    ax.add_collection(coll)
    return coll


def fence_top(ax, fence: Fence, d: float, colour: str = "0.25") -> None:
    """The four plates seen from above, in units of d."""
    patches = [Rectangle((lo[0] / d, lo[1] / d), (hi[0] - lo[0]) / d, (hi[1] - lo[1]) / d) for lo, hi in fence.plates()]
    ax.add_collection(PatchCollection(patches, facecolor=colour, edgecolor=colour))


def frame_axes(ax, fence: Fence, d: float, margin: float = 1.5) -> None:
    """Equal-aspect axes around the fence (x across, y up the slope, in d)."""
    ax.set_xlim(fence.x_min / d - margin, fence.x_max / d + margin)
    ax.set_ylim(fence.y_min / d - margin, fence.y_max / d + margin)
    ax.set_aspect("equal")


def energy_norm(values: list[np.ndarray]) -> LogNorm:
    """A log colour scale for E_i [J] shared by several panels (ignores zeros)."""
    pos = np.concatenate([v[v > 0] for v in values]) if values else np.zeros(0)
    if pos.size == 0:
        return LogNorm(1e-12, 1e-9)
    hi = float(np.percentile(pos, 99.5))
    lo = max(float(np.percentile(pos, 1.0)), hi * 1e-4)
    return LogNorm(lo, hi)


def box_faces(lo, hi) -> list[np.ndarray]:
    """The six faces of an axis-aligned box as 4x3 corner arrays."""
    c = box_corners(lo, hi)
    idx = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 3, 7, 4)]
    return [c[list(f)] for f in idx]


def sphere_mesh(centres: np.ndarray, radius: float, colours: np.ndarray, n_lon: int = 14, n_lat: int = 8):
    """All spheres as one shaded polygon collection (so that mplot3d depth-sorts every face)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    lon = np.linspace(0, 2 * np.pi, n_lon + 1)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    lo, la = np.meshgrid(lon, lat)
    unit = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)  # (lat, lon, 3)
    quads = np.stack([unit[:-1, :-1], unit[:-1, 1:], unit[1:, 1:], unit[1:, :-1]], axis=2)  # (lat, lon, 4, 3)
    quads = quads.reshape(-1, 4, 3)
    normals = quads.mean(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    light = np.array([-0.4, -0.5, 0.75])
    shade = 0.45 + 0.55 * np.clip(normals @ (light / np.linalg.norm(light)), 0.0, 1.0)
    faces = (centres[:, None, None, :] + radius * quads[None, :, :, :]).reshape(-1, 4, 3)
    face_colours = (colours[:, None, :] * shade[None, :, None]).reshape(-1, 3)
    return Poly3DCollection(faces, facecolors=np.clip(face_colours, 0, 1), edgecolors="none")


def tilted_view(ax, position: np.ndarray, ids: np.ndarray, fence: Fence, d: float, theta: float) -> None:
    """3-D view of the tilted floor, fence and spheres (random colours), in units of d, z up."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.computed_zorder = False  # floor, then fence, then spheres (sorted among themselves)
    floor = fence.floor_corners(1.0 * d)
    ax.add_collection3d(Poly3DCollection([to_world(floor, theta) / d], facecolor=(0.85, 0.85, 0.8, 1.0),
                                         edgecolor="0.5", zorder=0))
    faces = [to_world(f, theta) / d for lo, hi in fence.plates() for f in box_faces(lo, hi)]
    ax.add_collection3d(Poly3DCollection(faces, facecolor=(0.3, 0.3, 0.3, 0.9), edgecolor="0.2", linewidths=0.2,
                                         zorder=1))
    pw = to_world(position, theta) / d
    mesh = sphere_mesh(pw, 0.5, random_colours(ids))
    mesh.set_zorder(2)
    ax.add_collection3d(mesh)
    fw = to_world(floor, theta) / d
    ax.set_xlim(fw[:, 0].min(), fw[:, 0].max())
    ax.set_ylim(fw[:, 1].min(), fw[:, 1].max())
    ax.set_zlim(fw[:, 2].min() - 1, fw[:, 2].max() + 1)
    ax.set_box_aspect((np.ptp(fw[:, 0]), np.ptp(fw[:, 1]), np.ptp(fw[:, 2]) + 2))
    ax.xaxis.set_major_locator(MaxNLocator(4, integer=True))  # few ticks: the labels of a small box stay apart
    ax.yaxis.set_major_locator(MaxNLocator(4, integer=True))
    ax.set_zticks([])  # the height only shows the tilt (theta is in the title)
    ax.set_xlabel("x / d")
    ax.yaxis.set_rotate_label(False)  # level text: its box stays clear of the tick labels
    ax.set_ylabel("horizontal / d", labelpad=22)
    ax.view_init(elev=22, azim=-60)
