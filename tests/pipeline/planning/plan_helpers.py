"""Shared door builders for the planning tests."""

import numpy as np

from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import make_X_DH, parse_door_spec


def make_door(swing="ccw", face="+y", htype="lever", handle_height=1.0, door_height=2.1, yaw=0.3,
              origin=(1.0, 0.5)):
    X_WD = make_transform(rot_z(yaw), [origin[0], origin[1], 0.0])
    length = {"lever": 0.13, "knob": 0.0, "pull_bar": 0.35, "push_bar": 0.55}[htype]
    X_DH = make_X_DH(width=0.9, thickness=0.04, face=face, handle_type=htype, height=handle_height,
                     latch_offset=0.07 if htype != "pull_bar" else 0.1, standoff=0.06, length=length)
    handle = {"face": face, "type": htype, "X_DH": X_DH.tolist(), "radius": 0.012, "standoff": 0.06}
    if htype != "knob":
        handle["length"] = length
    return parse_door_spec({"name": "t", "width": 0.9, "height": door_height, "thickness": 0.04, "swing": swing,
                            "X_WD": X_WD.tolist(), "handles": [handle]})


def ring_of_walls_D(y_near: float, y_far: float, x_min: float = -0.6, x_max: float = 1.5, thickness: float = 0.1):
    """Four wall boxes (x_min, y_min, x_max, y_max) in D [m] closing a ring in front of the +y face."""
    t = thickness
    return ((x_min, y_near, x_max, y_near + t), (x_min, y_far - t, x_max, y_far),
            (x_min, y_near, x_min + t, y_far), (x_max - t, y_near, x_max, y_far))


def start_in_front(door, face, distance=1.8, heading=0.0):
    side = 1.0 if face == "+y" else -1.0
    p = door.X_WD @ np.array([0.45, side * distance, 0.0, 1.0])
    return np.array([p[0], p[1], heading])
