"""The hexagonal monolayer and its fence (docs/physics.md, "Geometry").

Plane frame: x across the slope, y up the slope, z normal to the floor (floor z = 0). For scale s
there are 12 s rows along x, alternating 8 s and 8 s - 1 spheres, the first (downhill) row long;
row spacing (sqrt 3 / 2) d; long-row centres at x = d/2 + k d, short rows shifted by d/2.
N0 = 90, 372, 846, 1512, 2370 for s = 1..5.

The fence is four thin plates of height h standing on the floor. A resting sphere touches a plate
only along its top edge, its centre a = sqrt(d h - h^2) from the plate's inner face (a = R when
h >= R: the sphere then touches the face). Inner faces stand a (+ fence_gap) outside the outermost
centres of the perfect lattice, so that the lattice just touches the fence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def n_spheres(scale: int) -> int:
    """N0 for scale s: 6 s long rows of 8 s and 6 s short rows of 8 s - 1."""
    return 6 * scale * (8 * scale) + 6 * scale * (8 * scale - 1)


def edge_offset(d: float, h: float) -> float:
    """Distance a [m] from a plate's inner face to the centre of a floor-resting sphere touching it."""
    r = 0.5 * d
    if h >= r:
        return r
    return math.sqrt(d * h - h * h)


def hexagonal_lattice(scale: int, d: float, gap: float = 0.0) -> np.ndarray:
    """Centres (N0, 3) [m] of the lattice; ``gap`` [m] is added between neighbours (0 = touching).

    Rows run along x from x = d'/2 (d' = d + gap); row 0 at y = 0; centres at z = d/2.
    """
    pitch = d + gap
    rows = []
    for r in range(12 * scale):
        long_row = r % 2 == 0
        count = 8 * scale if long_row else 8 * scale - 1
        x0 = 0.5 * pitch if long_row else pitch
        x = x0 + pitch * np.arange(count)
        y = np.full(count, r * pitch * math.sqrt(3.0) / 2.0)
        rows.append(np.column_stack([x, y, np.full(count, 0.5 * d)]))
    return np.vstack(rows)


@dataclass(frozen=True)
class Fence:
    """The fence's footprint (inner faces) and its four plates as axis-aligned boxes [m]."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    height: float
    thickness: float

    def plates(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """(lo, hi) corners of the downhill, uphill, left and right plates, outside the footprint.

        The downhill and uphill plates span the corners; the side plates run between them.
        """
        t, h = self.thickness, self.height
        return [
            ((self.x_min - t, self.y_min - t, 0.0), (self.x_max + t, self.y_min, h)),  # downhill
            ((self.x_min - t, self.y_max, 0.0), (self.x_max + t, self.y_max + t, h)),  # uphill
            ((self.x_min - t, self.y_min, 0.0), (self.x_min, self.y_max, h)),  # left side
            ((self.x_max, self.y_min, 0.0), (self.x_max + t, self.y_max, h)),  # right side
        ]

    def floor_corners(self, margin: float) -> np.ndarray:
        """The floor rectangle ``margin`` [m] beyond the fence's inner faces, as 4 corners (z = 0)."""
        x0, x1 = self.x_min - margin, self.x_max + margin
        y0, y1 = self.y_min - margin, self.y_max + margin
        return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])

    def inside(self, pos: np.ndarray) -> np.ndarray:
        """True where a centre lies within the footprint."""
        return ((pos[:, 0] >= self.x_min) & (pos[:, 0] <= self.x_max)
                & (pos[:, 1] >= self.y_min) & (pos[:, 1] <= self.y_max))


def fence_for(lattice: np.ndarray, scale: int, d: float, height: float, thickness: float, gap: float = 0.0,
              lattice_gap: float = 0.0) -> Fence:
    """The fence that just touches the outermost spheres of ``lattice`` (plus ``gap`` [m])."""
    a = edge_offset(d, height)
    pitch = d + lattice_gap
    x_axis = 0.5 * 8 * scale * pitch
    half = (8 * scale - 1) * pitch / 2.0 + a + gap
    y_first = lattice[:, 1].min()
    y_last = lattice[:, 1].max()
    return Fence(x_min=x_axis - half, x_max=x_axis + half, y_min=y_first - a - gap, y_max=y_last + a + gap,
                 height=height, thickness=thickness)


def lattice_and_fence(cfg) -> tuple[np.ndarray, Fence]:
    """The initial lattice (N0, 3) [m] and the fence of a run config (``config.RunConfig``; read by
    field name: ``scale``, ``diameter`` [m], and ``lattice_gap``, ``fence_height``, ``fence_thickness``,
    ``fence_gap`` in diameters)."""
    d = cfg.diameter
    lattice = hexagonal_lattice(cfg.scale, d, gap=cfg.lattice_gap * d)
    fence = fence_for(lattice, cfg.scale, d, cfg.fence_height * d, cfg.fence_thickness * d, gap=cfg.fence_gap * d,
                      lattice_gap=cfg.lattice_gap * d)
    return lattice, fence
