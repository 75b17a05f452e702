"""Build the synthetic sample map ``maps/office/`` from wall polylines.

A 15 m x 10 m office floor: an east-west corridor (y 4..6 m) between three rooms to the north
and three to the south, an emergency exit at the corridor's east end, cabinets and pillars that
a LiDAR 20 cm above the floor would see. Six doors cover both swings, both hinge sides and the
four handle types (lever, knob, pull_bar, push_bar).

    .venv/bin/python maps/make_office.py            # rewrites maps/office/
    .venv/bin/python maps/make_office.py --out DIR

Outputs: office.yaml + office.pgm (ROS map_server, 5 cm), walls.json (named polylines),
doors/<name>.json (contract door specs, X_WD on the map's wall openings).
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.geometry.se3 import make_transform, transform_points
from pipeline.io.door_spec import door_spec_to_dict, make_X_DH, parse_door_spec
from pipeline.io.ros_map import Wall, rasterise_walls, save_ros_map, save_walls

RESOLUTION_M = 0.05
ORIGIN_XYYAW = (-0.5, -0.5, 0.0)  # margin around the building [m, m, rad]
SIZE_M = (17.0, 11.0)  # 1.5 m east margin: the exit door swings outside
OUTER_T_M = 0.20  # exterior wall thickness
INNER_T_M = 0.10  # partition thickness
HINGE_GAP_M = 0.025  # jamb-to-leaf clearance each side; keeps openings on the 5 cm grid
CORRIDOR_SOUTH_Y, CORRIDOR_NORTH_Y = 4.0, 6.0


@dataclass(frozen=True)
class DoorPlan:
    """A doorway: wall line a->b, opening [s0, s0 + width + 2*gap] along it [m], which jamb holds the hinge."""

    name: str
    wall: str
    a: tuple[float, float]
    b: tuple[float, float]
    s0: float
    width: float
    hinge_at_start: bool  # hinge at the s0 jamb (leaf +x along a->b) or at the far jamb
    swing: str
    handles: tuple[tuple[str, str], ...]  # (face, type)
    thickness: float = 0.04
    height: float = 2.1

    @property
    def opening(self) -> tuple[float, float]:
        return self.s0, self.s0 + self.width + 2 * HINGE_GAP_M


# Hinge side and swing are chosen so that room doors open into their rooms and the exit opens out.
DOORS = (
    DoorPlan("office-n1", "corridor-north", (0.0, 6.0), (15.0, 6.0), 1.50, 0.90, True, "ccw",
             (("+y", "lever"), ("-y", "lever"))),
    DoorPlan("office-n2", "corridor-north", (0.0, 6.0), (15.0, 6.0), 7.00, 0.90, False, "cw",
             (("+y", "knob"), ("-y", "knob"))),
    DoorPlan("meeting-n3", "corridor-north", (0.0, 6.0), (15.0, 6.0), 11.50, 1.00, True, "ccw",
             (("+y", "pull_bar"), ("-y", "push_bar"))),
    DoorPlan("office-s1", "corridor-south", (0.0, 4.0), (15.0, 4.0), 2.50, 0.90, True, "cw",
             (("+y", "lever"), ("-y", "lever"))),
    DoorPlan("office-s2", "corridor-south", (0.0, 4.0), (15.0, 4.0), 6.00, 0.90, False, "ccw",
             (("+y", "lever"), ("-y", "knob"))),
    DoorPlan("exit-east", "outer-east", (15.0, 0.0), (15.0, 10.0), 4.50, 1.00, True, "cw",
             (("+y", "push_bar"), ("-y", "pull_bar"))),
)

# Handle placement [m]: grip-axis height, latch offset (backset), standoff, dims — typical hardware.
HANDLE_HARDWARE = {
    "lever": dict(height=1.00, latch_offset=0.06, standoff=0.06, length=0.13, radius=0.010),
    "knob": dict(height=0.95, latch_offset=0.06, standoff=0.055, radius=0.030),
    "pull_bar": dict(height=1.05, latch_offset=0.08, standoff=0.065, length=0.30, radius=0.0125),
    "push_bar": dict(height=1.00, latch_offset=0.08, standoff=0.07, length=0.70, radius=0.020),
}


def _unit(a, b) -> np.ndarray:
    d = np.subtract(b, a, dtype=float)
    return d / np.linalg.norm(d)


def wall_with_openings(name: str, a, b, openings: list[tuple[float, float]], thickness: float) -> list[Wall]:
    """Pieces of the straight wall a->b left between openings [(s0, s1)] (distances from a).

    Each piece stops half a thickness short of a jamb, since the rasteriser rounds wall ends.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    u, length = _unit(a, b), float(np.linalg.norm(b - a))
    cuts = [(-np.inf, 0.0)] + sorted(openings) + [(length, np.inf)]
    pieces = []
    for i, ((_, start), (end, _)) in enumerate(zip(cuts[:-1], cuts[1:])):
        start_trim = start + (thickness / 2 if i > 0 else 0.0)
        end_trim = end - (thickness / 2 if i < len(cuts) - 2 else 0.0)
        if end_trim - start_trim > 1e-6:
            pieces.append(Wall(f"{name}-{i}", np.array([a + u * start_trim, a + u * end_trim]), thickness))
    return pieces


def box(name: str, x0: float, y0: float, x1: float, y1: float) -> Wall:
    """A solid rectangle (cabinet, pillar, counter) [m]."""
    return Wall(name, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), 0.05, closed=True, filled=True)


def office_walls() -> list[Wall]:
    openings: dict[str, list[tuple[float, float]]] = {}
    for d in DOORS:
        openings.setdefault(d.wall, []).append(d.opening)
    walls = [
        Wall("outer-south", np.array([[0.0, 0.0], [15.0, 0.0]]), OUTER_T_M),
        Wall("outer-west", np.array([[0.0, 0.0], [0.0, 10.0]]), OUTER_T_M),
        Wall("outer-north", np.array([[0.0, 10.0], [15.0, 10.0]]), OUTER_T_M),
        *wall_with_openings("outer-east", (15.0, 0.0), (15.0, 10.0), openings.get("outer-east", []), OUTER_T_M),
        *wall_with_openings("corridor-north", (0.0, 6.0), (15.0, 6.0), openings["corridor-north"], INNER_T_M),
        *wall_with_openings("corridor-south", (0.0, 4.0), (15.0, 4.0), openings["corridor-south"], INNER_T_M),
        # Partitions between rooms (north rooms 0-5-10-15 m, south rooms 0-4.5-9-15 m).
        Wall("partition-n12", np.array([[5.0, 6.0], [5.0, 10.0]]), INNER_T_M),
        Wall("partition-n23", np.array([[10.0, 6.0], [10.0, 10.0]]), INNER_T_M),
        Wall("partition-s12", np.array([[4.5, 0.0], [4.5, 4.0]]), INNER_T_M),
        Wall("partition-s23", np.array([[9.0, 0.0], [9.0, 4.0]]), INNER_T_M),
        # A kitchenette counter in the south-east room, an L-shaped partition in the meeting room.
        box("kitchen-counter", 12.0, 0.1, 14.9, 0.7),
        box("kitchen-island", 12.5, 1.6, 14.0, 2.3),
        Wall("meeting-screen", np.array([[13.0, 9.9], [13.0, 8.2], [14.0, 8.2]]), 0.08),
        # Structural pillars in the corridor walls and cabinets along room walls.
        box("pillar-c1", 4.8, 3.8, 5.2, 4.2),
        box("pillar-c2", 9.8, 5.8, 10.2, 6.2),
        box("cabinet-n1", 0.2, 8.8, 0.7, 9.8),
        box("cabinet-n2", 5.6, 9.3, 7.4, 9.8),
        box("cabinet-n2b", 9.3, 6.6, 9.8, 7.8),
        box("cabinet-s1", 0.2, 0.2, 1.8, 0.7),
        box("cabinet-s2", 8.3, 1.0, 8.8, 3.0),
        box("desk-block-s2", 6.0, 0.8, 7.2, 1.6),
        box("shelf-s3", 9.3, 3.2, 11.0, 3.7),
    ]
    return walls


def door_X_WD(d: DoorPlan) -> np.ndarray:
    """Hinge axis on the floor at the hinge jamb (plus clearance), +x toward the latch jamb."""
    a = np.asarray(d.a, float)
    u = _unit(d.a, d.b)
    s0, s1 = d.opening
    if d.hinge_at_start:
        p, x_D = a + u * (s0 + HINGE_GAP_M), u
    else:
        p, x_D = a + u * (s1 - HINGE_GAP_M), -u
    x = np.array([x_D[0], x_D[1], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    return make_transform(np.column_stack([x, np.cross(z, x), z]), np.array([p[0], p[1], 0.0]))


def door_spec_dict(d: DoorPlan) -> dict:
    handles = []
    for face, handle_type in d.handles:
        hw = HANDLE_HARDWARE[handle_type]
        X_DH = make_X_DH(width=d.width, thickness=d.thickness, face=face, handle_type=handle_type,
                         height=hw["height"], latch_offset=hw["latch_offset"], standoff=hw["standoff"],
                         length=hw.get("length", 0.0))
        h = {"face": face, "type": handle_type, "X_DH": (X_DH.round(9) + 0.0).tolist(), "radius": hw["radius"],
             "standoff": hw["standoff"]}
        if "length" in hw:
            h["length"] = hw["length"]
        handles.append(h)
    return {"name": d.name, "width": d.width, "height": d.height, "thickness": d.thickness, "swing": d.swing,
            "X_WD": (door_X_WD(d).round(9) + 0.0).tolist(), "handles": handles}


def check_door_fits(occupancy_map, spec) -> None:
    """The closed leaf lies in free cells and its swing to 90 deg sweeps no wall; raise otherwise."""
    u = np.linspace(0.0, 1.0, 60)
    t = np.linspace(-spec.thickness / 2, spec.thickness / 2, 5)
    leaf_D = np.array([[x * spec.width, y, 0.0] for x in u for y in t])
    sign = 1.0 if spec.swing == "ccw" else -1.0
    for phi in np.deg2rad(np.arange(0.0, 90.1, 5.0)):
        c, s = np.cos(sign * phi), np.sin(sign * phi)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        # Skip the hinge knuckle (first 3 cm): it sits against the jamb by construction.
        pts_W = transform_points(spec.X_WD, leaf_D[leaf_D[:, 0] > 0.03] @ R.T)
        if occupancy_map.is_occupied_W(pts_W[:, :2]).any():
            raise ValueError(f"door {spec.name}: leaf hits a wall at {np.rad2deg(phi):.0f} deg")


def mark_outside_unknown(occupancy_map):
    """Like a SLAM map: nothing is known beyond the exterior walls, except the landing the exit opens onto."""
    rows, cols = np.indices(occupancy_map.occupancy.shape)
    p_W = occupancy_map.grid_to_world(np.column_stack([rows.ravel(), cols.ravel()]))
    half = OUTER_T_M / 2
    inside = (p_W[:, 0] > -half) & (p_W[:, 0] < 15.0 + half) & (p_W[:, 1] > -half) & (p_W[:, 1] < 10.0 + half)
    landing = (p_W[:, 0] >= 15.0) & (p_W[:, 1] >= 3.5) & (p_W[:, 1] <= 6.5)
    occupancy = occupancy_map.occupancy.copy()
    occupancy[~(inside | landing).reshape(occupancy.shape)] = -1.0
    return replace(occupancy_map, occupancy=occupancy)


def _json_compact_rows(data: dict) -> str:
    """Indented JSON with each innermost list (a matrix row, a point) on one line."""
    text = json.dumps(data, indent=2)
    return re.sub(r"\[([-0-9.e+,\s]+?)\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text)


def build(out: Path) -> None:
    walls = office_walls()
    occupancy_map = mark_outside_unknown(rasterise_walls(walls, RESOLUTION_M, np.array(ORIGIN_XYYAW), SIZE_M))
    out.mkdir(parents=True, exist_ok=True)
    (out / "doors").mkdir(exist_ok=True)
    save_ros_map(occupancy_map, out / "office.yaml", image_format="pgm")
    save_walls(walls, out / "walls.json")
    for d in DOORS:
        data = door_spec_dict(d)
        spec = parse_door_spec(data)
        check_door_fits(occupancy_map, spec)
        (out / "doors" / f"{d.name}.json").write_text(_json_compact_rows(door_spec_to_dict(spec)) + "\n")
    print(f"wrote {out}: {occupancy_map.width_cells}x{occupancy_map.height_cells} cells, "
          f"{len(walls)} walls, {len(DOORS)} doors")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "office")
    build(parser.parse_args().out)


if __name__ == "__main__":
    main()
