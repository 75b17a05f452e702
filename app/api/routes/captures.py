"""Captures: upload (.npz, PNG + 16-bit PNG + intrinsics JSON, ROS bag), frame images, display cloud."""

from __future__ import annotations

import json
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, File, Form, Path, Query, Request, Response, UploadFile
from sqlalchemy import select

from app.api.deps import BlobsDep, FormId, Limit, Offset, PathId, QueryId, SessionDep, SettingsDep
from app.core.errors import ApiError, invalid
from app.db.models import CaptureRow, MapRow, RobotRow
from app.schemas import BagTopicsPublic, CapturePublic, ErrorPublic
from app.services import captures as cap_io
from app.services import events
from app.services.ingest import ingest_capture
from app.services.limits import capture_limits, recording_limits
from app.services.records import capture_public
from app.services.storage import blob_transaction
from pipeline.io.capture import DEPTH_SCALE_RANGE_M

router = APIRouter(prefix="/captures", tags=["captures"], responses={404: {"model": ErrorPublic}})

_PNG = {200: {"content": {"image/png": {}}}, 404: {"model": ErrorPublic}}


def get_capture_or_404(session, capture_id: int) -> CaptureRow:
    row = session.get(CaptureRow, capture_id)
    if row is None:
        raise ApiError(404, f"capture_id: capture {capture_id} not found", "capture_id")
    return row


def _check_refs(session, robot_id, map_id) -> None:
    if robot_id is not None and session.get(RobotRow, robot_id) is None:
        raise ApiError(422, f"robot_id: robot {robot_id} not found", "robot_id")
    if map_id is not None and session.get(MapRow, map_id) is None:
        raise ApiError(422, f"map_id: map {map_id} not found", "map_id")


def _store(request: Request, session, blobs, settings, capture, *, name, source, raw_npz=None, robot_id=None,
           map_id=None) -> CapturePublic:
    with blob_transaction(blobs, request.app.state.session_factory) as writes:
        row, payload = ingest_capture(session, writes, capture, name=name, source=source,
                                      display_points=settings.display_cloud_points, raw_npz=raw_npz,
                                      robot_id=robot_id, map_id=map_id)
        session.commit()
    events.publish("capture.created", {"capture_id": row.id, **payload})
    return capture_public(row)


Name = Annotated[str | None, Form(max_length=200)]
OptId = FormId


@router.get("", response_model=list[CapturePublic])
def list_captures(session: SessionDep, robot_id: QueryId = None, map_id: QueryId = None,
                  limit: Limit = 100, offset: Offset = 0):
    q = select(CaptureRow).order_by(CaptureRow.id)
    if robot_id is not None:
        q = q.where(CaptureRow.robot_id == robot_id)
    if map_id is not None:
        q = q.where(CaptureRow.map_id == map_id)
    return [capture_public(r) for r in session.scalars(q.offset(offset).limit(limit))]


@router.post("", response_model=CapturePublic, status_code=201,
             responses={413: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def upload_npz(request: Request, session: SessionDep, blobs: BlobsDep, settings: SettingsDep,
               file: Annotated[UploadFile, File(description="capture bundle .npz (docs/conventions.md)")],
               name: Name = None, robot_id: OptId = None, map_id: OptId = None):
    _check_refs(session, robot_id, map_id)
    data = file.file.read()
    try:
        capture = cap_io.load_capture_bytes(data, capture_limits(settings))
    except ValueError as exc:
        raise invalid(str(exc)) from None
    return _store(request, session, blobs, settings, capture, name=name or file.filename or "capture",
                  source="npz", raw_npz=data, robot_id=robot_id, map_id=map_id)


@router.post("/png", response_model=CapturePublic, status_code=201,
             responses={413: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def upload_png(request: Request, session: SessionDep, blobs: BlobsDep, settings: SettingsDep,
               color: Annotated[UploadFile, File(description="8-bit colour PNG (or JPEG)")],
               depth: Annotated[UploadFile, File(description="16-bit depth PNG registered to colour")],
               intrinsics: Annotated[str, Form(description='JSON: {"K": 3x3} or {"fx","fy","cx","cy"}; '
                                                          'optional "depth_scale" [m/unit], "X_WC"')],
               name: Name = None, robot_id: OptId = None, map_id: OptId = None):
    _check_refs(session, robot_id, map_id)
    try:
        intr = cap_io.parse_intrinsics(json.loads(intrinsics))
    except json.JSONDecodeError as exc:
        raise ApiError(422, f"intrinsics: not valid JSON ({exc})", "intrinsics") from None
    except ValueError as exc:
        raise invalid(str(exc)) from None
    try:
        capture = cap_io.capture_from_pngs(color.file.read(), depth.file.read(), intr, capture_limits(settings))
    except ValueError as exc:
        raise invalid(str(exc)) from None
    return _store(request, session, blobs, settings, capture, name=name or color.filename or "capture",
                  source="png", robot_id=robot_id, map_id=map_id)


@router.post("/rosbag/topics", response_model=BagTopicsPublic,
             responses={413: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def rosbag_topics(settings: SettingsDep,
                  file: Annotated[UploadFile, File(description=".bag, .db3, .mcap or a zipped rosbag2 folder")]):
    """List a recording's topics (to choose colour, depth and camera_info) without storing anything."""
    try:
        return cap_io.bag_topics(file.file.read(), file.filename or "", recording_limits(settings))
    except ValueError as exc:
        raise invalid(str(exc)) from None


@router.post("/rosbag", response_model=CapturePublic, status_code=201,
             responses={413: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def upload_rosbag(request: Request, session: SessionDep, blobs: BlobsDep, settings: SettingsDep,
                  file: Annotated[UploadFile, File(description=".bag, .db3, .mcap or a zipped rosbag2 folder")],
                  color_topic: Annotated[str, Form(min_length=1)], depth_topic: Annotated[str, Form(min_length=1)],
                  info_topic: Annotated[str, Form(min_length=1)],
                  max_frames: Annotated[int, Form(ge=1, le=300)] = 30, stride: Annotated[int, Form(ge=1, le=1000)] = 1,
                  max_skew_s: Annotated[float, Form(gt=0, le=1.0)] = 0.05,
                  depth_scale: Annotated[float, Form(ge=DEPTH_SCALE_RANGE_M[0], le=DEPTH_SCALE_RANGE_M[1],
                                                     description="[m per depth unit] of 16UC1 depth")] = 0.001,
                  name: Name = None, robot_id: OptId = None, map_id: OptId = None):
    """Import aligned colour + depth frames (paired by stamp) and K from camera_info."""
    _check_refs(session, robot_id, map_id)
    try:
        capture = cap_io.capture_from_bag(file.file.read(), file.filename or "", color_topic=color_topic,
                                          depth_topic=depth_topic, info_topic=info_topic, max_frames=max_frames,
                                          stride=stride, max_skew_s=max_skew_s, depth_scale=depth_scale,
                                          limits=recording_limits(settings),
                                          capture_limits=capture_limits(settings))
    except ValueError as exc:
        raise invalid(str(exc)) from None
    return _store(request, session, blobs, settings, capture, name=name or file.filename or "recording",
                  source="rosbag", robot_id=robot_id, map_id=map_id)


@router.get("/{capture_id}", response_model=CapturePublic)
def get_capture(capture_id: PathId, session: SessionDep):
    return capture_public(get_capture_or_404(session, capture_id))


@router.delete("/{capture_id}", status_code=204)
def delete_capture(capture_id: PathId, session: SessionDep):
    row = get_capture_or_404(session, capture_id)
    session.delete(row)
    session.commit()  # blobs go at the next start's sweep: other captures may share the content
    return Response(status_code=204)


@router.get("/{capture_id}/download", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}}, 404: {"model": ErrorPublic}})
def download_capture(capture_id: PathId, session: SessionDep, blobs: BlobsDep):
    row = get_capture_or_404(session, capture_id)
    return Response(blobs.read(row.sha256, "npz"), media_type="application/octet-stream",
                    headers={"Content-Disposition": f'attachment; filename="capture-{capture_id}.npz"',
                             "ETag": f'"{row.sha256}"'})


def _frame(request: Request, row: CaptureRow, frame_index: int):
    if frame_index >= row.n_frames:
        raise ApiError(404, f"frame_index: capture {row.id} has {row.n_frames} frame(s)", "frame_index")
    return request.app.state.services.captures.get(row.sha256)


@router.get("/{capture_id}/frames/{frame_index}/color.png", response_class=Response, responses=_PNG)
def frame_color(capture_id: PathId, frame_index: Annotated[int, Path(ge=0)], request: Request, session: SessionDep):
    row = get_capture_or_404(session, capture_id)
    capture = _frame(request, row, frame_index)
    return Response(cap_io.color_png(capture, frame_index), media_type="image/png",
                    headers={"Cache-Control": "max-age=3600"})


@router.get("/{capture_id}/frames/{frame_index}/depth.png", response_class=Response, responses=_PNG)
def frame_depth(capture_id: PathId, frame_index: Annotated[int, Path(ge=0)], request: Request, session: SessionDep,
                min_m: Annotated[float | None, Query(ge=0, le=100)] = None,
                max_m: Annotated[float | None, Query(ge=0, le=100)] = None, raw: bool = False):
    """Colourised depth (turbo, near blue, no data black), or the raw 16-bit PNG with ``raw=true``."""
    row = get_capture_or_404(session, capture_id)
    capture = _frame(request, row, frame_index)
    if min_m is not None and max_m is not None and max_m <= min_m:
        raise ApiError(422, "max_m: must be greater than min_m", "max_m")
    try:
        png = cap_io.depth_png(capture, frame_index, min_m, max_m, raw)
    except LookupError as exc:  # a frame without depth: nothing to colour
        raise ApiError(404, f"frame_index: frame {frame_index} of capture {row.id} has no depth data (every pixel "
                            f"0); raw=true gives its 16-bit image", "frame_index") from exc
    return Response(png, media_type="image/png", headers={"Cache-Control": "max-age=3600"})


@router.get("/{capture_id}/cloud", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}, "application/json": {}},
                             "description": "npz: points_W float32 (N,3), colors uint8 (N,3); bin: N*12 bytes of "
                                            "float32 xyz then N*3 bytes of rgb, N in X-Points; json: lists"},
                       404: {"model": ErrorPublic}})
def capture_cloud(capture_id: PathId, session: SessionDep, blobs: BlobsDep,
                  max_points: Annotated[int, Query(ge=1, le=2_000_000)] = 200_000,
                  format: Annotated[Literal["npz", "bin", "json"], Query()] = "npz"):
    """The capture's display cloud in W (last frame with depth, downsampled when stored), cut to ``max_points``."""
    row = get_capture_or_404(session, capture_id)
    points_W, colors, frame_index = cap_io.cloud_from_bytes(blobs.read(row.cloud_sha256, "cloud.npz"))
    frame_index = frame_index if frame_index >= 0 else row.n_frames - 1
    if len(points_W) > max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(points_W), max_points, replace=False))
        points_W, colors = points_W[keep], colors[keep]
    headers = {"X-Points": str(len(points_W)), "Cache-Control": "max-age=3600"}
    if format == "json":
        return Response(json.dumps({"points_W": np.round(points_W.astype(float), 4).tolist(),
                                    "colors": colors.tolist()}), media_type="application/json", headers=headers)
    if format == "bin":
        body = points_W.astype("<f4").tobytes() + colors.astype(np.uint8).tobytes()
        return Response(body, media_type="application/octet-stream", headers=headers)
    return Response(cap_io.cloud_to_bytes(points_W, colors, frame_index), media_type="application/octet-stream",
                    headers=headers)
