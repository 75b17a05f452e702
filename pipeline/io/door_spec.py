"""Door spec: the a-priori door D in the map W and its handles H (see docs/conventions.md).

Door frame D: origin on the floor on the hinge axis, in the mid-plane of the closed leaf;
+x along the closed leaf from hinge edge to latch edge; +z up; +y = z x x.
The closed leaf occupies x in [0, width], y in [-thickness/2, +thickness/2], z in [0, height].
swing "ccw": the leaf opens by a positive rotation about D's +z (latch edge moves toward +y).

Handle frame H (grasp frame, one per face): origin at the grasp point, +z the outward normal of
its face, +x along the grip's long axis (lever: rotation axis -> free end; bar: along the bar,
upward if vertical; knob: D's +x; flush: along the recess's long side, upward if vertical, else
D's +x), +y = z x x. A flush handle (recessed pull, cabinet swing handle lying in the leaf) has its
grasp point at the centre of its opening on the face plane.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.geometry.se3 import make_transform, validate_transform

__all__ = [
    "HANDLE_TYPES",
    "PROTRUDING_TYPES",
    "FACES",
    "SWINGS",
    "HandleSpec",
    "DoorSpec",
    "make_X_DH",
    "parse_door_spec",
    "load_door_spec",
    "save_door_spec",
    "door_spec_to_dict",
    "MAX_WORLD_EXTENT_M",
]

HANDLE_TYPES = ("lever", "knob", "pull_bar", "push_bar", "flush")
# Handle types that stand off the leaf (a grip the gripper can close on): every type but flush.
PROTRUDING_TYPES = ("lever", "knob", "pull_bar", "push_bar")
FACES = ("+y", "-y")
SWINGS = ("cw", "ccw")

# The largest |x|, |y|, |z| [m] of any pose in the map frame W (doors, robots' base poses, plan starts):
# a site of 2 km × 2 km around its origin. A fixed bound rather than a map's own: a door may be given
# before its map, a map replaced by a larger scan, and a pose beyond this is a unit or sign mistake.
MAX_WORLD_EXTENT_M = 1000.0

# A door's hinge stands within this of vertical [deg] (the planner's leaf turns about W's z).
_MAX_HINGE_TILT_DEG = 10.0

# Plausible bounds [m]: real interior/exterior doors and handles; outside them a spec is a typo.
_DOOR_BOUNDS = {"width": (0.3, 3.0), "height": (1.0, 4.0), "thickness": (0.01, 0.2)}
_DIM_BOUNDS = {"length": (0.02, 2.0), "radius": (0.003, 0.08), "standoff": (0.01, 0.2)}
_REQUIRED_DIMS = {
    "lever": ("length", "radius", "standoff"),
    "knob": ("radius", "standoff"),
    "pull_bar": ("length", "radius", "standoff"),
    "push_bar": ("length", "radius", "standoff"),
    "flush": ("length", "radius"),  # the opening's long side and half its short side; no standoff
}


@dataclass(frozen=True)
class HandleSpec:
    """One handle on one face. X_DH (4, 4) is the grasp frame in D; dims in metres.

    length: grip length (lever neck-to-tip, bar length; flush: the opening's long side); radius:
    grip/knob radius (flush: half the opening's short side); standoff: distance from the door
    surface to the grip axis (knob: to the knob centre; flush: none, the grasp point is on the face).
    """

    face: str
    type: str
    X_DH: np.ndarray
    length: float | None = None
    radius: float | None = None
    standoff: float | None = None

    @property
    def normal_D(self) -> np.ndarray:
        """Outward face normal (3,) in D."""
        return np.array([0.0, 1.0, 0.0]) if self.face == "+y" else np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True)
class DoorSpec:
    """A door: dims [m], swing, pose X_WD (4, 4) in the map, handles."""

    name: str
    width: float
    height: float
    thickness: float
    swing: str
    X_WD: np.ndarray
    handles: tuple[HandleSpec, ...] = field(default_factory=tuple)

    def handle_on(self, face: str) -> HandleSpec | None:
        return next((h for h in self.handles if h.face == face), None)

    def with_pose(self, X_WD: np.ndarray) -> "DoorSpec":
        return replace(self, X_WD=np.asarray(X_WD, dtype=float))


def make_X_DH(
    *,
    width: float,
    thickness: float,
    face: str,
    handle_type: str,
    height: float,
    latch_offset: float,
    standoff: float,
    length: float = 0.0,
) -> np.ndarray:
    """Canonical grasp frame X_DH for a handle mounted ``latch_offset`` [m] from the latch edge.

    ``height`` [m] is the height of the grip axis (lever, knob centre, bar midpoint).
    Lever: spindle at x = width - latch_offset, grip pointing toward the hinge (-x_D); grasp point
    at the grip's midpoint. Pull bar: vertical, centred at ``height``. Push bar: horizontal, its
    latch end at latch_offset, running toward the hinge, grasp at its midpoint. Flush: vertical,
    its opening centred at ``height`` ``latch_offset`` from the latch edge, on the face
    (``standoff`` is ignored).
    """
    if face not in FACES:
        raise ValueError(f"face: must be one of {FACES}, got {face!r}")
    if handle_type not in HANDLE_TYPES:
        raise ValueError(f"type: must be one of {HANDLE_TYPES}, got {handle_type!r}")
    sign = 1.0 if face == "+y" else -1.0
    z_H = np.array([0.0, sign, 0.0])
    y_surface = sign * (thickness / 2.0 + standoff)
    x_spindle = width - latch_offset
    if handle_type == "lever":
        x_H = np.array([-1.0, 0.0, 0.0])
        p = np.array([x_spindle - length / 2.0, y_surface, height])
    elif handle_type == "knob":
        x_H = np.array([1.0, 0.0, 0.0])
        p = np.array([x_spindle, y_surface, height])
    elif handle_type == "pull_bar":
        x_H = np.array([0.0, 0.0, 1.0])
        p = np.array([x_spindle, y_surface, height])
    elif handle_type == "flush":
        x_H = np.array([0.0, 0.0, 1.0])
        p = np.array([x_spindle, sign * thickness / 2.0, height])
    else:  # push_bar
        x_H = np.array([1.0, 0.0, 0.0])
        p = np.array([x_spindle - length / 2.0, y_surface, height])
    y_H = np.cross(z_H, x_H)
    return make_transform(np.column_stack([x_H, y_H, z_H]), p)


def _number(d: dict, key: str, where: str, bounds: tuple[float, float] | None = None) -> float:
    if key not in d:
        raise ValueError(f"{where}{key}: missing")
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}{key}: expected a number in metres, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{where}{key}: must be finite")
    if bounds is not None and not bounds[0] <= value <= bounds[1]:
        raise ValueError(f"{where}{key}: {value} m outside the plausible range [{bounds[0]}, {bounds[1]}] m")
    return value


def parse_door_spec(data: Any) -> DoorSpec:
    """Validate a door-spec dict (parsed JSON) into a :class:`DoorSpec`; ValueError names the field."""
    if not isinstance(data, dict):
        raise ValueError(f"door spec: expected a JSON object, got {type(data).__name__}")
    name = data.get("name", "door")
    if not isinstance(name, str) or not name.strip():
        raise ValueError("name: expected a non-empty string")
    width = _number(data, "width", "", _DOOR_BOUNDS["width"])
    height = _number(data, "height", "", _DOOR_BOUNDS["height"])
    thickness = _number(data, "thickness", "", _DOOR_BOUNDS["thickness"])
    swing = data.get("swing")
    if swing not in SWINGS:
        raise ValueError(f"swing: must be one of {SWINGS}, got {swing!r}")
    if "X_WD" not in data:
        raise ValueError("X_WD: missing")
    X_WD = validate_transform(data["X_WD"], "X_WD", max_translation_m=MAX_WORLD_EXTENT_M)
    if X_WD[2, 2] < np.cos(np.deg2rad(_MAX_HINGE_TILT_DEG)):
        raise ValueError(f"X_WD: the hinge axis (D's +z) is {np.rad2deg(np.arccos(np.clip(X_WD[2, 2], -1, 1))):.0f}° "
                         f"from vertical; a door stands (at most {_MAX_HINGE_TILT_DEG:g}°)")
    raw_handles = data.get("handles", [])
    if not isinstance(raw_handles, list):
        raise ValueError("handles: expected a list")
    handles = []
    seen_faces = set()
    for i, h in enumerate(raw_handles):
        where = f"handles[{i}]."
        if not isinstance(h, dict):
            raise ValueError(f"handles[{i}]: expected an object")
        face = h.get("face")
        if face not in FACES:
            raise ValueError(f"{where}face: must be one of {FACES}, got {face!r}")
        if face in seen_faces:
            raise ValueError(f"{where}face: a handle on face {face} is already given")
        seen_faces.add(face)
        htype = h.get("type")
        if htype not in HANDLE_TYPES:
            raise ValueError(f"{where}type: must be one of {HANDLE_TYPES}, got {htype!r}")
        if "X_DH" not in h:
            raise ValueError(f"{where}X_DH: missing")
        X_DH = validate_transform(h["X_DH"], f"{where}X_DH")
        dims = {k: _number(h, k, where, _DIM_BOUNDS[k]) for k in _REQUIRED_DIMS[htype]}
        if htype == "flush" and h.get("standoff") not in (None, 0, 0.0):
            raise ValueError(f"{where}standoff: a flush handle lies in the leaf plane (its grasp point is on the "
                             f"face); give no standoff, got {h.get('standoff')!r}")
        p = X_DH[:3, 3]
        if not (-0.05 <= p[0] <= width + 0.05 and 0.0 <= p[2] <= height):
            raise ValueError(f"{where}X_DH: grasp point {np.round(p, 3).tolist()} lies outside the door leaf")
        if htype == "flush":
            if np.sign(p[1]) != (1.0 if face == "+y" else -1.0) or abs(abs(p[1]) - thickness / 2.0) > 0.002:
                raise ValueError(f"{where}X_DH: a flush handle's grasp point lies on face {face} "
                                 f"(y = {'+' if face == '+y' else '-'}{thickness / 2:.3f} m), got y={p[1]:.3f} m")
        elif np.sign(p[1]) != (1.0 if face == "+y" else -1.0) or abs(p[1]) < thickness / 2.0:
            raise ValueError(f"{where}X_DH: grasp point y={p[1]:.3f} m is not in front of face {face}")
        z_expected = np.array([0.0, 1.0 if face == "+y" else -1.0, 0.0])
        if float(X_DH[:3, 2] @ z_expected) < np.cos(np.deg2rad(20)):
            raise ValueError(f"{where}X_DH: +z must be the outward normal of face {face}")
        handles.append(HandleSpec(face=face, type=htype, X_DH=X_DH, **dims))
    return DoorSpec(name=name, width=width, height=height, thickness=thickness, swing=swing, X_WD=X_WD,
                    handles=tuple(handles))


def door_spec_to_dict(door: DoorSpec) -> dict:
    handles = []
    for h in door.handles:
        d = {"face": h.face, "type": h.type, "X_DH": np.asarray(h.X_DH).tolist()}
        for k in ("length", "radius", "standoff"):
            if getattr(h, k) is not None:
                d[k] = getattr(h, k)
        handles.append(d)
    return {"name": door.name, "width": door.width, "height": door.height, "thickness": door.thickness,
            "swing": door.swing, "X_WD": np.asarray(door.X_WD).tolist(), "handles": handles}


def load_door_spec(path: str | Path) -> DoorSpec:
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"door spec {path}: invalid JSON ({exc})") from None
    except OSError as exc:
        raise ValueError(f"door spec {path}: cannot be read ({exc.strerror or exc})") from None
    return parse_door_spec(data)


def save_door_spec(path: str | Path, door: DoorSpec) -> None:
    Path(path).write_text(json.dumps(door_spec_to_dict(door), indent=2))
