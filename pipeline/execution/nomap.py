"""``--modes nomap`` (issue 29): the robot is put in front of a door it has no map entry for; it
looks, builds the door it needs from what it saw, goes closer, looks again, plans and opens,
finding the swing by touch.

What the robot has: the occupancy grid of the walls around it (what its 2D LiDARs show; the
doorway is a gap in it), its localiser, the shipped no-map detector and its own body. What it
does not have: any door spec, so nothing of the leaf's width, hinge side, handle type, height or
swing. The steps (:class:`NoMapPerception`, called by the executor where a mapped run looks):

1. **survey**: a capture from where it was put, the wrist camera turned in place toward handle
   height (1.0–1.3 m from the leaf: both of its edges in the 70° colour field), searched by the
   no-map detector; an estimate under :attr:`NoMapConfig.min_confidence` or outside the heights
   handles are fitted at is not acted on, and the camera turns 25° left, then right, and looks
   again;
2. **the door from the view** (pipeline.perception.door_from_view): width and hinge side from
   the leaf's two edges, the handle's type and place, the swing guessed from the handle;
3. **closer**: a look approach on that door (the standoff in front of the handle that a mapped
   run uses when its map gives no plan); a survey's "lever" read again from there; then the
   mapped run's own look, leaf-edge correction and whole-opening plan
   (:class:`pipeline.execution.trial_perception.TrialPerception`) with that door as the map; the
   executor's swing probe (on under ``auto`` in this mode) settles the swing.

Where the robot is put is the experimenter's choice, not the robot's knowledge
(:func:`place_in_front`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.geometry.camera import deproject_pixels
from pipeline.geometry.footprint import footprint_corners_W
from pipeline.geometry.se3 import make_transform
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.execution.perceive import look_configuration
from pipeline.execution.trial_perception import TrialPerception
from pipeline.perception.door_from_view import (DoorFromView, DoorFromViewConfig, door_from_view, grip_length_default,
                                               with_handle_seen)
from pipeline.perception.estimate import HandleEstimate
from pipeline.perception.plane.leaf_edge import capture_points_W
from pipeline.planning.look_approach import plan_look_approach, plan_stand_still
from pipeline.planning.world import CollisionChecker, PlanningWorld

__all__ = ["NoMapConfig", "place_in_front", "handle_points_W", "survey_doubt", "NoMapPerception", "seen_door_report"]


@dataclass(frozen=True)
class NoMapConfig:
    """Where the robot is put and how sure it must be. distance_m: (min, max) distance of the base's
    centre from the leaf's face [m]; lateral_m: the largest offset of the base along the leaf from
    the leaf's middle [m]; heading_rad: the largest heading error from facing the leaf [rad];
    fallback_distances_m: distances tried in turn when no draw leaves the footprint clear of the
    walls and furniture [m]; grow_m: the footprint's clearance from them [m]; min_confidence: the
    no-map ranking's calibrated probability [0, 1] below which a survey estimate is not acted on
    (pipeline.perception.boxes.rank); survey_ahead_m, survey_height_m: the survey's camera is
    turned, where it stands, toward the point this far ahead of it and this high [m] (where door
    handles are: 0.9-1.1 m, EN 12217 / ADA 34-48 in); survey_side_rad: where that view shows no
    door, the camera is turned this far to the left, then to the right, and looks again [rad];
    handle_height_m: (min, max) height of a grasp point acted on [m] (handles are fitted 0.8-1.2 m
    up: EN 12217, ADA 34-48 in, with a pull bar's middle a little higher); turn_aim_m: where one of the leaf's edges ran out of the
    survey's frame, the camera is turned toward the leaf this far along it from the handle [m];
    retype_confidence [0, 1], retype_agreement_m [m]: the close look's no-map reading of the
    handle's type replaces the survey's when it is at least this sure and lies this near the
    survey's handle (plus half the new type's usual grip length); approach_room_m: the look
    approach's stance keeps this much more than the planner's base clearance from the walls [m]
    (the opening is planned from where the base arrives); retype_from: the survey's
    readings that the close look may overrule: "lever" is what the shape test says when neither
    a round footprint (a knob) nor a span over 20 cm (a bar) showed, as a bar cut short by its box
    from a metre away does; a knob or bar reading is positive evidence, and from close the
    casing 6-8 cm beside a knob, proud of the leaf, joins its cluster as a vertical bar would;
    view: the door-from-view settings; seed: mixed into the placement's draw."""

    distance_m: tuple[float, float] = (1.30, 1.60)
    lateral_m: float = 0.10
    heading_rad: float = float(np.deg2rad(5.0))
    fallback_distances_m: tuple[float, ...] = (1.2, 1.1, 1.0, 0.9, 0.8, 1.7)
    grow_m: float = 0.05
    min_confidence: float = 0.3
    survey_ahead_m: float = 0.9
    survey_height_m: float = 1.0
    survey_side_rad: float = float(np.deg2rad(25.0))
    handle_height_m: tuple[float, float] = (0.80, 1.30)
    turn_aim_m: float = 0.55
    approach_room_m: float = 0.03
    retype_confidence: float = 0.5
    retype_from: tuple[str, ...] = ("lever",)
    retype_agreement_m: float = 0.08
    view: DoorFromViewConfig = DoorFromViewConfig()
    seed: int = 0


def _footprint_free(occupancy: OccupancyMap, base: np.ndarray, footprint_m: tuple[float, float], grow_m: float) -> bool:
    corners = footprint_corners_W(base, footprint_m, grow_m)
    s, t = np.meshgrid(np.linspace(0.0, 1.0, 9), np.linspace(0.0, 1.0, 9))
    a, b, d = corners[0], corners[1], corners[3]
    pts = a + s.reshape(-1, 1) * (b - a) + t.reshape(-1, 1) * (d - a)
    return not bool(np.any(occupancy.is_occupied_W(pts, outside=True)))


def place_in_front(door: DoorSpec, face: str, occupancy: OccupancyMap, footprint_m: tuple[float, float],
                   rng: np.random.Generator, config: NoMapConfig = NoMapConfig(), clear=None) -> np.ndarray:
    """Where the experimenter puts the robot: base pose (3,) [m, m, rad] facing the leaf on
    ``face`` from ``config.distance_m`` away, near the leaf's middle, its footprint clear of
    ``occupancy`` and, where given, ``clear(base) -> bool`` true of it (the trial asks the
    planner's collision checker, which sees the robot's own shape, not a rectangle);
    ValueError when no tried pose is."""
    if face not in ("+y", "-y"):
        raise ValueError(f"face: must be '+y' or '-y', got {face!r}")
    side = 1.0 if face == "+y" else -1.0
    heading_D = -side * np.pi / 2.0  # facing the leaf: along -y_D from +y
    yaw_WD = float(np.arctan2(door.X_WD[1, 0], door.X_WD[0, 0]))

    def pose(distance: float, lateral: float, dheading: float) -> np.ndarray:
        p = door.X_WD @ np.array([door.width / 2.0 + lateral, side * distance, 0.0, 1.0])
        return np.array([p[0], p[1], float(np.angle(np.exp(1j * (yaw_WD + heading_D + dheading))))])

    draws = [(rng.uniform(*config.distance_m), rng.uniform(-config.lateral_m, config.lateral_m),
              rng.uniform(-config.heading_rad, config.heading_rad)) for _ in range(8)]
    tries = draws + [(d, 0.0, 0.0) for d in config.fallback_distances_m]
    for distance, lateral, dheading in tries:
        base = pose(float(distance), float(lateral), float(dheading))
        if _footprint_free(occupancy, base, footprint_m, config.grow_m) and (clear is None or clear(base)):
            return base
    raise ValueError(f"placement: no pose {min(d for d, _, _ in tries):.2f}-{max(d for d, _, _ in tries):.2f} m "
                     f"in front of door {door.name!r} leaves the base clear of the walls")


def handle_points_W(capture: Capture, estimate: HandleEstimate) -> np.ndarray | None:
    """The handle cluster's points (N, 3) [m] in W from the estimate's pixels in its frame (None
    when it has none)."""
    if estimate.cluster_uv is None or estimate.frame_index is None or not len(estimate.cluster_uv):
        return None
    i = int(estimate.frame_index)
    points_C = deproject_pixels(estimate.cluster_uv, capture.depth_m(i), capture.intrinsics)
    X_WC = capture.camera_pose(i)
    return points_C @ X_WC[:3, :3].T + X_WC[:3, 3]


def survey_doubt(est: HandleEstimate, config: NoMapConfig = NoMapConfig()) -> str:
    """Why a survey estimate is not acted on ("" when it is): nothing found, a confidence under
    ``min_confidence``, or a grasp point outside ``handle_height_m`` (a kick plate's edge, a sign)."""
    if not est.found:
        return f"no handle ({est.reason})"
    if est.confidence is not None and est.confidence < config.min_confidence:
        return f"a handle only with confidence {est.confidence:.2f} (< {config.min_confidence:.2f})"
    lo, hi = config.handle_height_m
    if not lo <= float(est.p_WH[2]) <= hi:
        return f"what was found is {est.p_WH[2]:.2f} m high, outside the {lo:.2f}-{hi:.2f} m handles are fitted at"
    return ""


def seen_door_report(view: DoorFromView | None, truth: DoorSpec, truth_face: str, push_truth: bool) -> dict:
    """The no-map door against the true one, for the trial's line: width error [mm], whether the
    hinge side, the handle type and the guessed swing were right; ``{"made": False, "reason"}``
    where no door was made, {} where the survey never got that far."""
    if view is None:
        return {}
    if view.door is None:
        return {"made": False, "reason": view.reason}
    handle, true_handle = view.door.handles[0], truth.handle_on(truth_face)
    # the hinge side is right when both doors' hinge edges lie at the same end of the doorway
    hinge_seen, hinge_true = view.door.X_WD[:2, 3], truth.X_WD[:2, 3]
    latch_true = (truth.X_WD @ np.array([truth.width, 0.0, 0.0, 1.0]))[:2]
    hinge_right = bool(np.linalg.norm(hinge_seen - hinge_true) < np.linalg.norm(hinge_seen - latch_true))
    return {"made": True, "width_error_mm": round((view.door.width - truth.width) * 1e3, 1),
            "hinge_right": hinge_right,
            "handle_type": handle.type, "handle_type_right": handle.type == true_handle.type,
            "push_guessed": view.push_guessed, "swing_guess_right": view.push_guessed == push_truth}


class NoMapPerception(TrialPerception):
    """The mapped run's look–detect–replan step preceded by the survey and the door built from
    it (module doc); ``view`` keeps what the survey made of the door."""

    def __init__(self, *args, nomap: NoMapConfig = NoMapConfig(), **kwargs):
        super().__init__(*args, **kwargs)
        self.nomap = nomap
        self.view: DoorFromView | None = None

    def __call__(self, ex) -> None:
        # level with the handles (the arm drove with the camera looking straight ahead at 1.3 m),
        # ahead, then to either side: a handle sits 30-45 cm off its leaf's middle, at the frame's
        # edge from a metre away
        p_camera = ex.believed_camera()[:3, 3]
        why = []
        for yaw in (0.0, *(s * self.nomap.survey_side_rad for s in (1.0, -1.0))):
            heading = ex.base_est[2] + yaw
            ahead = p_camera + self.nomap.survey_ahead_m * np.array([np.cos(heading), np.sin(heading), 0.0])
            ahead[2] = self.nomap.survey_height_m
            self._look_toward(ex, ahead)
            est = self._look(ex, None, "survey")
            doubt = survey_doubt(est, self.nomap)
            view = None if doubt else self._door_of(ex, est)
            if view is not None and view.door is not None:
                break
            why.append(doubt or f"the door could not be made from the view: {view.reason}")
            ex.record.event(ex.time_s, f"survey {np.rad2deg(yaw):+.0f}°: {why[-1]}")
        else:
            ex.abort("no plan: no map entry, and no door seen from where the robot was put (" + "; ".join(why) + ")",
                     "plan")
        ex.record.event(ex.time_s, f"survey: the door as seen: {view.notes}")
        self.prior, self.face = view.door, view.face
        self.map_refusal = "no map entry"
        # the standoff kept further from the walls than the planner's clearance: the whole opening is
        # planned from where the base ends up, which the base's tracking leaves a centimetre or two off
        roomy = replace(self.config.plan, base_clearance_m=self.config.plan.base_clearance_m + self.nomap.approach_room_m)
        approach = plan_look_approach(view.door, view.face, self.robot, self.case.occupancy, ex.base_est,
                                      ex.read_q(), roomy)
        if approach.ok:  # closer, to the standoff a mapped run looks from
            ex.replace_plan(approach, view.door)
            ex.follow(ex.end_of("approach") or 0.0)
            ex.hold(ex.config.arrive_settle_s, "approach")
        else:
            ex.record.event(ex.time_s, f"survey: no approach to look closer ({approach.reason}); looking from here")
            ex.replace_plan(plan_stand_still(self.robot, ex.base_est, ex.read_q(), self.config.plan, view.face), view.door)
        retyped = self._read_type_closer(ex, view)
        if retyped is not view:
            self.view = view = retyped
            self.prior = view.door
            ex.replace_plan(ex.plan, view.door)
        super().__call__(ex)

    def _read_type_closer(self, ex, view: DoorFromView) -> DoorFromView:
        """The handle's type read again without a map from the look pose in front of it (the
        grip three times the pixels it had in the survey), where the survey's reading is one of
        ``retype_from``: the survey's leaf with that handle (:func:`with_handle_seen`) when the
        close estimate lies within ``retype_agreement_m`` (plus half its type's usual grip) of the
        door's handle with a confidence of at least ``retype_confidence``; else ``view`` itself."""
        c, handle = self.config.perception, view.door.handle_on(view.face)
        if handle.type not in self.nomap.retype_from:
            return view
        X_WH = view.door.X_WD @ handle.X_DH
        checker = CollisionChecker(self.robot, PlanningWorld(view.door, self.case.occupancy, ex.base_est[:2]), margin_m=0.01)
        look = look_configuration(self.robot, X_WH, ex.base_est, ex.read_q(), checker, c)
        if look is None:
            return view
        ex.joint_move(look[0], "observe")
        ex.hold(c.settle_s, "observe")
        close = self._look(ex, None, "type")
        if not close.found or close.handle_type == handle.type or (close.confidence or 0.0) < self.nomap.retype_confidence:
            return view
        # a bar's grasp point is its middle, which a survey that saw one end of it missed by up to
        # half the bar: the close reading may lie that much further off and still be the same grip
        reach = self.nomap.retype_agreement_m + 0.5 * grip_length_default(close.handle_type)
        if np.linalg.norm(np.asarray(close.p_WH) - X_WH[:3, 3]) > reach:
            return view
        # the leaf as the survey measured it, the handle as read from here
        retyped = with_handle_seen(view, close, handle_points_W(self.capture, close), self.nomap.view)
        if retyped.door is None:
            return view
        ex.record.event(ex.time_s, f"survey: the close look reads a {close.handle_type} where the survey read a "
                                   f"{handle.type}: {retyped.notes}")
        return retyped

    def _door_of(self, ex, est: HandleEstimate) -> DoorFromView:
        """The door through a survey estimate, with the camera turned along the leaf once where
        an edge ran out of the frame (both clouds walked together); ``self.view`` keeps it."""
        stride = self.nomap.view.edge.stride_px
        points, grip = capture_points_W(self.capture, est.frame_index, stride), handle_points_W(self.capture, est)
        self.view = view = door_from_view(est, points, grip, self.nomap.view)
        along = view.look_along_W
        if view.door is None and along is not None and self._look_toward(ex, est.p_WH + self.nomap.turn_aim_m * along):
            ex.record.event(ex.time_s, f"survey: {view.reason}; turned the camera along the leaf")
            turned = self.capture_now(ex)
            points = np.vstack([points, capture_points_W(turned, 0, stride)])
            self.view = view = door_from_view(est, points, grip, self.nomap.view)
        return view

    def _look_toward(self, ex, aim: np.ndarray) -> bool:
        """Turn the camera where it stands toward the point ``aim`` (3,) [m] in W; False when no
        such pose is reachable within the joint margins. (No collision check: there is no door to
        check against yet, and the camera only turns in place, a metre from the leaf.)"""
        p_camera = ex.believed_camera()[:3, 3]
        back = np.array([p_camera[0] - aim[0], p_camera[1] - aim[1], 0.0])
        distance = float(np.linalg.norm(back))
        if distance < 0.3:
            return False
        z = back / distance
        x = np.cross([0.0, 0.0, 1.0], z)
        X_aim = make_transform(np.column_stack([x, np.cross(z, x), z]), aim)
        c = replace(self.config.perception, look_distances_m=(distance,), look_heights_m=(float(p_camera[2] - aim[2]),))
        look = look_configuration(self.robot, X_aim, ex.base_est, ex.read_q(), None, c)
        if look is None:
            return False
        ex.joint_move(look[0], "observe")
        ex.hold(self.config.perception.settle_s, "observe")
        return True
