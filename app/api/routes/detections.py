"""Detections: run detect_handle on a capture against a door's prior, or without a door (no map); apply a
result to a door explicitly."""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
from fastapi import APIRouter, Query, Request, Response
from sqlalchemy import select

from app.api.deps import (
    IfMatch, Limit, Offset, PathId, QueryId, SessionDep, SettingsDep, check_version, etag, expected_version)
from app.api.routes.captures import get_capture_or_404
from app.api.routes.doors import get_door_or_404, publish_door
from app.core.errors import ApiError, invalid
from app.db.models import DetectionRow
from app.schemas import (CaptureDetectionCreate, DetectionApply, DetectionCreate, DetectionPublic, DoorPublic,
                         ErrorPublic)
from app.services import detection as det
from app.services.detect_batch import made_by_job
from app.services.records import detection_public, door_public

router = APIRouter(prefix="/detections", tags=["detections"], responses={404: {"model": ErrorPublic}})
door_router = APIRouter(prefix="/doors", tags=["detections"], responses={404: {"model": ErrorPublic}})
capture_router = APIRouter(prefix="/captures", tags=["detections"], responses={404: {"model": ErrorPublic}})


@door_router.post("/{door_id}/detect", response_model=DetectionPublic, status_code=201,
                  responses={422: {"model": ErrorPublic}, 501: {"model": ErrorPublic}})
def detect(door_id: PathId, body: DetectionCreate, request: Request, session: SessionDep, settings: SettingsDep):
    """Estimate the handle in a stored capture, with the door's spec as the prior; the estimate is stored."""
    door_row = get_door_or_404(session, door_id)
    capture_row = get_capture_or_404(session, body.capture_id)
    row = det.detect_and_store(session, request.app.state.services, settings, capture_row, body, door_row)
    return detection_public(row)


@capture_router.post("/{capture_id}/detect", response_model=DetectionPublic, status_code=201,
                     responses={422: {"model": ErrorPublic}, 501: {"model": ErrorPublic}})
def detect_without_door(capture_id: PathId, body: CaptureDetectionCreate, request: Request, session: SessionDep,
                        settings: SettingsDep):
    """Estimate the handle in a stored capture without a door (no map): the learned detector boxes the handle
    and the door plane is fitted around the box. The detection is stored with door_id null and no prior
    (face, prior_X_WH, distance_m, angle_rad, se3_distance_m, door_version null). ``detector`` defaults to
    torch; prior is refused (422: the prior box is the mapped handle). To write it into a door, apply it
    naming the door (POST /detections/{id}/apply with door_id)."""
    capture_row = get_capture_or_404(session, capture_id)
    row = det.detect_and_store(session, request.app.state.services, settings, capture_row, body)
    return detection_public(row)


@router.get("", response_model=list[DetectionPublic])
def list_detections(session: SessionDep, door_id: QueryId = None, capture_id: QueryId = None,
                    has_door: bool | None = Query(None, description="true: only detections against a door; "
                                                  "false: only those made without a door (no map)"),
                    job_id: QueryId = None, limit: Limit = 100, offset: Offset = 0):
    """``job_id``: the detections a detect-batch job stored (they arrive while it runs)."""
    q = select(DetectionRow).order_by(DetectionRow.id)
    if job_id is not None:
        q = q.where(made_by_job(job_id))
    if door_id is not None:
        q = q.where(DetectionRow.door_id == door_id)
    if has_door is not None:
        q = q.where(DetectionRow.door_id.is_not(None) if has_door else DetectionRow.door_id.is_(None))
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
    """Write the estimated grasp frame into a door's a-priori X_DH (and X_WD for target door/both).

    The door is the detection's own; ``door_id`` may only repeat it (422 otherwise: the detection's face and
    offsets are relative to that door's prior). A detection made without a door (no map) has no door to
    write into: it is refused (422, field door_id) unless the request names the door, and then the face
    written is that door's face whose outward normal points toward the estimate's n_W (the side the camera
    saw). Needs that door's current version (If-Match or body ``version``); bumps it; a detection applies
    once (applied_door_id, applied_door_version record where it went).
    """
    row = get_detection_or_404(session, detection_id)
    door_row = get_door_or_404(session, det.apply_door_id(row, body.door_id))
    check_version(door_row.version, expected_version(if_match, body.version), f"door {door_row.id}")
    if not row.found or row.estimate.get("X_WH") is None:
        raise ApiError(422, f"detection_id: detection {detection_id} found no handle ({row.reason})", "detection_id")
    if row.applied_at is not None:
        raise ApiError(409, f"detection_id: detection {detection_id} was already applied "
                            f"(door {row.applied_door_id}, version {row.applied_door_version})", "detection_id")
    face = det.apply_face(row, door_row)
    try:
        spec = det.applied_spec(door_row.spec, face, np.asarray(row.estimate["X_WH"], dtype=float), body.target)
    except ValueError as exc:
        raise invalid(str(exc), prefix="spec") from None
    door_row.spec = spec
    session.flush()  # bumps the door's version, inside this transaction
    row.applied_at = datetime.now(timezone.utc)
    row.applied_door_id = door_row.id
    row.applied_door_version = door_row.version
    session.commit()
    response.headers.update(etag(door_row.version))
    publish_door(door_row, "updated")
    return door_public(door_row)
