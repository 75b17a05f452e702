"""Pydantic request/response schemas: ``XCreate`` (POST body), ``XUpdate`` (PATCH body), ``XPublic`` (answers).

Poses are 4x4 nested lists (row-major, metres); joint vectors in radians; see docs/conventions.md.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

import math

from pydantic import BaseModel, ConfigDict, Field, create_model

from pipeline.io.door_spec import MAX_WORLD_EXTENT_M
from pipeline.planning import plan_bounds

Finite = Annotated[float, Field(allow_inf_nan=False)]
Row4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Matrix4 = Annotated[list[Row4], Field(min_length=4, max_length=4, description="4x4 homogeneous transform, rows")]
JointAngle = Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi, allow_inf_nan=False)]
Joints7 = Annotated[list[JointAngle], Field(min_length=7, max_length=7, description="arm joints a [rad], each in "
                                            "[-2π, 2π] (the robot's joint limits are checked where it is used)")]
# x, y [m] within the world's extent; theta [rad] (|theta| <= 2π, checked by the planner)
WorldCoordinate = Annotated[float, Field(ge=-MAX_WORLD_EXTENT_M, le=MAX_WORLD_EXTENT_M, allow_inf_nan=False)]
PlanarPose = Annotated[list[WorldCoordinate], Field(min_length=3, max_length=3)]
Point2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Name = Annotated[str, Field(min_length=1, max_length=200)]
Scalar = str | int | float | bool
DbId = Annotated[int, Field(ge=1, le=2**31 - 1)]

IDENTITY4 = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorPublic(BaseModel):
    detail: str = Field(description="why the request failed")
    field: str | None = Field(None, description="the offending field, where one is to blame")


# ---------------------------------------------------------------- maps
class Wall(Strict):
    name: Name
    points: Annotated[list[Point2], Field(min_length=2, max_length=10_000, description="polyline in W [m]")]
    thickness: Finite = Field(0.1, gt=0, le=10, description="[m]")
    closed: bool = False
    filled: bool = Field(False, description="closed only: the polygon's interior is occupied too")


class MapUpdate(Strict):
    name: Name | None = None
    walls: Annotated[list[Wall], Field(max_length=10_000)] | None = None
    version: int | None = Field(None, ge=0, le=2**31 - 1, description="expected current version (or send If-Match)")


class MapPublic(BaseModel):
    id: int
    name: str
    resolution_m: float
    origin_xyyaw: list[float]
    occupied_thresh: float
    free_thresh: float
    negate: bool
    mode: str
    width_px: int
    height_px: int
    image_format: str
    walls: list[Wall]
    version: int
    created_at: datetime
    updated_at: datetime


# ---------------------------------------------------------------- doors
class HandleModel(Strict):
    face: Literal["+y", "-y"]
    type: Literal["lever", "knob", "pull_bar", "push_bar"]
    X_DH: Matrix4
    length: Finite | None = Field(None, description="grip length [m]")
    radius: Finite | None = Field(None, description="grip/knob radius [m]")
    standoff: Finite | None = Field(None, description="door surface to grip axis [m]")


class DoorSpecModel(Strict):
    """The contract's door spec (docs/conventions.md)."""

    name: Name
    width: Finite = Field(description="[m]")
    height: Finite = Field(description="[m]")
    thickness: Finite = Field(description="[m]")
    swing: Literal["cw", "ccw"]
    X_WD: Matrix4
    handles: Annotated[list[HandleModel], Field(max_length=2)] = Field(default_factory=list)


class DoorCreate(Strict):
    map_id: DbId | None = None
    spec: DoorSpecModel


class DoorUpdate(Strict):
    map_id: DbId | None = None
    spec: DoorSpecModel | None = None
    version: int | None = Field(None, ge=0, le=2**31 - 1, description="expected current version (or send If-Match)")


class DoorFocus(Strict):
    from_xy: Point2 | None = Field(None, description="look from this side [m] (e.g. the robot's start); "
                                   "default: the side of the robot the view draws")


class DoorFocusPublic(BaseModel):
    door_id: int
    from_xy: list[float] | None


class DoorPublic(BaseModel):
    id: int
    map_id: int | None
    name: str
    version: int
    spec: dict[str, Any]
    X_WH: dict[str, list[list[float]]] = Field(description="a-priori grasp frame per face, X_WD @ X_DH")
    created_at: datetime
    updated_at: datetime


# ---------------------------------------------------------------- robots
class CameraMount(Strict):
    parent_frame: Name = Field("camera_link", description="robot frame the camera is fixed to")
    X_PC: Matrix4 = Field(default_factory=lambda: [r[:] for r in IDENTITY4],
                          description="camera optical frame C in the parent frame")


class RobotCreate(Strict):
    name: Name
    urdf: Annotated[str, Field(min_length=1, max_length=500)] = Field(
        "default", description="'default' (pipeline.robot.model.load_default_robot) or a URDF path on the server")
    camera_mount: CameraMount = Field(default_factory=CameraMount)
    map_id: DbId | None = None
    target_door_id: DbId | None = Field(None, description="door the live stream tracks")
    M: Matrix4 | None = Field(None, description="last known base pose X_WM")
    a: Joints7 | None = None


class RobotUpdate(Strict):
    name: Name | None = None
    urdf: Annotated[str, Field(min_length=1, max_length=500)] | None = None
    camera_mount: CameraMount | None = None
    map_id: DbId | None = None
    target_door_id: DbId | None = None
    M: Matrix4 | None = None
    a: Joints7 | None = None
    version: int | None = Field(None, ge=0, le=2**31 - 1, description="expected current version (or send If-Match)")


class KeepFrame(Strict):
    """POST /api/robots/{id}/captures: the robot's latest live frame kept as a capture."""
    name: Name | None = Field(None, description="the capture's name (default: the robot's name and the time)")


class RobotPublic(BaseModel):
    id: int
    name: str
    urdf: str
    camera_mount: dict[str, Any]
    map_id: int | None
    target_door_id: int | None
    M: list[list[float]] | None
    a: list[float] | None
    state: dict[str, Any] = Field(description="live state: connected, fps, frames, replans, last_estimate, ...")
    version: int
    created_at: datetime
    updated_at: datetime


# ---------------------------------------------------------------- captures
class CapturePublic(BaseModel):
    id: int
    name: str
    source: str = Field(description="npz | png | rosbag | live (a kept live frame) | sim (the demo's captures)")
    robot_id: int | None
    map_id: int | None
    sha256: str
    size_bytes: int
    n_frames: int
    width: int
    height: int
    depth_scale: float
    K: list[list[float]]
    has_pose: bool
    X_WC: list[list[list[float]]] | None = Field(None, description="camera pose per frame (l, 4, 4); null: W = C")
    cloud_points: int
    created_at: datetime


class BagTopic(BaseModel):
    topic: str
    msgtype: str
    count: int


class BagTopicsPublic(BaseModel):
    topics: list[BagTopic]
    suggested: dict[str, str | None] = Field(description="color_topic, depth_topic, info_topic guesses")


# ---------------------------------------------------------------- detections
class CaptureDetectionCreate(Strict):
    """How to detect: the body of POST /captures/{id}/detect (no door), and with capture_id of POST /doors/{id}/detect."""

    frame_index: int | None = Field(None, ge=0, le=100_000, description="use one frame; default: all frames of the capture")
    method: Literal["refined", "paper"] | None = None
    detector: Literal["prior", "torch"] | None = Field(
        None, description="box source; default: the server's default_detector (without a door: torch, the prior "
        "box needs the mapped handle)")
    config: dict[str, Scalar] = Field(default_factory=dict, description="DetectConfig fields to override")


class DetectionCreate(CaptureDetectionCreate):
    capture_id: DbId


# the most captures one detect-batch job takes (its params list them all)
MAX_BATCH_CAPTURES = 10_000


class DetectBatchParams(CaptureDetectionCreate):
    """The params of a ``detect-batch`` job: which stored captures (``capture_ids``, and/or the captures
    list's filters ``map_id`` / ``robot_id``: a capture must match every one given), against which door
    (``door_id``: that door's spec is the prior, as POST /doors/{id}/detect; none: no map, as POST
    /captures/{id}/detect), and the single endpoints' detection options."""

    capture_ids: list[DbId] | None = Field(None, min_length=1, max_length=MAX_BATCH_CAPTURES)
    map_id: DbId | None = None
    robot_id: DbId | None = None
    door_id: DbId | None = None


class DetectionPublic(BaseModel):
    id: int
    door_id: int | None = Field(description="the door whose spec was the prior; null: detected without a door (no map)")
    capture_id: int | None
    door_version: int | None = Field(description="the door's version at detection; null without a door")
    face: str | None
    found: bool
    reason: str
    estimate: dict[str, Any] = Field(description="the contract's estimate JSON")
    config: dict[str, Any]
    prior_X_WH: list[list[float]] | None
    distance_m: float | None = Field(description="|p_WH(estimate) - p_WH(prior)| [m]")
    angle_rad: float | None = Field(description="rotation angle between estimated and prior X_WH [rad]")
    se3_distance_m: float | None
    applied_at: datetime | None
    applied_door_id: int | None = Field(description="the door it was applied to (null: not applied, or that door "
                                        "was deleted)")
    applied_door_version: int | None
    created_at: datetime


class DetectionApply(Strict):
    target: Literal["handle", "door", "both"] = Field(
        "handle", description="handle: X_DH := X_WD^-1 X_WH(estimate); door: level X_WD, turn it to the estimated "
        "face normal and shift it in the floor plane so the prior handle meets the estimate; both: door, then X_DH "
        "absorbs the rest")
    version: int | None = Field(None, ge=0, le=2**31 - 1, description="the door's current version (or send If-Match)")
    door_id: DbId | None = Field(None, description="the door to write into: required for a detection made without a "
                                 "door (its face is then the one whose normal faces the estimate's); for a detection "
                                 "against a door it may only name that door")


# ---------------------------------------------------------------- plans
def _plan_setting_fields() -> dict:
    """The settable PlanConfig fields as pydantic fields, their ranges from pipeline.planning.plan_bounds
    (the planner checks the same again): unset ones keep the planner's defaults."""
    fields: dict[str, Any] = {}
    for name in plan_bounds.USER_SETTINGS:
        if name in plan_bounds.SCALAR_BOUNDS:
            low, high, unit, kind = plan_bounds.SCALAR_BOUNDS[name]
            extra = {"allow_inf_nan": False} if kind == "float" else {}
            note = "; null: the robot's" if name in plan_bounds.OPTIONAL else ""
            if name == "accel_fraction":
                note = f"; 0: no acceleration pass, else at least {plan_bounds.ACCEL_FRACTION_MIN:g}"
            kind_type = Annotated[float if kind == "float" else int, Field(ge=low, le=high, strict=True, **extra)]
            typ = kind_type | None if name in plan_bounds.OPTIONAL else kind_type
            fields[name] = (typ, Field(None, description=f"{plan_bounds.range_text(low, high, unit)}{note}"))
        elif name in plan_bounds.TUPLE_BOUNDS:
            low, high, unit, least, most = plan_bounds.TUPLE_BOUNDS[name]
            item = Annotated[float, Field(ge=low, le=high, strict=True, allow_inf_nan=False)]
            if name == "base_offsets_m":
                item = Annotated[list[item], Field(min_length=2, max_length=2)]
            what = "(back, lateral) pairs" if name == "base_offsets_m" else "values"
            fields[name] = (Annotated[list[item], Field(min_length=least, max_length=most)],
                            Field(None, description=f"{least} to {most} {what}, each in {plan_bounds.range_text(low, high, unit)}"))
        else:
            typ = Annotated[bool, Field(strict=True)]
            fields[name] = (typ | None if name in plan_bounds.OPTIONAL_FLAGS else typ, Field(None))
    return fields


PlanSettings = create_model(
    "PlanSettings", __config__=ConfigDict(extra="forbid"),
    __doc__="PlanConfig fields to override (pipeline/planning/door_plan.py), each within its range; the "
            "service's plan time limit applies to every plan.", **_plan_setting_fields())


class PlanCreate(Strict):
    face: Literal["+y", "-y"] | None = None
    robot_id: DbId | None = None
    base_start_xytheta: PlanarPose | None = Field(
        None, description=f"base start (x [m], y [m], theta [rad]) in W, |x|, |y| <= {MAX_WORLD_EXTENT_M:g} m, "
        "|theta| <= 2π, within 50 m of the door's hinge; default: the robot's last known M")
    q_start: Joints7 | None = None
    config: PlanSettings = Field(default_factory=PlanSettings, description="PlanConfig fields to override")


class PlanSummary(BaseModel):
    id: int
    door_id: int
    door_version: int
    robot_id: int | None
    face: str | None
    status: str = Field(description="ok | refused")
    reason: str
    colliding_part: str | None
    n_waypoints: int
    duration_s: float
    trigger: str = Field(description="request | replan")
    request: dict[str, Any]
    created_at: datetime


class PlanPublic(PlanSummary):
    result: dict[str, Any] = Field(description="PlanResult.to_json()")


class PlanCursor(Strict):
    t_s: float = Field(ge=0.0, allow_inf_nan=False, description="time along the plan's trajectory [s], 0..duration_s")


class PlanCursorPublic(BaseModel):
    plan_id: int
    t_s: float
    phase: str = Field(description="the phase of the segment at t_s")


# ---------------------------------------------------------------- jobs
JobKind = Literal["eval", "bench", "bench-plan", "train-detector", "eval-detector", "verify-blobs", "detect-batch"]
# a job parameter: a command option's value; detect-batch also takes a list (capture_ids) and a mapping (config)
JobParam = Scalar | list[Scalar] | dict[str, Scalar]


class JobCreate(Strict):
    kind: JobKind
    params: dict[str, JobParam] = Field(
        default_factory=dict, description="command options, e.g. {'n': 100, 'seed': 0} -> --n 100 --seed 0; "
        "detect-batch: DetectBatchParams, e.g. {'capture_ids': [1, 2], 'door_id': 3}")


class JobPublic(BaseModel):
    id: int
    kind: str
    params: dict[str, Any]
    status: str = Field(description="queued | running | succeeded | failed | cancelled")
    progress: float = Field(description="[0, 1]")
    message: str
    result: dict[str, Any] | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class HealthPublic(BaseModel):
    status: str
    version: str
    database: str
    auth_required: bool
    max_upload_mb: float
    viser: dict[str, Any]
    foxglove: dict[str, Any] = Field(default_factory=dict,
                                     description="the live Foxglove WebSocket server: enabled, port, url (ws://)")
    pipeline: dict[str, bool] = Field(description="which pipeline stages this build has (module present)")
    worker: dict[str, Any] = Field(default_factory=dict,
                                   description="the service worker that answered: id, pid, primary (runs the 3D "
                                   "view, Foxglove, the demo robot), workers (ids of those alive on this database)")


# ---------------------------------------------------------------- trials
TrialMode = Literal["perception", "prior", "oracle"]


class TrialCreate(Strict):
    mode: TrialMode = Field("perception", description="perception: look, detect, replan (the paper's loop); prior: "
                            "execute the plan blind; oracle: the true door declared known (a stored plan: as prior)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="draws the door's dynamics and the robot's errors")
    detector: Literal["torch", "prior"] = Field(
        "torch", description="perception mode's handle detector: torch (the learned one) or prior (projection of "
        "the mapped handle)")
    realtime: bool = Field(False, description="hold the simulation to the wall clock (the live view runs at real "
                           "speed; the job then takes at least the trial's simulated time)")


class TrialPublic(BaseModel):
    id: int
    plan_id: int | None
    door_id: int
    door_version: int
    robot_id: int | None
    job_id: int | None
    face: str
    mode: str
    seed: int
    detector: str
    status: str = Field(description="queued | running | finished | error | cancelled")
    message: str
    progress: float = Field(description="[0, 1]: the plan's clock over its duration while running")
    success: bool | None = Field(description="finished: the leaf reached the success angle (TrialResult.success)")
    cause: str = Field(description="why it did not open ('' when it did)")
    time_to_open_s: float | None
    peak_force_n: float | None = Field(description="largest filtered hand force while opening [N]")
    result: dict[str, Any] | None = Field(description="TrialResult.to_json()")
    has_record: bool = Field(description="the time series is stored: record.npz, record.json, recording.mcap")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


Matrix = list[list[float]]


class TrialFramePublic(BaseModel):
    """What the robot saw at one look of a trial (``pipeline.execution.trial_frames.TrialFrame``)."""

    index: int = Field(description="the frame's place in the trial's list: GET .../frames/{index}/image.jpg")
    image_url: str = Field(description="its image (JPEG, width x height)")
    stage: str = Field(description="look (the first look, from the standoff) | refine (the close second look)")
    t_s: float = Field(description="sim time of the capture [s], on the record's clock")
    frame_index: int = Field(description="which frame of the look's capture this is (the estimate's reference frame)")
    width: int = Field(description="image width [px] (downscaled from the capture's)")
    height: int = Field(description="image height [px]")
    jpeg_bytes: int = Field(description="size of the JPEG [bytes]")
    K: Matrix = Field(description="intrinsics of this image (3x3, scaled with it)")
    X_WC: Matrix = Field(description="the camera pose the robot believed (in the W it believes it is in)")
    X_WC_true: Matrix = Field(description="the camera pose it truly had (the image was rendered from it)")
    found: bool = Field(description="the estimate found the handle")
    reason: str = Field(description="the estimate's reason (why not, when not found)")
    X_WH: Matrix | None = Field(description="the estimated grasp frame (null when not found)")
    X_WH_true: Matrix = Field(description="the true grasp frame in W")
    X_WH_true_believed: Matrix = Field(description="the true grasp frame in the W the robot believes it is in")
    error_mm: float | None = Field(description="|estimate - true grasp point| in the robot's believed W [mm] "
                                   "(the trial's estimate_error_mm); null when not found")
    error_in_W_mm: float | None = Field(description="|estimate - true grasp point| in W (localisation included) [mm]")
    sigma_p_m: float | None = Field(description="the estimate's believed 1-sigma position error [m]")
    box_xyxy: list[float] | None = Field(description="the detector's box in this image [px]")
    box_source: str | None = Field(description="where the box came from (prior, detector, scale:640, tile, ...)")
    box_score: float | None = Field(description="the box's score in [0, 1]")
    uv_true: list[float] | None = Field(description="the true grasp point in this image [px] (through the true camera)")
    uv_estimate: list[float] | None = Field(description="the estimate in this image [px] (through the believed "
                                            "camera, as the camera saw it)")
