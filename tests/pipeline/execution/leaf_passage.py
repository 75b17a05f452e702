"""An independent computation of the angle at which an opened leaf leaves a passage of a given
width, for the tests of the trial's success angle and the plans' opening angles: the leaf is
rotated about its hinge and the gap measured as the distance from the latch jamb's edge to the
leaf's facing surface (its half thickness and the handle on that face included), solved for the
angle by bisection, without the planner's closed form (``passable_angle_rad``)."""

import numpy as np


def gap_m(door, angle_rad: float) -> float:
    """Distance [m] from the latch jamb's edge, (width, 0) in D, to the surface of the leaf opened
    by ``angle_rad`` that faces it (the leaf's face plus the standoff and radius of a handle on it)."""
    sign = 1.0 if door.swing == "ccw" else -1.0
    c, s = np.cos(sign * angle_rad), np.sin(sign * angle_rad)
    along = np.array([c, s])  # the leaf's mid-plane from the hinge, in D's x-y
    jamb = np.array([door.width, 0.0])
    normals = {"+y": np.array([-s, c]), "-y": np.array([s, -c])}  # the faces' outward normals, turned
    facing = max(normals, key=lambda face: float(normals[face] @ jamb))
    handle = door.handle_on(facing)
    protrusion = 0.0 if handle is None else (handle.standoff or 0.0) + (handle.radius or 0.0)
    distance_to_mid_plane = abs(along[0] * jamb[1] - along[1] * jamb[0])
    return float(distance_to_mid_plane - door.thickness / 2.0 - protrusion)


def passage_angle_rad(door, passage_m: float) -> float | None:
    """The smallest opening in [0, 90°] whose gap is ``passage_m`` [m] wide (None if none is)."""
    lo, hi = 0.0, np.pi / 2.0
    if gap_m(door, hi) < passage_m:
        return None
    for _ in range(200):  # the gap grows monotonically on [0, 90°]
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap_m(door, mid) < passage_m else (lo, mid)
    return hi
