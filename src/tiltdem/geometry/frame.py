"""From the plane's frame (x across, y up the slope, z normal to the floor) to the world, and box corners."""

from __future__ import annotations

import math

import numpy as np


def to_world(points: np.ndarray, theta_deg: float) -> np.ndarray:
    """Plane frame -> world frame (z up, floor tilted by theta): rotation by theta about the x axis.
    Points (n, 3) [m]; velocities transform the same way."""
    th = math.radians(theta_deg)
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return np.column_stack([p[:, 0], c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]])


def box_corners(lo, hi) -> np.ndarray:
    """The 8 corners of an axis-aligned box, bottom face (z = lo) first, each face counter-clockwise
    (VTK hexahedron order)."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    return np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                     [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
