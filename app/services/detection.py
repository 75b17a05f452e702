"""Detection around pipeline.perception.detect.detect_handle: run it on a stored capture (against a door's
prior, or without a door: no map), store it, compare with the prior, and (only when asked) write the
refined pose back into the door spec."""

from __future__ import annotations

import dataclasses

import numpy as np

from app.core.errors import ApiError, invalid
from app.db.models import CaptureRow, DetectionRow, DoorRow
from app.schemas import CaptureDetectionCreate
from app.services import events
from app.services.doors import spec_of
from app.services.pipeline_bridge import load_detector, require
from pipeline.geometry.se3 import invert, make_transform, rotation_angle, se3_distance
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec, door_spec_to_dict, parse_door_spec
from pipeline.perception.estimate import HandleEstimate


def make_config(method: str | None, overrides: dict):
    """DetectConfig with the given field overrides; ValueError names an unknown or mistyped field."""
    DetectConfig = require("pipeline.perception.config", "DetectConfig")
    base = DetectConfig()
    fields = {f.name: f for f in dataclasses.fields(base)}
    values = {}
    for name, value in overrides.items():
        if name not in fields or dataclasses.is_dataclass(getattr(base, name)):
            raise ValueError(f"config.{name}: not a settable DetectConfig field")
        current = getattr(base, name)
        if isinstance(current, bool):
            if not isinstance(value, bool):
                raise ValueError(f"config.{name}: expected true or false")
        elif isinstance(current, (int, float)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"config.{name}: expected a finite number")
            if isinstance(current, int) and not float(value).is_integer():
                raise ValueError(f"config.{name}: expected an integer")
            if abs(value) > 1e6:
                raise ValueError(f"config.{name}: {value} is beyond any sensible setting (|value| <= 1e6)")
            value = type(current)(value)
        elif isinstance(current, str) and not isinstance(value, str):
            raise ValueError(f"config.{name}: expected a string")
        values[name] = value
    if method is not None:
        values["method"] = method
    try:
        return dataclasses.replace(base, **values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"config: {exc}") from None


def run_detect(capture: Capture, door: DoorSpec | None, *, detector_name: str, config) -> HandleEstimate:
    detect_handle = require("pipeline.perception.detect", "detect_handle")
    return detect_handle(capture, door, load_detector(detector_name), config)


NO_PRIOR = {"face": None, "prior_X_WH": None, "distance_m": None, "angle_rad": None, "se3_distance_m": None}


@dataclasses.dataclass(frozen=True)
class DetectionRequest:
    """What to detect with, checked: the door row and its spec (None: no map), the detector by name, the
    DetectConfig, the one frame to use (None: all) and the request's config overrides (stored with the row)."""

    door_row: DoorRow | None
    door: DoorSpec | None
    detector_name: str
    config: object
    frame_index: int | None
    overrides: dict


def resolve_request(settings, options: CaptureDetectionCreate, door_row: DoorRow | None = None) -> DetectionRequest:
    """The request's door, detector and config, or an ApiError (422 naming the field) saying what is wrong
    with them. The detector defaults to the server's ``default_detector`` against a door, to torch without
    one (the prior box is the mapped handle, so it is refused there)."""
    door = None
    if door_row is not None:
        door = spec_of(door_row.spec)
        if not door.handles:
            raise ApiError(422, f"door_id: door {door_row.id} has no handles to look for", "door_id")
        detector_name = options.detector or settings.default_detector
    elif options.detector == "prior":
        raise ApiError(422, "detector: without a door the prior box has no mapped handle to project; "
                            "use torch (the learned detector) or detect against a door", "detector")
    else:
        detector_name = options.detector or "torch"
    try:
        config = make_config(options.method, options.config)
    except ValueError as exc:
        raise invalid(str(exc)) from None
    return DetectionRequest(door_row, door, detector_name, config, options.frame_index, dict(options.config))


def check_frame_index(capture_row: CaptureRow, frame_index: int | None) -> None:
    if frame_index is not None and frame_index >= capture_row.n_frames:
        raise ApiError(422, f"frame_index: capture {capture_row.id} has {capture_row.n_frames} frame(s)",
                       "frame_index")


def detect_and_store(session, services, settings, capture_row: CaptureRow, options: CaptureDetectionCreate,
                     door_row: DoorRow | None = None) -> DetectionRow:
    """Run detect_handle on a stored capture, with ``door_row``'s spec as the prior or, when it is None,
    without a door (no map: the plane is fitted around the learned detector's box; there is no prior, so
    face, prior_X_WH, the offsets and door_version stay null). Stores the detection, publishes
    ``detection.created`` and returns the row. Bad input raises ApiError (422 naming the field)."""
    check_frame_index(capture_row, options.frame_index)
    request = resolve_request(settings, options, door_row)
    detect_in_capture = require("pipeline.perception.capture_detect", "detect_in_capture")
    try:
        detection = detect_in_capture(services.captures.get(capture_row.sha256), request.door,
                                      load_detector(request.detector_name), request.config, request.frame_index)
    except ValueError as exc:
        raise invalid(str(exc)) from None
    row = detection_row(settings, request, capture_row.id, detection)
    session.add(row)
    session.commit()
    publish_detection(row, detection)
    return row


def detection_row(settings, request: DetectionRequest, capture_id: int, detection, job_id: int | None = None
                  ) -> DetectionRow:
    """The row a detection is stored as (not added to a session); ``job_id``: the batch job that made it,
    recorded in its ``config`` (a detection made by a request has none)."""
    door, door_row, estimate = request.door, request.door_row, detection.estimate
    cmp = compare_to_prior(door, estimate, settings.replan_w_m_per_rad) if door is not None else NO_PRIOR
    config = {"method": request.config.method, "detector": request.detector_name,
              "frame_index": request.frame_index, **request.overrides}
    if job_id is not None:
        config["job_id"] = job_id
    return DetectionRow(door_id=door_row.id if door_row is not None else None, capture_id=capture_id,
                        door_version=door_row.version if door_row is not None else None, face=cmp["face"],
                        found=bool(estimate.found), reason=str(estimate.reason or ""),
                        estimate=detection.estimate_json, config=config, prior_X_WH=cmp["prior_X_WH"],
                        distance_m=cmp["distance_m"], angle_rad=cmp["angle_rad"],
                        se3_distance_m=cmp["se3_distance_m"], job_id=job_id)


def publish_detection(row: DetectionRow, detection) -> None:
    """``detection.created`` for a committed row (the 3D view draws the cluster, the console lists it)."""
    events.publish("detection.created", {"detection_id": row.id, "door_id": row.door_id, "capture_id": row.capture_id,
                                         "estimate": detection.estimate_json, "prior_X_WH": row.prior_X_WH,
                                         "cluster_points_W": detection.cluster_points_W,
                                         "distance_m": row.distance_m, "angle_rad": row.angle_rad})


def apply_door_id(row: DetectionRow, requested: int | None) -> int:
    """The door an apply request writes into: the detection's own door (``requested`` may only repeat it), or
    for a detection made without a door the one the request names; otherwise a 422 saying why."""
    if row.door_id is None:
        if requested is None:
            raise ApiError(422, f"door_id: detection {row.id} was made without a door (no map), so there is no "
                                "door to write it into; name one (body door_id)", "door_id")
        return requested
    if requested is not None and requested != row.door_id:
        raise ApiError(422, f"door_id: detection {row.id} was made against door {row.door_id}'s prior; it applies "
                            f"only to that door (detect on door {requested} to refine it)", "door_id")
    return row.door_id


def apply_face(row: DetectionRow, door_row: DoorRow) -> str:
    """The face an apply writes: the detection's (against a door), or for a door-less detection the face of
    ``door_row`` whose outward normal points toward the estimate's n_W (the side the camera saw)."""
    if row.door_id is not None:
        if row.face is None:
            raise ApiError(422, "face: the detection is not tied to a face of the door", "face")
        return row.face
    door = spec_of(door_row.spec)
    face = face_toward(door, row.estimate.get("n_W"))
    if face is None:
        raise ApiError(422, f"door_id: door {door_row.id} has no handles to write the estimate into", "door_id")
    return face


def seen_face(door: DoorSpec, estimate: HandleEstimate) -> str | None:
    """The door face whose outward normal points toward the camera (the estimate's n_W)."""
    return face_toward(door, estimate.n_W)


def face_toward(door: DoorSpec, n_W) -> str | None:
    """The face (of those with a handle) whose outward normal in W is closest to ``n_W``; the first
    handle's face when n_W is None; None without handles."""
    if not door.handles:
        return None
    if n_W is None:
        return door.handles[0].face
    R_WD = np.asarray(door.X_WD)[:3, :3]
    scores = {h.face: float((R_WD @ h.normal_D) @ np.asarray(n_W, dtype=float)) for h in door.handles}
    return max(scores, key=scores.get)


def compare_to_prior(door: DoorSpec, estimate: HandleEstimate, w_m_per_rad: float) -> dict:
    """Face, prior X_WH and the estimate's offset from it (distance [m], angle [rad], se3_distance [m])."""
    face = seen_face(door, estimate)
    out = {"face": face, "prior_X_WH": None, "distance_m": None, "angle_rad": None, "se3_distance_m": None}
    handle = door.handle_on(face) if face else None
    if handle is None:
        return out
    X_WH_prior = np.asarray(door.X_WD) @ np.asarray(handle.X_DH)
    out["prior_X_WH"] = X_WH_prior.tolist()
    if estimate.found and estimate.X_WH is not None:
        X_WH = np.asarray(estimate.X_WH)
        out["distance_m"] = float(np.linalg.norm(X_WH[:3, 3] - X_WH_prior[:3, 3]))
        out["angle_rad"] = float(rotation_angle(X_WH_prior[:3, :3].T @ X_WH[:3, :3]))
        out["se3_distance_m"] = float(se3_distance(X_WH_prior, X_WH, w_m_per_rad))
    return out


def applied_spec(spec: dict, face: str, X_WH_est: np.ndarray, target: str) -> dict:
    """The door spec after writing the estimate in; ValueError if the result is not a valid spec.

    handle: X_DH := X_WD^-1 X_WH.  door: X_WD is levelled (+z up), turned so that the face normal is the
    estimate's horizontal part, and shifted in the floor plane so that the prior grasp point lands on
    the estimated one in x, y (its height above the floor is kept).  both: door, then handle.
    """
    door = parse_door_spec(spec)
    handle = door.handle_on(face)
    if handle is None:
        raise ValueError(f"face: door {door.name!r} has no handle on face {face}")
    X_WD = np.asarray(door.X_WD, dtype=float)
    X_DH = np.asarray(handle.X_DH, dtype=float)
    if target in ("door", "both"):
        # A real door stands upright: the new X_WD is levelled, its face normal the estimate's horizontal part.
        n_est = X_WH_est[:3, 2].copy()
        n_est[2] = 0.0
        if np.linalg.norm(n_est) < 1e-6:
            raise ValueError("X_WH: the estimated face normal is vertical; cannot place the door from it")
        y_D = n_est / np.linalg.norm(n_est) * (1.0 if face == "+y" else -1.0)
        z_D = np.array([0.0, 0.0, 1.0])
        R_new = np.column_stack([np.cross(y_D, z_D), y_D, z_D])
        p_grasp_prior = R_new @ X_DH[:3, 3] + X_WD[:3, 3]
        shift = X_WH_est[:3, 3] - p_grasp_prior
        shift[2] = 0.0
        X_WD = make_transform(R_new, X_WD[:3, 3] + shift)
    if target in ("handle", "both"):
        X_DH = invert(X_WD) @ X_WH_est
    handles = [dataclasses.replace(h, X_DH=X_DH) if h.face == face else h for h in door.handles]
    new = door_spec_to_dict(dataclasses.replace(door, X_WD=X_WD, handles=tuple(handles)))
    return door_spec_to_dict(parse_door_spec(new))
