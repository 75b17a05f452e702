"""Foxglove messages from doorkit's arrays: the topics, frame names and message builders that the MCAP
export (pipeline.recording.writer) and the live Foxglove server (app.services.foxglove_live) share.

Poses are 4x4 ``X_AB`` (metres) inside doorkit with quaternions wxyz; Foxglove's Quaternion is xyzw,
so :func:`pose` reorders explicitly. Times are integer nanoseconds since the epoch of the data.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import foxglove
import numpy as np
from foxglove import channels as fg_channels
from foxglove.messages import (
    ArrowPrimitive, CameraCalibration, Color, CompressedImage, CubePrimitive, CylinderPrimitive, FrameTransform,
    FrameTransforms, ImageAnnotations, KeyValuePair, LinePrimitive, LinePrimitiveLineType, Log, LogLevel,
    PackedElementField, PackedElementFieldNumericType, Point2, Point3, PointCloud, PointsAnnotation,
    PointsAnnotationType, Pose, PoseInFrame, Quaternion, RawImage, SceneEntity, SceneEntityDeletion,
    SceneEntityDeletionType, SceneUpdate, SpherePrimitive, TextAnnotation, TextPrimitive, Timestamp, Vector3)

from pipeline.geometry.se3 import frame_from_axis, rotation_to_quat_wxyz

__all__ = ["Topic", "TOPICS", "FRAMES", "Channels", "FrameTransforms", "SceneUpdate", "SceneEntityDeletion",
           "SceneEntityDeletionType", "compressed_image", "stamp", "pose", "frame_transform", "color_image",
           "color_topic", "depth_image", "estimate_json", "camera_calibration", "point_cloud", "pose_in_frame", "log_message", "joint_state",
           "door_entities", "estimate_entities", "box_annotations", "plan_entities", "wrench_stamped",
           "JSON_SCHEMAS", "LOG_LEVELS", "handle_frame"]

# ---------------------------------------------------------------------------------------------- names
# REP-105 names where they exist (map, base_footprint: the URDF's root, so the robot model attaches to M).
# The measured camera and the planned hand get names of their own: the URDF's links
# camera_color_optical_frame and tcp are posed by the joint states, and a frame has one parent.
FRAMES = {
    "W": "map",
    "M": "base_footprint",
    "C": "camera_optical",
    "D": "door",
    "leaf": "door_leaf",          # D turned by the leaf's opening angle (the leaf and its handles hang here)
    "H_estimate": "handle_estimate",
    "E": "tcp_planned",
}


def handle_frame(face: str) -> str:
    """Frame of the a-priori handle on a face ("+y" -> handle_plus_y): a child of door_leaf (X_DH)."""
    return {"+y": "handle_plus_y", "-y": "handle_minus_y"}[face]


@dataclass(frozen=True)
class Topic:
    """A topic and its schema: a Foxglove message class name (protobuf) or a JSON schema title."""

    name: str
    schema: str

    @property
    def is_json(self) -> bool:
        return self.schema in JSON_SCHEMAS


TOPICS = {t.name: t for t in (
    Topic("/camera/color/image_raw", "RawImage"),
    Topic("/camera/color/image_raw/compressed", "CompressedImage"),
    Topic("/camera/aligned_depth_to_color/image_raw", "RawImage"),
    Topic("/camera/color/camera_info", "CameraCalibration"),
    Topic("/camera/color/annotations", "ImageAnnotations"),
    Topic("/camera/depth/points", "PointCloud"),
    Topic("/tf", "FrameTransforms"),
    Topic("/tf_static", "FrameTransforms"),
    Topic("/joint_states", "sensor_msgs/msg/JointState"),
    Topic("/robot_description", "std_msgs/msg/String"),
    Topic("/door/scene", "SceneUpdate"),
    Topic("/door/spec", "doorkit.DoorSpec"),
    Topic("/door/state", "doorkit.DoorState"),
    Topic("/handle/prior", "PoseInFrame"),
    Topic("/handle/estimate", "PoseInFrame"),
    Topic("/handle/estimate/scene", "SceneUpdate"),
    Topic("/handle/estimate/json", "doorkit.HandleEstimate"),
    Topic("/handle/cluster", "PointCloud"),
    Topic("/plan/path", "SceneUpdate"),
    Topic("/plan/hand", "PoseInFrame"),
    Topic("/plan/summary", "doorkit.PlanSummary"),
    Topic("/wrench", "geometry_msgs/msg/WrenchStamped"),
    Topic("/log", "Log"),
)}

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nanosec": {"type": "integer"}}}
_HEADER = {"type": "object", "properties": {"stamp": _TIME, "frame_id": {"type": "string"}}}
_NUMBERS = {"type": "array", "items": {"type": "number"}}
_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
# ROS 2 message shapes as JSON (Foxglove's URDF layer and plots read them by these names).
JSON_SCHEMAS: dict[str, dict] = {
    "sensor_msgs/msg/JointState": {"type": "object", "properties": {
        "header": _HEADER, "name": {"type": "array", "items": {"type": "string"}},
        "position": _NUMBERS, "velocity": _NUMBERS, "effort": _NUMBERS}},
    "std_msgs/msg/String": {"type": "object", "properties": {"data": {"type": "string"}}},
    "geometry_msgs/msg/WrenchStamped": {"type": "object", "properties": {
        "header": _HEADER, "wrench": {"type": "object", "properties": {"force": _XYZ, "torque": _XYZ}}}},
    "doorkit.DoorSpec": {"type": "object", "description": "door spec JSON (docs/conventions.md)"},
    "doorkit.DoorState": {"type": "object", "properties": {
        "leaf_angle_rad": {"type": "number"}, "handle_turn_rad": {"type": "number"}}},
    "doorkit.HandleEstimate": {"type": "object", "description": "doorkit detect --json (docs/conventions.md)"},
    "doorkit.PlanSummary": {"type": "object", "description": "PlanResult.to_json() without the waypoints"},
}

LOG_LEVELS = {"debug": LogLevel.Debug, "info": LogLevel.Info, "warning": LogLevel.Warning,
              "error": LogLevel.Error, "fatal": LogLevel.Fatal}


class Channels:
    """One Foxglove channel per topic on a context (an MCAP file's or a live server's), made on first use.

    ``publish(topic, message, t_ns)`` takes a Foxglove message object, or a dict on a JSON topic; it counts
    the messages per topic (``counts``)."""

    def __init__(self, context: foxglove.Context):
        self.context = context
        self._channels: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, metadata: dict[str, str] | None = None):
        """The topic's channel; ``metadata`` (string pairs) only takes effect on the call that makes it."""
        if topic not in TOPICS:
            raise ValueError(f"topic: {topic!r} is not a doorkit recording topic")
        ch = self._channels.get(topic)
        if ch is None:
            spec = TOPICS[topic]
            if spec.is_json:
                ch = foxglove.Channel(topic, schema={"title": spec.schema, **JSON_SCHEMAS[spec.schema]},
                                      context=self.context, metadata=metadata)
            else:
                ch = getattr(fg_channels, f"{spec.schema}Channel")(topic, context=self.context, metadata=metadata)
            self._channels[topic] = ch
        return ch

    def advertise_all(self) -> None:
        for topic in TOPICS:
            self.channel(topic)

    def publish(self, topic: str, message, t_ns: int) -> None:
        if t_ns < 0:
            raise ValueError(f"t_ns: {t_ns} is before the epoch (MCAP times are unsigned)")
        self.channel(topic).log(message, log_time=int(t_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1


# ---------------------------------------------------------------------------------------------- geometry
def stamp(t_ns: int) -> Timestamp:
    t_ns = int(t_ns)
    return Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _ros_stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns) // 1_000_000_000, "nanosec": int(t_ns) % 1_000_000_000}


def _translation_rotation(X: np.ndarray) -> tuple[Vector3, Quaternion]:
    """A 4x4 transform's translation and rotation; doorkit's wxyz quaternion reordered to Foxglove's xyzw."""
    X = np.asarray(X, dtype=float)
    w, x, y, z = rotation_to_quat_wxyz(X[:3, :3])
    p = X[:3, 3]
    return (Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def pose(X: np.ndarray) -> Pose:
    position, orientation = _translation_rotation(X)
    return Pose(position=position, orientation=orientation)


def _point_pose(p) -> Pose:
    return Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=Quaternion(w=1.0))


def frame_transform(parent: str, child: str, X_parent_child: np.ndarray, t_ns: int) -> FrameTransform:
    """``child`` in ``parent``: X_parent_child (4, 4) [m]."""
    translation, rotation = _translation_rotation(X_parent_child)
    return FrameTransform(timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=translation, rotation=rotation)


def pose_in_frame(X: np.ndarray, frame_id: str, t_ns: int) -> PoseInFrame:
    return PoseInFrame(timestamp=stamp(t_ns), frame_id=frame_id, pose=pose(X))


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


# ---------------------------------------------------------------------------------------------- camera
def color_image(rgb: np.ndarray, t_ns: int, frame_id: str, fmt: str = "raw", jpeg_quality: int = 90):
    """RawImage rgb8 (``fmt="raw"``, lossless) or CompressedImage png/jpeg of an (H, W, 3) uint8 RGB image."""
    if fmt == "raw":
        h, w = rgb.shape[:2]
        return RawImage(timestamp=stamp(t_ns), frame_id=frame_id, width=w, height=h, encoding="rgb8", step=3 * w,
                        data=np.ascontiguousarray(rgb).tobytes())
    if fmt not in ("png", "jpeg"):
        raise ValueError(f"color_format: {fmt!r} is not raw, png or jpeg")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, data = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"color: OpenCV could not encode the image as {fmt}")
    return CompressedImage(timestamp=stamp(t_ns), frame_id=frame_id, format=fmt, data=data.tobytes())


def compressed_image(data: bytes, fmt: str, t_ns: int, frame_id: str) -> CompressedImage:
    """An image already encoded (e.g. the live JPEG the robot hub keeps)."""
    return CompressedImage(timestamp=stamp(t_ns), frame_id=frame_id, format=fmt, data=bytes(data))


def color_topic(fmt: str) -> str:
    return "/camera/color/image_raw" if fmt == "raw" else "/camera/color/image_raw/compressed"


def depth_image(depth: np.ndarray, t_ns: int, frame_id: str) -> RawImage:
    """16UC1 depth in the capture's units (little-endian, as the capture stores it)."""
    h, w = depth.shape
    return RawImage(timestamp=stamp(t_ns), frame_id=frame_id, width=w, height=h, encoding="16UC1", step=2 * w,
                    data=np.ascontiguousarray(depth, dtype="<u2").tobytes())


def camera_calibration(K: np.ndarray, width: int, height: int, t_ns: int, frame_id: str) -> CameraCalibration:
    """Pinhole calibration of an undistorted image (the capture's colour intrinsics K)."""
    K = np.asarray(K, dtype=float)
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(timestamp=stamp(t_ns), frame_id=frame_id, width=int(width), height=int(height),
                             distortion_model="plumb_bob", D=[0.0] * 5, K=K.reshape(-1).tolist(),
                             R=np.eye(3).reshape(-1).tolist(), P=P.reshape(-1).tolist())


_F32, _U8 = PackedElementFieldNumericType.Float32, PackedElementFieldNumericType.Uint8
_CLOUD_FIELDS = [PackedElementField(name="x", offset=0, type=_F32), PackedElementField(name="y", offset=4, type=_F32),
                 PackedElementField(name="z", offset=8, type=_F32), PackedElementField(name="red", offset=12, type=_U8),
                 PackedElementField(name="green", offset=13, type=_U8),
                 PackedElementField(name="blue", offset=14, type=_U8),
                 PackedElementField(name="alpha", offset=15, type=_U8)]
_CLOUD_DTYPE = np.dtype([("xyz", "<f4", 3), ("rgba", "u1", 4)])


def point_cloud(points: np.ndarray, colors: np.ndarray | None, t_ns: int, frame_id: str) -> PointCloud:
    """PointCloud of points (N, 3) [m] in ``frame_id``, colours (N, 3) uint8 RGB (None: white): 16 bytes
    a point (x, y, z float32; red, green, blue, alpha uint8)."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    packed = np.empty(len(points), dtype=_CLOUD_DTYPE)
    packed["xyz"] = points
    packed["rgba"][:, :3] = 255 if colors is None else np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    packed["rgba"][:, 3] = 255
    return PointCloud(timestamp=stamp(t_ns), frame_id=frame_id, pose=_point_pose((0, 0, 0)), point_stride=16,
                      fields=_CLOUD_FIELDS, data=packed.tobytes())


# ---------------------------------------------------------------------------------------------- robot
def joint_state(names, positions, t_ns: int) -> dict:
    """sensor_msgs/msg/JointState as JSON: what Foxglove's URDF layer animates from."""
    q = np.asarray(positions, dtype=float).reshape(-1)
    if len(names) != len(q):
        raise ValueError(f"a: {len(q)} joint values for {len(names)} joint names")
    return {"header": {"stamp": _ros_stamp(t_ns), "frame_id": ""}, "name": list(names), "position": q.tolist(),
            "velocity": [], "effort": []}


def wrench_stamped(wrench: np.ndarray, frame_id: str, t_ns: int) -> dict:
    """geometry_msgs/msg/WrenchStamped as JSON from (fx, fy, fz, tx, ty, tz) [N, N·m]."""
    f = np.asarray(wrench, dtype=float).reshape(6)
    return {"header": {"stamp": _ros_stamp(t_ns), "frame_id": frame_id},
            "wrench": {"force": dict(zip("xyz", f[:3].tolist())), "torque": dict(zip("xyz", f[3:].tolist()))}}


def log_message(level: str, message: str, name: str, t_ns: int) -> Log:
    if level not in LOG_LEVELS:
        raise ValueError(f"level: {level!r} is not one of {sorted(LOG_LEVELS)}")
    return Log(timestamp=stamp(t_ns), level=LOG_LEVELS[level], message=message, name=name)


# ---------------------------------------------------------------------------------------------- scene
_LEAF = _rgba(0.72, 0.52, 0.32, 0.6)
_HANDLE = _rgba(0.75, 0.75, 0.78, 1.0)
_ESTIMATE = _rgba(0.9, 0.15, 0.15, 0.8)
_PRIOR = _rgba(0.2, 0.4, 0.95, 0.8)


def _meta(**kv) -> list[KeyValuePair]:
    return [KeyValuePair(key=k, value=str(v)) for k, v in kv.items() if v is not None]


def _handle_primitives(handle) -> dict:
    """The handle's grip in its own frame H (+z off the door, +x along the grip): cylinders."""
    r = float(handle.radius or 0.01)
    standoff = float(handle.standoff or 0.05)
    # The post from the door surface (z = -standoff in H) to the grip.
    post = CylinderPrimitive(pose=_point_pose((0, 0, -standoff / 2)), size=Vector3(x=r, y=r, z=standoff),
                             bottom_scale=1.0, top_scale=1.0, color=_HANDLE)
    if handle.type == "knob":
        return {"spheres": [SpherePrimitive(pose=_point_pose((0, 0, 0)), size=Vector3(x=2 * r, y=2 * r, z=2 * r),
                                            color=_HANDLE)], "cylinders": [post]}
    length = float(handle.length or 0.1)
    # A cylinder's axis is its +z: turn it onto H's +x (rotation of +90 deg about +y).
    along_x = Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                   orientation=Quaternion(x=0.0, y=float(np.sqrt(0.5)), z=0.0, w=float(np.sqrt(0.5))))
    grip = CylinderPrimitive(pose=along_x, size=Vector3(x=2 * r, y=2 * r, z=length), bottom_scale=1.0, top_scale=1.0,
                             color=_HANDLE)
    if handle.type == "lever":
        post = CylinderPrimitive(pose=_point_pose((-length / 2, 0, -standoff / 2)),
                                 size=Vector3(x=2 * r, y=2 * r, z=standoff), bottom_scale=1.0, top_scale=1.0,
                                 color=_HANDLE)
    return {"cylinders": [grip, post]}


def door_entities(door, t_ns: int) -> SceneUpdate:
    """The leaf (a box in door_leaf), each a-priori handle (in its handle frame) and the hinge axis (in door)."""
    w, h, t = float(door.width), float(door.height), float(door.thickness)
    leaf = SceneEntity(timestamp=stamp(t_ns), frame_id=FRAMES["leaf"], id="door/leaf", frame_locked=True,
                       metadata=_meta(name=door.name, swing=door.swing),
                       cubes=[CubePrimitive(pose=_point_pose((w / 2, 0, h / 2)), size=Vector3(x=w, y=t, z=h),
                                            color=_LEAF)],
                       texts=[TextPrimitive(pose=_point_pose((w / 2, 0, h + 0.1)), billboard=True, font_size=14,
                                            scale_invariant=True, color=_rgba(1, 1, 1), text=door.name)])
    hinge = SceneEntity(timestamp=stamp(t_ns), frame_id=FRAMES["D"], id="door/hinge", frame_locked=True,
                        lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.01,
                                             points=[Point3(x=0, y=0, z=0), Point3(x=0, y=0, z=h)],
                                             color=_rgba(0.3, 0.3, 0.3))])
    handles = [SceneEntity(timestamp=stamp(t_ns), frame_id=handle_frame(hd.face), id=f"door/handle{hd.face}",
                           frame_locked=True, metadata=_meta(type=hd.type, face=hd.face), **_handle_primitives(hd))
               for hd in door.handles]
    return SceneUpdate(entities=[leaf, hinge, *handles])


def estimate_entities(estimate: dict, t_ns: int, prior_X_WH=None) -> SceneUpdate:
    """The estimated grasp point as a sphere of diameter 2σ, its face normal as an arrow (in map), and the
    prior grasp point; an entity per pose. ``estimate`` is the estimate JSON (docs/conventions.md)."""
    entities = []
    if estimate.get("found") and estimate.get("X_WH") is not None:
        X = np.asarray(estimate["X_WH"], dtype=float)
        sigma = float(estimate.get("sigma_p_m") or 0.005)
        n = np.asarray(estimate.get("n_W") or X[:3, 2], dtype=float)
        # The arrow primitive points along its pose's +x: turn +x onto n_W.
        R = _frame_with_x(n)
        arrow_pose = np.eye(4)
        arrow_pose[:3, :3], arrow_pose[:3, 3] = R, X[:3, 3]
        entities.append(SceneEntity(
            timestamp=stamp(t_ns), frame_id=FRAMES["W"], id="handle/estimate", frame_locked=False,
            metadata=_meta(method=estimate.get("method"), detector=estimate.get("detector"),
                           handle_type=estimate.get("handle_type"), n_points=estimate.get("n_points"),
                           sigma_p_m=sigma),
            spheres=[SpherePrimitive(pose=_point_pose(X[:3, 3]), size=Vector3(x=2 * sigma, y=2 * sigma, z=2 * sigma),
                                     color=_ESTIMATE)],
            arrows=[ArrowPrimitive(pose=pose(arrow_pose), shaft_length=0.08, shaft_diameter=0.006, head_length=0.03,
                                   head_diameter=0.015, color=_ESTIMATE)],
            texts=[TextPrimitive(pose=_point_pose(X[:3, 3] + np.array([0, 0, 0.08])), billboard=True, font_size=12,
                                 scale_invariant=True, color=_ESTIMATE,
                                 text=f"estimate ({estimate.get('method')}), 1σ {sigma * 1e3:.1f} mm")]))
    if prior_X_WH is not None:
        P = np.asarray(prior_X_WH, dtype=float)
        entities.append(SceneEntity(
            timestamp=stamp(t_ns), frame_id=FRAMES["W"], id="handle/prior", frame_locked=False,
            spheres=[SpherePrimitive(pose=_point_pose(P[:3, 3]), size=Vector3(x=0.012, y=0.012, z=0.012),
                                     color=_PRIOR)]))
    return SceneUpdate(entities=entities)


def _frame_with_x(x_axis: np.ndarray) -> np.ndarray:
    """A rotation whose first column is the unit x_axis: frame_from_axis's columns turned (z, x, y)."""
    R = frame_from_axis(x_axis)
    return R[:, [2, 0, 1]]


def box_annotations(estimate: dict, t_ns: int) -> ImageAnnotations:
    """The detector box (yellow) and the handle-cluster pixels (magenta) on the colour image."""
    points = []
    box = estimate.get("box_xyxy")
    if box is not None:
        x0, y0, x1, y1 = (float(v) for v in box)
        points.append(PointsAnnotation(timestamp=stamp(t_ns), type=PointsAnnotationType.LineLoop,
                                       points=[Point2(x=x0, y=y0), Point2(x=x1, y=y0), Point2(x=x1, y=y1),
                                               Point2(x=x0, y=y1)],
                                       outline_color=_rgba(1.0, 0.85, 0.1), thickness=2.0))
    uv = estimate.get("cluster_uv")
    if uv is not None and len(uv):
        points.append(PointsAnnotation(timestamp=stamp(t_ns), type=PointsAnnotationType.Points,
                                       points=[Point2(x=float(u), y=float(v)) for u, v in uv],
                                       outline_color=_rgba(1.0, 0.1, 0.9), thickness=2.0))
    texts = []
    if box is not None:
        label = (f"{estimate.get('handle_type') or 'handle'} ({estimate.get('detector')})" if estimate.get("found")
                 else f"not found: {estimate.get('reason')}")
        texts.append(TextAnnotation(timestamp=stamp(t_ns), position=Point2(x=float(box[0]), y=float(box[1]) - 4),
                                    text=label, font_size=14, text_color=_rgba(1.0, 0.85, 0.1),
                                    background_color=_rgba(0, 0, 0, 0.6)))
    return ImageAnnotations(timestamp=stamp(t_ns), points=points, texts=texts)


def plan_entities(plan: dict, t_ns: int) -> SceneUpdate:
    """The planned base path (green, on the floor) and hand path (orange) in map, one entity each."""
    waypoints = plan.get("waypoints") or []
    if not waypoints:
        return SceneUpdate(entities=[])
    base = np.array([[w["base_xytheta"][0], w["base_xytheta"][1], 0.01] for w in waypoints], dtype=float)
    hand = np.array([np.asarray(w["X_WE"], dtype=float)[:3, 3] for w in waypoints])
    meta = _meta(face=plan.get("face"), handle_type=plan.get("handle_type"), strategy=plan.get("strategy"),
                 duration_s=plan.get("duration_s"))

    def line(points: np.ndarray, color: Color) -> LinePrimitive:
        return LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.01, scale_invariant=False,
                             points=[Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in points], color=color)

    return SceneUpdate(entities=[
        SceneEntity(timestamp=stamp(t_ns), frame_id=FRAMES["W"], id="plan/base_path", metadata=meta,
                    lines=[line(base, _rgba(0.2, 0.8, 0.3))]),
        SceneEntity(timestamp=stamp(t_ns), frame_id=FRAMES["W"], id="plan/hand_path", metadata=meta,
                    lines=[line(hand, _rgba(1.0, 0.55, 0.1))])])


def estimate_json(estimate) -> dict:
    """An estimate as its JSON dict (a HandleEstimate or the dict already)."""
    return estimate if isinstance(estimate, dict) else estimate.to_json()

