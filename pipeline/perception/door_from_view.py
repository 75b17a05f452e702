"""The door as one look shows it, without a map entry: the door spec a planner needs (leaf width,
hinge side, handle type and place on the leaf) from a handle estimate made without a map.

A robot put in front of a door nobody mapped sees, in one RGB-D frame from a metre or so, the
handle (``detect_handle`` without a door: the grasp point, the leaf's face plane and the handle's
type from its cluster's shape, pipeline.perception.refine.handle.guess_handle_type) and the leaf's
face running out to its two vertical edges, beyond which lie the gap, the jamb and the casing.
Each edge is found as the latch edge is for a mapped door
(:func:`pipeline.perception.plane.leaf_edge.latch_edge_distance`), walked once each way along the
leaf on the bare strips above and below the handle. The latch edge is the nearer one: a lock's
backset is 60–70 mm (EN 12209 / ANSI A156.2), so a lever's grasp point lies 10–16 cm from it and
a knob's or pull bar's 6–12 cm, the hinge edge 60 cm or more away. (A lever's grip points toward
the hinge, but the no-map grip direction, "away from the neck", is not reliable enough to decide
the side: it came out reversed on the first lever tried. A push bar spans most of the leaf, and
the nearer edge is its latch's only when its grasp point is off the leaf's middle: the
survey measures it, and a bar near the middle can be given the wrong hinge.) Where one edge ran
out of the frame, ``look_along_W`` says which way to turn the camera before trying again.

What one look at handle height does not show is taken as standard and said so in the notes:
the leaf's height (:attr:`DoorFromViewConfig.height_m`, 2.04 m, the common EN 14351 / US 80"
leaf) and thickness (40 mm). The swing cannot be seen reliably from the face (hinge knuckles and
stop beads are a few millimetres of depth): it is a guess from the handle (push bars are fitted to
the side a door opens away from, pull bars mostly to the side it opens toward; levers and knobs
say nothing, and ``push_when_unknown`` decides), for the robot to settle by touch
(pipeline.execution.phases.probe).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.geometry.se3 import make_transform
from pipeline.io.door_spec import DoorSpec, make_X_DH, parse_door_spec
from pipeline.perception.estimate import HandleEstimate
from pipeline.perception.plane.leaf_edge import LeafEdgeConfig, latch_edge_distance

__all__ = ["DoorFromViewConfig", "DoorFromView", "door_from_view", "with_handle_seen", "swing_for", "grip_length_default"]

# the handle's grip length along its own x when its points do not show it [m] (the middle of the
# ranges fitted doors carry: levers 11-15 cm, pull bars 25-45 cm, push bars 45-65 cm)
_DEFAULT_LENGTH_M = {"lever": 0.13, "pull_bar": 0.35, "push_bar": 0.55, "knob": 0.0, "flush": 0.0}
# the lengths accepted from the handle's points [m]; outside, the default (a cluster cut by the box, or
# swollen by its mount)
_LENGTH_RANGE_M = {"lever": (0.08, 0.20), "pull_bar": (0.15, 0.60), "push_bar": (0.30, 0.95)}


@dataclass(frozen=True)
class DoorFromViewConfig:
    """search_m: how far along the leaf each edge is looked for from the grasp point [m] (the
    widest leaf less the nearest backset, with room to spare); width_range_m: (min, max) leaf
    widths accepted [m] (a leaf outside is a misread edge: a second door, a glass panel's frame);
    height_m: the leaf's height, not in view from handle height [m]; thickness_m: the leaf's
    thickness [m]; knob_radius_range_m: (min, max) [m] a knob's radius measured from its points
    is clipped to; bar_radius_m: a lever's or bar's grip radius [m] (too thin for a D435's depth
    to size); push_when_unknown: the swing guessed for a lever or knob (True: push); latch_max_m:
    a lone edge nearer the grasp point than this is taken as the latch's [m] (every handle but a
    push bar sits within 16 cm of it; the hinge edge lies a leaf's width less that away);
    standoff_range_m: (min, max) height of the grasp point over the face for a grip [m] (nearer
    is the face itself, a flush pull or a sign; further, not on this leaf); resume_m: leaf
    running on this far past an edge makes that edge a hole's (a vision panel's bead), not the
    leaf's [m] (a leaf's stiles are 10 cm or wider); edge: the edge walk's settings (its
    ``search_m`` replaced by this one's)."""

    search_m: float = 1.25
    width_range_m: tuple[float, float] = (0.60, 1.30)
    height_m: float = 2.04
    thickness_m: float = 0.040
    knob_radius_range_m: tuple[float, float] = (0.02, 0.04)
    bar_radius_m: float = 0.012
    push_when_unknown: bool = True
    latch_max_m: float = 0.30
    standoff_range_m: tuple[float, float] = (0.01, 0.15)
    resume_m: float = 0.04
    edge: LeafEdgeConfig = field(default_factory=LeafEdgeConfig)

    def __post_init__(self) -> None:
        lo, hi = self.width_range_m
        if not 0.0 < lo < hi:
            raise ValueError(f"width_range_m: need 0 < min < max, got {self.width_range_m}")
        if self.search_m <= 0.0 or self.height_m <= 0.0 or self.thickness_m <= 0.0:
            raise ValueError("search_m, height_m, thickness_m: must be positive")


@dataclass(frozen=True)
class DoorFromView:
    """door: the door as seen (None when it could not be made: ``reason`` says why); face: the
    robot's side in it ("+y" / "-y"); latch_distance_m, hinge_distance_m: from the grasp point's
    foot on the face to each edge along the leaf [m] (None: not measured); push_guessed: the
    swing the door was given, as a push from the robot's side; notes: what was assumed;
    look_along_W (3,): where only one edge was seen, the unit direction along the leaf in W in
    which the other was not (None otherwise)."""

    door: DoorSpec | None
    face: str
    reason: str = ""
    latch_distance_m: float | None = None
    hinge_distance_m: float | None = None
    push_guessed: bool | None = None
    notes: str = ""
    look_along_W: np.ndarray | None = None


def swing_for(face: str, push: bool) -> str:
    """The swing label ("cw" / "ccw" about D's +z) of a door that is a push (``push``) from ``face``."""
    return "ccw" if (face == "+y") != push else "cw"


def grip_length_default(handle_type: str) -> float:
    """The grip length [m] a handle of this type is given when its points do not show it (0 for a knob)."""
    return _DEFAULT_LENGTH_M.get(handle_type, 0.0)


def _horizontal(v: np.ndarray) -> np.ndarray:
    h = np.array([v[0], v[1], 0.0])
    n = float(np.linalg.norm(h))
    if n < 1e-6:
        raise ValueError("plane_W: the face is horizontal (a floor or a table, not a door leaf)")
    return h / n


def _extent_m(points_W: np.ndarray | None, axis_W: np.ndarray) -> float | None:
    """The points' (N, 3) [m] extent along ``axis_W`` (3,) [m]: their 5-95 % span over 0.9 (the
    tails are a noisy sensor's); None for fewer than 20 points."""
    if points_W is None or len(points_W) < 20:
        return None
    lo, hi = np.quantile(np.asarray(points_W, dtype=float) @ axis_W, [0.05, 0.95])
    return float(hi - lo) / 0.9


def _grip_length(handle_points_W: np.ndarray | None, x_W: np.ndarray, handle_type: str) -> float:
    """The grip's extent along its axis ``x_W`` (3,) from its points (N, 3) [m], or the type's
    default when there are too few or the span is implausible."""
    default = _DEFAULT_LENGTH_M.get(handle_type, 0.0)
    span = _extent_m(handle_points_W, x_W)
    if span is None or handle_type not in _LENGTH_RANGE_M:
        return default
    low, high = _LENGTH_RANGE_M[handle_type]
    return span if low <= span <= high else default


def door_from_view(estimate: HandleEstimate, points_W: np.ndarray, handle_points_W: np.ndarray | None = None,
                   config: DoorFromViewConfig = DoorFromViewConfig(), name: str = "seen") -> DoorFromView:
    """The door through a handle estimate made without a map (``estimate``: found, with its
    grasp pose, face plane and handle type), the depth cloud of its frame ``points_W`` (N, 3) [m]
    and, where given, the handle's own points ``handle_points_W`` (M, 3) [m] (its grip length).
    W's +z is up and its z = 0 the floor. ValueError on an estimate that found nothing or on
    malformed arrays; a door that cannot be made from the view is ``door=None`` with the reason.
    """
    if not estimate.found or estimate.X_WH is None or estimate.plane_W is None:
        raise ValueError("estimate: needs a found handle with its grasp pose and face plane")
    handle_type = estimate.handle_type or "lever"
    if handle_type == "flush":
        return DoorFromView(None, "", reason="a flush pull: no grip for the gripper")
    points_W = np.asarray(points_W, dtype=float)
    if points_W.ndim != 2 or points_W.shape[1] != 3:
        raise ValueError(f"points_W: expected shape (N, 3), got {points_W.shape}")
    X_WH = np.asarray(estimate.X_WH, dtype=float)
    plane = np.asarray(estimate.plane_W, dtype=float).reshape(4)
    plane = plane / float(np.linalg.norm(plane[:3]))
    if plane[:3] @ X_WH[:3, 2] < 0.0:  # the plane's normal toward the side the handle stands out to
        plane = -plane
    n_W = _horizontal(plane[:3])
    u_W = np.cross([0.0, 0.0, 1.0], n_W)  # along the leaf, level
    p_WH = X_WH[:3, 3]
    standoff = float(plane[:3] @ p_WH + plane[3])
    if not config.standoff_range_m[0] <= standoff <= config.standoff_range_m[1]:
        return DoorFromView(None, "", reason=f"the grasp point lies {standoff * 1e3:.0f} mm off the leaf's face: no "
                                             "grip stands off it there")
    clear = config.bar_radius_m + 0.01 if handle_type == "pull_bar" else 0.0
    edge_config = replace(config.edge, search_m=config.search_m)
    ends = {s: latch_edge_distance(points_W, plane, p_WH, s * u_W, edge_config, clear, config.resume_m)
            for s in (1.0, -1.0)}
    found = [s for s in (1.0, -1.0) if ends[s].found]
    if not found:
        return DoorFromView(None, "", reason=f"neither edge of the leaf was seen beside the handle ({ends[1.0].reason})")
    if len(found) == 1:
        seen = ends[found[0]]
        which = "latch" if seen.distance_m < config.latch_max_m else "hinge"
        other = "hinge" if which == "latch" else "latch"
        return DoorFromView(None, "", reason=f"only the {which} edge was seen ({seen.distance_m:.2f} m off), the "
                                             f"{other} edge not ({ends[-found[0]].reason})",
                            latch_distance_m=seen.distance_m if which == "latch" else None,
                            hinge_distance_m=seen.distance_m if which == "hinge" else None,
                            look_along_W=-found[0] * u_W)
    latch_sign = min(found, key=lambda s: ends[s].distance_m)
    latch, hinge = ends[latch_sign], ends[-latch_sign]
    width = float(latch.distance_m + hinge.distance_m)
    lo, hi = config.width_range_m
    if not lo <= width <= hi:
        return DoorFromView(None, "", reason=f"a leaf {width:.2f} m wide between the edges seen, outside "
                                             f"[{lo:.2f}, {hi:.2f}] m", latch_distance_m=latch.distance_m,
                            hinge_distance_m=hinge.distance_m)
    x_D = latch_sign * u_W
    z_D = np.array([0.0, 0.0, 1.0])
    y_D = np.cross(z_D, x_D)
    face = "+y" if n_W @ y_D > 0.0 else "-y"
    face_sign = 1.0 if face == "+y" else -1.0
    foot = p_WH - standoff * plane[:3]
    origin = foot - hinge.distance_m * x_D - face_sign * config.thickness_m / 2.0 * y_D
    origin[2] = 0.0
    X_WD = make_transform(np.column_stack([x_D, y_D, z_D]), origin)
    return _with_handle(X_WD, width, face, handle_type, p_WH, standoff, handle_points_W, config, name)


def with_handle_seen(view: DoorFromView, estimate: HandleEstimate, handle_points_W: np.ndarray | None = None,
                     config: DoorFromViewConfig = DoorFromViewConfig()) -> DoorFromView:
    """``view``'s leaf (its frame, width and face as the survey measured them) with the handle
    ``estimate`` found on it (its type, grasp point and, from ``handle_points_W`` (M, 3) [m], its
    grip): a closer look's reading of the handle; the grasp point's height over the leaf's face is
    checked as in :func:`door_from_view`. ValueError on a view with no door or an estimate that
    found nothing."""
    if view.door is None:
        raise ValueError("view: has no door to put the handle on")
    if not estimate.found or estimate.X_WH is None:
        raise ValueError("estimate: needs a found handle with its grasp pose")
    door, face_sign = view.door, 1.0 if view.face == "+y" else -1.0
    p_WH = np.asarray(estimate.X_WH, dtype=float)[:3, 3]
    p_D = np.linalg.inv(door.X_WD) @ np.append(p_WH, 1.0)
    standoff = float(face_sign * p_D[1] - door.thickness / 2.0)
    if not config.standoff_range_m[0] <= standoff <= config.standoff_range_m[1]:
        return replace(view, door=None, reason=f"the grasp point lies {standoff * 1e3:.0f} mm off the leaf's face: "
                                               "no grip stands off it there")
    return _with_handle(door.X_WD, door.width, view.face, estimate.handle_type or "lever", p_WH, standoff,
                        handle_points_W, config, door.name)


def _with_handle(X_WD: np.ndarray, width: float, face: str, handle_type: str, p_WH: np.ndarray, standoff: float,
                 handle_points_W: np.ndarray | None, config: DoorFromViewConfig, name: str) -> DoorFromView:
    """The door of leaf X_WD (4, 4), ``width`` [m], seen from ``face``, with a ``handle_type``
    handle gripped at p_WH (3,) [m], ``standoff`` [m] over the face."""
    x_D, z_D = X_WD[:3, 0], X_WD[:3, 2]
    p_D = np.linalg.inv(X_WD) @ np.append(p_WH, 1.0)
    latch_distance, hinge_distance = float(width - p_D[0]), float(p_D[0])
    x_grip = {"lever": -x_D, "pull_bar": z_D, "push_bar": x_D}.get(handle_type, x_D)
    length = _grip_length(handle_points_W, x_grip, handle_type)
    radius = config.bar_radius_m
    if handle_type == "knob":
        across = _extent_m(handle_points_W, x_D)
        radius = 0.03 if across is None else float(np.clip(across / 2.0, *config.knob_radius_range_m))
    # the grasp point is the grip's middle: the latch-side end (a lever's spindle, a bar's latch
    # end) lies half the grip's length nearer the latch edge than it
    half = length / 2.0 if handle_type in ("lever", "push_bar") else 0.0
    X_DH = make_X_DH(width=width, thickness=config.thickness_m, face=face, handle_type=handle_type,
                     height=float(p_WH[2]), latch_offset=latch_distance - half, standoff=standoff, length=length)
    push = {"push_bar": True, "pull_bar": False}.get(handle_type, config.push_when_unknown)
    handle = {"face": face, "type": handle_type, "X_DH": X_DH.tolist(), "radius": radius, "standoff": standoff}
    if handle_type != "knob":
        handle["length"] = length
    door = parse_door_spec({"name": name, "width": width, "height": config.height_m, "thickness": config.thickness_m,
                            "swing": swing_for(face, push), "X_WD": X_WD.tolist(), "handles": [handle]})
    notes = (f"{handle_type}, leaf {width:.3f} m wide (edges {latch_distance:.3f} m to the latch side, "
             f"{hinge_distance:.3f} m to the hinge side), height "
             f"{config.height_m:.2f} m and thickness {config.thickness_m * 1e3:.0f} mm assumed, a "
             f"{'push' if push else 'pull'} guessed")
    return DoorFromView(door, face, "", latch_distance, hinge_distance, push, notes)
