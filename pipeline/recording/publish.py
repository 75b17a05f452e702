"""What each doorkit item puts on which topic, for any sink with ``publish(topic, message, t_ns)``: an MCAP
file (pipeline.recording.writer.Recording) or the live Foxglove server (app.services.foxglove_live), so a
recording and the live view carry the same topics, frames and shapes."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from pipeline.geometry.camera import deproject_depth
from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec, door_spec_to_dict
from pipeline.recording import messages as msg
from pipeline.recording.messages import FRAMES

__all__ = ["Sink", "note", "door", "capture_frame", "trial_frame", "estimate", "plan_overview", "plan",
           "robot_series", "frame_cloud"]


class Sink(Protocol):
    def publish(self, topic: str, message, t_ns: int) -> None: ...


def note(sink: Sink, level: str, text: str, t_ns: int, name: str = "doorkit") -> None:
    """A foxglove.Log line on /log (refusals, failures, notes)."""
    sink.publish("/log", msg.log_message(level, text, name, t_ns), t_ns)


def door(sink: Sink, door_spec: DoorSpec, t_ns: int) -> None:
    """The door's frames (door in map, the closed leaf, each handle) on /tf_static, its entities on
    /door/scene and its spec as JSON on /door/spec."""
    transforms = [msg.frame_transform(FRAMES["W"], FRAMES["D"], door_spec.X_WD, t_ns),
                  msg.frame_transform(FRAMES["D"], FRAMES["leaf"], np.eye(4), t_ns)]
    transforms += [msg.frame_transform(FRAMES["leaf"], msg.handle_frame(h.face), h.X_DH, t_ns)
                   for h in door_spec.handles]
    sink.publish("/tf_static", msg.FrameTransforms(transforms=transforms), t_ns)
    sink.publish("/door/scene", msg.door_entities(door_spec, t_ns), t_ns)
    sink.publish("/door/spec", door_spec_to_dict(door_spec), t_ns)


def frame_cloud(capture: Capture, i: int, max_points: int, rng: np.random.Generator):
    """Up to max_points of frame i's depth deprojected in C, with their colours: a row/column stride
    first (cheap), then a seeded subset."""
    n_valid = int(np.count_nonzero(capture.depth[i]))
    stride = max(1, int(np.floor(np.sqrt(n_valid / max(max_points, 1)))))
    points_C, flat = deproject_depth(capture.depth_m(i), capture.intrinsics, stride=stride)
    if len(points_C) > max_points:
        keep = np.sort(rng.choice(len(points_C), max_points, replace=False))
        points_C, flat = points_C[keep], flat[keep]
    return points_C, capture.color[i].reshape(-1, 3)[flat]


def capture_frame(sink: Sink, capture: Capture, i: int, t_ns: int, *, color_format: str = "raw",
                  jpeg_quality: int = 90, cloud_points: int = 0, rng: np.random.Generator | None = None) -> None:
    """Frame i: colour, 16UC1 depth, calibration, the camera (and base) pose on /tf, a cloud in the camera
    frame (cloud_points > 0)."""
    cam, world = FRAMES["C"], FRAMES["W"]
    sink.publish(msg.color_topic(color_format), msg.color_image(capture.color[i], t_ns, cam, color_format,
                                                                jpeg_quality), t_ns)
    sink.publish("/camera/aligned_depth_to_color/image_raw", msg.depth_image(capture.depth[i], t_ns, cam), t_ns)
    sink.publish("/camera/color/camera_info", msg.camera_calibration(capture.K, capture.width, capture.height, t_ns,
                                                                     cam), t_ns)
    transforms = [msg.frame_transform(world, cam, capture.camera_pose(i), t_ns)]
    if capture.M is not None:
        transforms.append(msg.frame_transform(world, FRAMES["M"], capture.M[i], t_ns))
    sink.publish("/tf", msg.FrameTransforms(transforms=transforms), t_ns)
    if cloud_points:
        points_C, colors = frame_cloud(capture, i, cloud_points, rng or np.random.default_rng(0))
        sink.publish("/camera/depth/points", msg.point_cloud(points_C, colors, t_ns, cam), t_ns)


def trial_frame(sink: Sink, frame, t_ns: int) -> None:
    """A trial's look (pipeline.execution.trial_frames.TrialFrame): its image as the record keeps it (JPEG),
    that image's calibration, the camera pose the robot believed on /tf, the detector's box on the image,
    and the estimate beside the truth as a Log line."""
    cam = FRAMES["C"]
    sink.publish("/camera/color/image_raw/compressed", msg.compressed_image(frame.jpeg, "jpeg", t_ns, cam), t_ns)
    sink.publish("/camera/color/camera_info", msg.camera_calibration(frame.K, frame.width, frame.height, t_ns, cam),
                 t_ns)
    sink.publish("/tf", msg.FrameTransforms(transforms=[msg.frame_transform(FRAMES["W"], cam, frame.X_WC, t_ns)]),
                 t_ns)
    if frame.box_xyxy is not None:
        box = {"box_xyxy": frame.box_xyxy, "found": frame.found, "reason": frame.reason,
               "detector": frame.box_source}
        sink.publish("/camera/color/annotations", msg.box_annotations(box, t_ns), t_ns)
    said = (f"{frame.stage}: handle found, {frame.error_mm:.1f} mm from the true one as the robot sees it "
            f"({frame.error_in_W_mm:.1f} mm in W)" if frame.found and frame.error_mm is not None
            else f"{frame.stage}: handle not found ({frame.reason})")
    note(sink, "info" if frame.found else "warning", said, t_ns, "doorkit.trial")


def estimate(sink: Sink, est: dict, t_ns: int, *, prior_X_WH=None, cluster_points=None,
             cluster_frame: str = FRAMES["C"]) -> None:
    """A handle estimate (its JSON): the pose (PoseInFrame and frame handle_estimate), σ and normal as
    entities, the box and cluster pixels on the image, the cluster points (in cluster_frame), the a-priori
    pose; a Log line when nothing was found."""
    sink.publish("/handle/estimate/json", est, t_ns)
    if prior_X_WH is not None:
        sink.publish("/handle/prior", msg.pose_in_frame(prior_X_WH, FRAMES["W"], t_ns), t_ns)
    if est.get("found") and est.get("X_WH") is not None:
        X_WH = np.asarray(est["X_WH"], dtype=float)
        sink.publish("/handle/estimate", msg.pose_in_frame(X_WH, FRAMES["W"], t_ns), t_ns)
        sink.publish("/tf", msg.FrameTransforms(transforms=[
            msg.frame_transform(FRAMES["W"], FRAMES["H_estimate"], X_WH, t_ns)]), t_ns)
        if est.get("reason") not in (None, "", "ok"):
            note(sink, "warning", f"handle found with a note: {est['reason']}", t_ns, "doorkit.detect")
    else:
        note(sink, "error", f"no handle found: {est.get('reason') or 'no reason given'}", t_ns, "doorkit.detect")
    sink.publish("/handle/estimate/scene", msg.estimate_entities(est, t_ns, prior_X_WH), t_ns)
    cluster_uv = est.get("cluster_uv")  # a list from JSON, an (N, 2) array from a live frame
    if est.get("box_xyxy") is not None or (cluster_uv is not None and len(cluster_uv)):
        sink.publish("/camera/color/annotations", msg.box_annotations(est, t_ns), t_ns)
    if cluster_points is not None and len(cluster_points):
        sink.publish("/handle/cluster", msg.point_cloud(cluster_points, None, t_ns, cluster_frame), t_ns)


def plan_overview(sink: Sink, plan_json: dict, t0_ns: int, *, door_spec: DoorSpec | None = None) -> bool:
    """A plan's summary, its base and hand paths and the planned handle's prior pose at t0_ns; a refusal as
    a Log error. True when the plan has a trajectory."""
    waypoints = plan_json.get("waypoints") or []
    sink.publish("/plan/summary", {k: v for k, v in plan_json.items() if k != "waypoints"}, t0_ns)
    if not plan_json.get("ok") or not waypoints:
        part = f" (colliding: {plan_json['colliding_part']})" if plan_json.get("colliding_part") else ""
        note(sink, "error", f"plan refused: {plan_json.get('reason') or 'no reason given'}{part}", t0_ns,
             "doorkit.plan")
        return False
    sink.publish("/plan/path", msg.plan_entities(plan_json, t0_ns), t0_ns)
    face = plan_json.get("face")
    handle = door_spec.handle_on(face) if door_spec is not None and face else None
    if handle is not None:
        sink.publish("/handle/prior", msg.pose_in_frame(np.asarray(door_spec.X_WD) @ np.asarray(handle.X_DH),
                                                        FRAMES["W"], t0_ns), t0_ns)
    return True


def plan(sink: Sink, plan_json: dict, t0_ns: int, *, door_spec: DoorSpec | None = None,
         joint_names=None) -> None:
    """A door-opening plan (PlanResult.to_json()): its overview, then from t0_ns on a Log line per phase
    and the robot series over its waypoints."""
    if not plan_overview(sink, plan_json, t0_ns, door_spec=door_spec):
        return
    waypoints = plan_json["waypoints"]
    t_ns = t0_ns + np.round(np.array([float(w["t"]) for w in waypoints]) * 1e9).astype(np.int64)
    phase = None
    for w, t in zip(waypoints, t_ns.tolist()):
        if w["phase"] != phase:
            phase = w["phase"]
            note(sink, "info", f"plan phase {phase} from t = {float(w['t']):.2f} s", t, "doorkit.plan")
    robot_series(sink, t_ns, door_spec=door_spec, joint_names=joint_names,
                 M=np.array([w["M"] for w in waypoints], dtype=float),
                 a=np.array([w["a"] for w in waypoints], dtype=float),
                 leaf_angle_rad=np.array([w.get("door_angle_rad", 0.0) for w in waypoints], dtype=float),
                 handle_turn_rad=np.array([w.get("handle_angle_rad", 0.0) for w in waypoints], dtype=float),
                 X_WE=np.array([w["X_WE"] for w in waypoints], dtype=float), face=plan_json.get("face"))


def _check_series(n: int, **arrays) -> None:
    tails = {"M": (4, 4), "X_WE": (4, 4), "a": None, "leaf_angle_rad": (), "handle_turn_rad": (), "wrench": (6,)}
    for name, arr in arrays.items():
        if arr is None:
            continue
        arr, tail = np.asarray(arr), tails[name]
        if arr.ndim == 0 or arr.shape[0] != n or (tail is not None and arr.shape[1:] != tail):
            want = f"({n}, {', '.join(map(str, tail))})" if tail else f"({n}, ...)"
            raise ValueError(f"{name}: shape {arr.shape}, expected {want} for {n} times")


def robot_series(sink: Sink, t_ns, *, door_spec: DoorSpec | None = None, joint_names=None, M=None, a=None,
                 leaf_angle_rad=None, handle_turn_rad=None, wrench=None, X_WE=None, face: str | None = None) -> None:
    """A time series of the robot and the door, one sample per t_ns (n,) [ns]: base poses M (n, 4, 4) on
    /tf (map -> base_footprint), arm joints a (n, k) [rad] on /joint_states (needs joint_names), the leaf's
    opening leaf_angle_rad (n,) [rad, >= 0; the door's swing gives the sign] on /tf (door -> door_leaf) and
    /door/state, the handle's turn handle_turn_rad (n,) [rad] on the face's handle frame, the hand X_WE
    (n, 4, 4) on /plan/hand and /tf (tcp_planned), wrench (n, 6) [N, N·m at the tool] on /wrench."""
    t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    _check_series(len(t_ns), M=M, a=a, leaf_angle_rad=leaf_angle_rad, handle_turn_rad=handle_turn_rad,
                  wrench=wrench, X_WE=X_WE)
    if (leaf_angle_rad is not None or handle_turn_rad is not None) and door_spec is None:
        raise ValueError("door: leaf and handle angles need the door they belong to")
    if a is not None and joint_names is None:
        raise ValueError("robot: joint values need the joint names (a RobotDescription)")
    handle = door_spec.handle_on(face) if door_spec is not None and face else None
    if handle is not None and handle_turn_rad is not None:
        from pipeline.planning.door_plan import handle_pose_D  # planning sits above io: only when turning
    sign = 1.0 if door_spec is not None and door_spec.swing == "ccw" else -1.0
    for i, t in enumerate(t_ns.tolist()):
        if a is not None:
            sink.publish("/joint_states", msg.joint_state(joint_names, a[i], t), t)
        transforms = []
        if M is not None:
            transforms.append(msg.frame_transform(FRAMES["W"], FRAMES["M"], M[i], t))
        if X_WE is not None:
            transforms.append(msg.frame_transform(FRAMES["W"], FRAMES["E"], X_WE[i], t))
            sink.publish("/plan/hand", msg.pose_in_frame(X_WE[i], FRAMES["W"], t), t)
        if leaf_angle_rad is not None:
            transforms.append(msg.frame_transform(FRAMES["D"], FRAMES["leaf"],
                                                  make_transform(rot_z(sign * float(leaf_angle_rad[i]))), t))
        if handle is not None and handle_turn_rad is not None:
            transforms.append(msg.frame_transform(FRAMES["leaf"], msg.handle_frame(handle.face),
                                                  handle_pose_D(handle, float(handle_turn_rad[i])), t))
        if transforms:
            sink.publish("/tf", msg.FrameTransforms(transforms=transforms), t)
        if leaf_angle_rad is not None or handle_turn_rad is not None:
            sink.publish("/door/state", {
                "leaf_angle_rad": None if leaf_angle_rad is None else float(leaf_angle_rad[i]),
                "handle_turn_rad": None if handle_turn_rad is None else float(handle_turn_rad[i])}, t)
        if wrench is not None:
            sink.publish("/wrench", msg.wrench_stamped(wrench[i], "tcp", t), t)
