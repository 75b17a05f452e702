"""Robots: URDF reference, camera mount, last known base pose M and arm joints a, live state."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request, Response
from sqlalchemy import select

from app.api.deps import (BlobsDep, IfMatch, Limit, Offset, PathId, SessionDep, SettingsDep, check_version, etag,
                          expected_version)
from app.core.errors import ApiError, invalid
from app.db.models import DoorRow, MapRow, RobotRow
from app.schemas import CapturePublic, ErrorPublic, KeepFrame, RobotCreate, RobotPublic, RobotUpdate
from app.services import events, live_capture
from app.services.records import robot_public
from pipeline.geometry.se3 import validate_transform
from pipeline.io.door_spec import MAX_WORLD_EXTENT_M

router = APIRouter(prefix="/robots", tags=["robots"], responses={404: {"model": ErrorPublic}})


def get_robot_or_404(session, robot_id: int) -> RobotRow:
    row = session.get(RobotRow, robot_id)
    if row is None:
        raise ApiError(404, f"robot_id: robot {robot_id} not found", "robot_id")
    return row


def _validate_refs(session, map_id, target_door_id) -> None:
    if map_id is not None and session.get(MapRow, map_id) is None:
        raise ApiError(422, f"map_id: map {map_id} not found", "map_id")
    if target_door_id is not None and session.get(DoorRow, target_door_id) is None:
        raise ApiError(422, f"target_door_id: door {target_door_id} not found", "target_door_id")


# the camera sits on the robot: its optical frame within this of the frame it is fixed to [m]
MAX_CAMERA_OFFSET_M = 5.0


def _pose(value, field: str, max_translation_m: float = MAX_WORLD_EXTENT_M):
    if value is None:
        return None
    try:
        return validate_transform(np.asarray(value, dtype=float), field, max_translation_m=max_translation_m).tolist()
    except ValueError as exc:
        raise invalid(str(exc)) from None


def _mount(mount) -> dict:
    data = mount.model_dump()
    data["X_PC"] = _pose(data["X_PC"], "camera_mount.X_PC", MAX_CAMERA_OFFSET_M)
    return data


@router.get("", response_model=list[RobotPublic])
def list_robots(session: SessionDep, limit: Limit = 100,
                offset: Offset = 0):
    return [robot_public(r) for r in session.scalars(select(RobotRow).order_by(RobotRow.id).offset(offset).limit(limit))]


@router.post("", response_model=RobotPublic, status_code=201, responses={422: {"model": ErrorPublic}})
def create_robot(body: RobotCreate, session: SessionDep, response: Response):
    _validate_refs(session, body.map_id, body.target_door_id)
    row = RobotRow(name=body.name, urdf=body.urdf, camera_mount=_mount(body.camera_mount), map_id=body.map_id,
                   target_door_id=body.target_door_id, M=_pose(body.M, "M"), a=body.a,
                   state={"connected": False, "frames": 0, "replans": 0, "fps": 0.0})
    session.add(row)
    session.commit()
    response.headers.update(etag(row.version))
    public = robot_public(row)
    events.publish("robot.state", {"robot_id": row.id, **public.model_dump(mode="json")})
    return public


@router.get("/{robot_id}", response_model=RobotPublic)
def get_robot(robot_id: PathId, request: Request, session: SessionDep, response: Response):
    row = get_robot_or_404(session, robot_id)
    response.headers.update(etag(row.version))
    public = robot_public(row)
    live = request.app.state.services.live.state_of(robot_id)
    if live is not None:  # fresher than the throttled DB copy
        public.state = live
    return public


@router.patch("/{robot_id}", response_model=RobotPublic,
              responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}, 428: {"model": ErrorPublic}})
def update_robot(robot_id: PathId, body: RobotUpdate, session: SessionDep, response: Response, if_match: IfMatch = None):
    row = get_robot_or_404(session, robot_id)
    check_version(row.version, expected_version(if_match, body.version), f"robot {robot_id}")
    fields = body.model_fields_set - {"version"}
    _validate_refs(session, body.map_id if "map_id" in fields else None,
                   body.target_door_id if "target_door_id" in fields else None)
    for name in fields:
        value = getattr(body, name)
        if name == "camera_mount":
            if value is None:
                raise ApiError(422, "camera_mount: cannot be null", "camera_mount")
            value = _mount(value)
        elif name == "M":
            value = _pose(value, "M")
        elif name in ("name", "urdf") and value is None:
            raise ApiError(422, f"{name}: cannot be null", name)
        setattr(row, name, value)
    session.commit()
    response.headers.update(etag(row.version))
    public = robot_public(row)
    events.publish("robot.state", {"robot_id": row.id, **public.model_dump(mode="json")})
    return public


@router.delete("/{robot_id}", status_code=204)
def delete_robot(robot_id: PathId, session: SessionDep, if_match: IfMatch = None):
    row = get_robot_or_404(session, robot_id)
    if if_match is not None:
        check_version(row.version, expected_version(if_match, None), f"robot {robot_id}")
    session.delete(row)
    session.commit()
    return Response(status_code=204)


@router.get("/{robot_id}/frame.jpg", response_class=Response,
            responses={200: {"content": {"image/jpeg": {}}, "description": "the latest live colour frame"},
                       404: {"model": ErrorPublic}})
def latest_frame(robot_id: PathId, request: Request, session: SessionDep):
    get_robot_or_404(session, robot_id)
    jpeg = request.app.state.services.live.latest_jpeg(robot_id)
    if jpeg is None:
        raise ApiError(404, f"robot_id: robot {robot_id} has streamed no frame since the server started", "robot_id")
    return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})


@router.get("/{robot_id}/latest", responses={200: {"description": "the latest processed live frame: seq, at, K, "
                                                                   "X_WC, image_size, estimate (with cluster_uv), "
                                                                   "prior_X_WH, distance_m, replans, fps"},
                                              404: {"model": ErrorPublic}})
def latest_view(robot_id: PathId, request: Request, session: SessionDep):
    """What the console's live view draws over ``frame.jpg`` and beside ``depth.png`` (the same frame)."""
    get_robot_or_404(session, robot_id)
    view = request.app.state.services.live.latest_view(robot_id)
    if view is None:
        raise ApiError(404, f"robot_id: robot {robot_id} has streamed no frame to this server since it started",
                       "robot_id")
    return view


@router.get("/{robot_id}/depth.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "the latest live depth, colour-mapped"},
                       404: {"model": ErrorPublic}})
def latest_depth(robot_id: PathId, request: Request, session: SessionDep):
    get_robot_or_404(session, robot_id)
    png = live_capture.latest_depth_png(request.app.state.services.live, robot_id)
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})


@router.post("/{robot_id}/captures", response_model=CapturePublic, status_code=201,
             responses={404: {"model": ErrorPublic}})
def keep_latest_frame(robot_id: PathId, request: Request, session: SessionDep, blobs: BlobsDep,
                      settings: SettingsDep, body: KeepFrame | None = None):
    """Keep the robot's latest live frame as a capture (one frame, source ``live``)."""
    robot = get_robot_or_404(session, robot_id)
    return live_capture.keep_latest_frame(request.app.state.services.live, session, blobs,
                                          request.app.state.session_factory, robot, body.name if body else None,
                                          settings.display_cloud_points)
