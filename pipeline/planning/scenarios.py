"""Randomised door-opening problems for the planner benchmark and tests.

A case is a door in a straight wall (10 cm thick, doorway = leaf + 2.5 cm per side, as in the
sample office map) inside a square room, the robot somewhere in front of the chosen face with a
random heading, and, in some cases, a box obstacle between the robot and the door that the base
approach must go around. Every (swing, face, handle type) combination comes in turn; the door's
size, the handle's height, offset and dimensions and the door's heading in W are drawn.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.se3 import invert, make_transform, rot_z
from pipeline.io.door_spec import DoorSpec, make_X_DH, parse_door_spec
from pipeline.io.ros_map import OccupancyMap, make_occupancy_map

__all__ = ["PlanCase", "COMBINATIONS", "make_case", "door_in_wall_map"]

COMBINATIONS = tuple(itertools.product(("ccw", "cw"), ("+y", "-y"), ("lever", "knob", "pull_bar", "push_bar")))


@dataclass(frozen=True)
class PlanCase:
    """door, occupancy map, face to open from, base start (3,) [m, m, rad], combination label."""

    door: DoorSpec
    occupancy: OccupancyMap
    face: str
    base_start_xytheta: np.ndarray
    label: str
    obstacle: bool


def door_in_wall_map(X_WD: np.ndarray, width: float, room_half_m: float = 4.0, wall_thickness_m: float = 0.10,
                     clearance_m: float = 0.025, resolution_m: float = 0.05,
                     boxes_D: tuple[tuple[float, float, float, float], ...] = ()) -> OccupancyMap:
    """A square room (side 2 · room_half_m) around the door, split by the door's wall.

    boxes_D: extra obstacles (x_min, y_min, x_max, y_max) in D [m]."""
    centre_W = (X_WD @ np.array([width / 2.0, 0.0, 0.0, 1.0]))[:2]
    half = room_half_m + 1.0
    n = int(np.ceil(2 * half / resolution_m))
    origin = centre_W - half
    cols = origin[0] + (np.arange(n) + 0.5) * resolution_m
    rows = origin[1] + (n - 1 - np.arange(n) + 0.5) * resolution_m
    gx, gy = np.meshgrid(cols, rows)
    X_DW = invert(X_WD)
    xd = X_DW[0, 0] * gx + X_DW[0, 1] * gy + X_DW[0, 3]
    yd = X_DW[1, 0] * gx + X_DW[1, 1] * gy + X_DW[1, 3]
    u, v = xd - width / 2.0, yd
    room = np.maximum(np.abs(u), np.abs(v)) <= room_half_m
    outer = (np.maximum(np.abs(u), np.abs(v)) > room_half_m - wall_thickness_m) & (
        np.maximum(np.abs(u), np.abs(v)) <= room_half_m + wall_thickness_m)
    wall = (np.abs(yd) <= wall_thickness_m / 2.0) & ((xd < -clearance_m) | (xd > width + clearance_m))
    occ = np.where(room, 0.0, -1.0)
    occ[outer | (wall & room)] = 1.0
    for x0, y0, x1, y1 in boxes_D:
        occ[(xd >= x0) & (xd <= x1) & (yd >= y0) & (yd <= y1)] = 1.0
    return make_occupancy_map(occ, resolution_m, (origin[0], origin[1], 0.0))


def make_case(seed: int, combination: tuple[str, str, str] | None = None) -> PlanCase:
    """The seed-th random case; ``combination`` (swing, face, type) defaults to the seed's turn."""
    rng = np.random.default_rng(seed)
    swing, face, htype = combination or COMBINATIONS[seed % len(COMBINATIONS)]
    width = float(rng.uniform(0.80, 1.00))
    height = float(rng.uniform(2.0, 2.2))
    thickness = float(rng.uniform(0.035, 0.05))
    yaw = float(rng.uniform(-np.pi, np.pi))
    X_WD = make_transform(rot_z(yaw), [rng.uniform(-2, 2), rng.uniform(-2, 2), 0.0])
    standoff = float(rng.uniform(0.05, 0.07))
    length = {"lever": rng.uniform(0.11, 0.15), "knob": 0.0, "pull_bar": rng.uniform(0.25, 0.45),
              "push_bar": rng.uniform(0.45, 0.65)}[htype]
    grip_height = float(rng.uniform(0.95, 1.1) if htype != "pull_bar" else rng.uniform(1.0, 1.15))
    latch_offset = float(rng.uniform(0.06, 0.08)) if htype != "push_bar" else float(rng.uniform(0.06, 0.1))
    if htype == "pull_bar":
        latch_offset = float(rng.uniform(0.08, 0.12))
    X_DH = make_X_DH(width=width, thickness=thickness, face=face, handle_type=htype, height=grip_height,
                     latch_offset=latch_offset, standoff=standoff, length=float(length))
    handle = {"face": face, "type": htype, "X_DH": X_DH.tolist(), "radius": 0.03 if htype == "knob" else 0.012,
              "standoff": standoff}
    if htype != "knob":
        handle["length"] = float(length)
    door = parse_door_spec({"name": f"bench-{seed}", "width": width, "height": height, "thickness": thickness,
                            "swing": swing, "X_WD": X_WD.tolist(), "handles": [handle]})
    side = 1.0 if face == "+y" else -1.0
    obstacle = bool(rng.random() < 0.3)
    x_D = float(rng.uniform(-0.8, width + 0.8))
    boxes = ()
    if obstacle:  # a cabinet between the robot and the door, clear of both the start and the door
        distance = float(rng.uniform(2.4, 3.0))
        yc = side * 1.6
        xc = float(np.clip(x_D, 0.0, width)) + float(rng.uniform(-0.2, 0.2))
        boxes = ((xc - 0.3, yc - 0.2, xc + 0.3, yc + 0.2),)
    else:
        distance = float(rng.uniform(1.3, 2.8))
    occupancy = door_in_wall_map(X_WD, width, boxes_D=boxes)
    p_W = X_WD @ np.array([x_D, side * distance, 0.0, 1.0])
    base = np.array([p_W[0], p_W[1], float(rng.uniform(-np.pi, np.pi))])
    return PlanCase(door=door, occupancy=occupancy, face=face, base_start_xytheta=base,
                    label=f"{swing}/{face}/{htype}", obstacle=obstacle)
