"""Detections: run detect_handle on a capture against a door's prior; apply a result to the door explicitly."""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
from fastapi import APIRouter, Request, Response
from sqlalchemy import select

from app.api.deps import (
    IfMatch, Limit, Offset, PathId, QueryId, SessionDep, SettingsDep, check_version, etag, expected_version)
from app.api.routes.captures import get_capture_or_404
from app.api.routes.doors import get_door_or_404, publish_door
from app.core.errors import ApiError, invalid
from app.db.models import DetectionRow
from app.schemas import DetectionApply, DetectionCreate, DetectionPublic, DoorPublic, ErrorPublic
from app.services import detection as det
from app.services import events
from app.services.doors import spec_of
from app.services.records import detection_public, door_public

router = APIRouter(prefix="/detections", tags=["detections"], responses={404: {"model": ErrorPublic}})
door_router = APIRouter(prefix="/doors", tags=["detections"], responses={404: {"model": ErrorPublic}})


@door_router.post("/{door_id}/detect", response_model=DetectionPublic, status_code=201,
                  responses={422: {"model": ErrorPublic}, 501: {"model": ErrorPublic}})
def detect(door_id: PathId, body: DetectionCreate, request: Request, session: SessionDep, settings: SettingsDep):
    """Estimate the handle in a stored capture, with the door's spec as the prior; the estimate is stored."""
    door_row = get_door_or_404(session, door_id)
    capture_row = get_capture_or_404(session, body.capture_id)
    if body.frame_index is not None and body.frame_index >= capture_row.n_frames:
        raise ApiError(422, f"frame_index: capture {capture_row.id} has {capture_row.n_frames} frame(s)", "frame_index")
    door = spec_of(door_row.spec)
    if not door.handles:
        raise ApiError(422, f"door_id: door {door_id} has no handles to look for", "door_id")
    try:
        config = det.make_config(body.method, body.config)
    except ValueError as exc:
        raise invalid(str(exc)) from None
    capture = request.app.state.services.captures.get(capture_row.sha256)
    if body.frame_index is not None:
        capture = capture.frame(body.frame_index)
    detector_name = body.detector or settings.default_detector
    try:
        estimate = det.run_detect(capture, door, detector_name=detector_name, config=config)
    except ValueError as exc:
        raise invalid(str(exc)) from None
    est_json = estimate.to_json()
    if body.frame_index is not None and est_json.get("frame_index") is not None:
        est_json["frame_index"] = body.frame_index  # index into the stored capture, not the one-frame slice
    cmp = det.compare_to_prior(door, estimate, settings.replan_w_m_per_rad)
    row = DetectionRow(door_id=door_id, capture_id=capture_row.id, door_version=door_row.version, face=cmp["face"],
                       found=bool(estimate.found), reason=str(estimate.reason or ""), estimate=est_json,
                       config={"method": config.method, "detector": detector_name, "frame_index": body.frame_index,
                               **body.config},
                       prior_X_WH=cmp["prior_X_WH"], distance_m=cmp["distance_m"], angle_rad=cmp["angle_rad"],
                       se3_distance_m=cmp["se3_distance_m"])
    session.add(row)
    session.commit()
    public = detection_public(row)
    events.publish("detection.created", {"detection_id": row.id, "door_id": door_id, "capture_id": capture_row.id,
                                         "estimate": est_json, "prior_X_WH": cmp["prior_X_WH"],
                                         "cluster_points_W": det.cluster_points_W(capture, estimate),
                                         "distance_m": cmp["distance_m"], "angle_rad": cmp["angle_rad"]})
    return public


@router.get("", response_model=list[DetectionPublic])
def list_detections(session: SessionDep, door_id: QueryId = None, capture_id: QueryId = None,
                    limit: Limit = 100, offset: Offset = 0):
    q = select(DetectionRow).order_by(DetectionRow.id)
    if door_id is not None:
        q = q.where(DetectionRow.door_id == door_id)
    if capture_id is not None:
        q = q.where(DetectionRow.capture_id == capture_id)
    return [detection_public(r) for r in session.scalars(q.offset(offset).limit(limit))]


def get_detection_or_404(session, detection_id: int) -> DetectionRow:
    row = session.get(DetectionRow, detection_id)
    if row is None:
        raise ApiError(404, f"detection_id: detection {detection_id} not found", "detection_id")
    return row


@router.get("/{detection_id}", response_model=DetectionPublic)
def get_detection(detection_id: PathId, session: SessionDep):
    return detection_public(get_detection_or_404(session, detection_id))


@router.post("/{detection_id}/apply", response_model=DoorPublic,
             responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}, 428: {"model": ErrorPublic}})
def apply_detection(detection_id: PathId, body: DetectionApply, session: SessionDep, response: Response,
                    if_match: IfMatch = None):
    """Write the estimated grasp frame into the door's a-priori X_DH (and X_WD for target door/both).

    Needs the door's current version (If-Match or body ``version``); bumps it; a detection applies once.
    """
    row = get_detection_or_404(session, detection_id)
    door_row = get_door_or_404(session, row.door_id)
    check_version(door_row.version, expected_version(if_match, body.version), f"door {door_row.id}")
    if not row.found or row.estimate.get("X_WH") is None:
        raise ApiError(422, f"detection_id: detection {detection_id} found no handle ({row.reason})", "detection_id")
    if row.applied_at is not None:
        raise ApiError(409, f"detection_id: detection {detection_id} was already applied "
                            f"(door version {row.applied_door_version})", "detection_id")
    if row.face is None:
        raise ApiError(422, "face: the detection is not tied to a face of the door", "face")
    try:
        spec = det.applied_spec(door_row.spec, row.face, np.asarray(row.estimate["X_WH"], dtype=float), body.target)
    except ValueError as exc:
        raise invalid(str(exc), prefix="spec") from None
    door_row.spec = spec
    session.flush()  # bumps the door's version, inside this transaction
    row.applied_at = datetime.now(timezone.utc)
    row.applied_door_version = door_row.version
    session.commit()
    response.headers.update(etag(door_row.version))
    publish_door(door_row, "updated")
    return door_public(door_row)
