"""A mobile base's planar footprint: the rectangle (length along M's x, width along its y,
centred on M) at a base pose, for the planner's lanes and the trial referee alike."""

from __future__ import annotations

import numpy as np

__all__ = ["footprint_corners_W"]


def footprint_corners_W(base_xytheta: np.ndarray, footprint_m: tuple[float, float], grow_m: float = 0.0) -> np.ndarray:
    """(4, 2) corners [m] in W of the footprint (length, width) [m], grown by ``grow_m`` [m] on
    every side, at base pose (3,) [m, m, rad]; in order front-left, front-right, rear-right,
    rear-left."""
    x, y, th = (float(v) for v in np.asarray(base_xytheta, dtype=float))
    hl, hw = footprint_m[0] / 2.0 + grow_m, footprint_m[1] / 2.0 + grow_m
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    c, s = np.cos(th), np.sin(th)
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])
