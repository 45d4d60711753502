"""Taking spheres out of the scene during the loop: an extracted sphere above its removal height,
a sphere that left the removal box (migrated). ``removed_reason`` holds one of the codes below."""

from __future__ import annotations

from numba import njit

from ..numerics import KERNEL

# removal reasons
KEPT, EXTRACTED, MIGRATED, REMOVED_BY_USER = 0, 1, 2, 3


@njit(inline="always", **KERNEL)
def removal_reason(x, y, z, remove_above, imposed, use_box, xmin, xmax, ymin, ymax):
    """Why an active sphere at (x, y, z) [m] leaves the scene now (scalars): EXTRACTED (above its
    removal height), MIGRATED (a free sphere outside the removal box, if ``use_box``), or KEPT."""
    if z > remove_above:
        return EXTRACTED
    if use_box and not imposed and (x < xmin or x > xmax or y < ymin or y > ymax):
        return MIGRATED
    return KEPT
