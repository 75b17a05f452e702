"""Maps: import/export ROS map_server maps (YAML + PGM/PNG) with named walls; the map image for the console."""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Query, Request, Response, UploadFile
from sqlalchemy import func, select

from app.api.deps import (
    BlobsDep, IfMatch, Limit, Offset, PathId, SessionDep, SettingsDep, check_version, etag, expected_version)
from app.core.errors import ApiError, invalid
from app.db.models import DoorRow, MapRow
from app.schemas import ErrorPublic, MapPublic, MapUpdate
from app.services import events
from app.services import maps as map_io
from app.services.limits import map_limits
from app.services.records import map_public
from app.services.storage import blob_transaction

router = APIRouter(prefix="/maps", tags=["maps"], responses={404: {"model": ErrorPublic}})


def get_map_or_404(session, map_id: int) -> MapRow:
    row = session.get(MapRow, map_id)
    if row is None:
        raise ApiError(404, f"map_id: map {map_id} not found", "map_id")
    return row


def _meta(row: MapRow) -> dict:
    return {"resolution_m": row.resolution_m, "origin_xyyaw": row.origin_xyyaw, "occupied_thresh": row.occupied_thresh,
            "free_thresh": row.free_thresh, "negate": row.negate, "mode": row.mode}


@router.get("", response_model=list[MapPublic])
def list_maps(session: SessionDep, limit: Limit = 100,
              offset: Offset = 0):
    rows = session.scalars(select(MapRow).order_by(MapRow.id).offset(offset).limit(limit))
    return [map_public(r) for r in rows]


@router.post("", response_model=MapPublic, status_code=201, responses={422: {"model": ErrorPublic}})
def import_map(request: Request, session: SessionDep, blobs: BlobsDep, settings: SettingsDep,
               yaml: Annotated[UploadFile, File(description="map_server YAML")],
               image: Annotated[UploadFile, File(description="PGM or PNG named by the YAML's image field")],
               name: Annotated[str | None, Form(max_length=200)] = None,
               walls: Annotated[UploadFile | None, File(description="walls JSON: [{name, points: [[x, y], ...]}]")] = None):
    yaml_bytes, image_bytes = yaml.file.read(), image.file.read()
    try:
        occupancy_map, fmt = map_io.load_uploaded_map(yaml_bytes, image_bytes, map_limits(settings))
    except ValueError as exc:
        raise invalid(str(exc)) from None
    wall_list = []
    if walls is not None:
        try:
            wall_list = map_io.parse_walls(json.loads(walls.file.read()))
        except (ValueError, UnicodeDecodeError) as exc:
            message = str(exc) if str(exc).startswith("walls") else f"walls: not valid JSON ({exc})"
            raise invalid(message) from None
    stem = (name or (yaml.filename or "map").rsplit(".", 1)[0]).strip() or "map"
    H, W = occupancy_map.occupancy.shape
    with blob_transaction(blobs, request.app.state.session_factory) as writes:
        ref = writes.put(image_bytes, fmt)
        row = MapRow(name=stem[:200], resolution_m=float(occupancy_map.resolution_m),
                     origin_xyyaw=[float(v) for v in occupancy_map.origin_xyyaw],
                     occupied_thresh=float(occupancy_map.occupied_thresh), free_thresh=float(occupancy_map.free_thresh),
                     negate=bool(occupancy_map.negate), mode=str(occupancy_map.mode), width_px=int(W), height_px=int(H),
                     image_format=fmt, image_sha256=ref.sha256, walls=wall_list)
        session.add(row)
        session.commit()
    public = map_public(row)
    events.publish("map.changed", {"map_id": row.id, "action": "created", "map": public.model_dump(mode="json")})
    return public


@router.get("/{map_id}", response_model=MapPublic)
def get_map(map_id: PathId, session: SessionDep, response: Response):
    row = get_map_or_404(session, map_id)
    response.headers.update(etag(row.version))
    return map_public(row)


@router.patch("/{map_id}", response_model=MapPublic,
              responses={409: {"model": ErrorPublic}, 428: {"model": ErrorPublic}})
def update_map(map_id: PathId, body: MapUpdate, session: SessionDep, response: Response, if_match: IfMatch = None):
    row = get_map_or_404(session, map_id)
    check_version(row.version, expected_version(if_match, body.version), f"map {map_id}")
    if body.name is not None:
        row.name = body.name
    if body.walls is not None:
        row.walls = [w.model_dump() for w in body.walls]
    session.commit()
    response.headers.update(etag(row.version))
    public = map_public(row)
    events.publish("map.changed", {"map_id": row.id, "action": "updated", "map": public.model_dump(mode="json")})
    return public


@router.delete("/{map_id}", status_code=204, responses={409: {"model": ErrorPublic}})
def delete_map(map_id: PathId, session: SessionDep, if_match: IfMatch = None):
    row = get_map_or_404(session, map_id)
    if if_match is not None:
        check_version(row.version, expected_version(if_match, None), f"map {map_id}")
    n_doors = session.scalar(select(func.count()).select_from(DoorRow).where(DoorRow.map_id == map_id))
    if n_doors:
        raise ApiError(409, f"map_id: map {map_id} still has {n_doors} door(s); delete or move them first", "map_id")
    session.delete(row)
    session.commit()  # the image blob stays until the next start's sweep (another map may share it)
    events.publish("map.changed", {"map_id": map_id, "action": "deleted", "map": None})
    return Response(status_code=204)


@router.get("/{map_id}/image.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "map image, row 0 = top (+y)"}})
def map_image(map_id: PathId, session: SessionDep, blobs: BlobsDep,
              style: Annotated[Literal["raw", "classified"], Query()] = "raw"):
    row = get_map_or_404(session, map_id)
    data = blobs.read(row.image_sha256, row.image_format)
    try:
        if style == "raw":
            png = map_io.raw_png(data)
        else:
            png = map_io.classified_png(map_io.map_from_blob(data, row.image_format, _meta(row)))
    except ValueError as exc:
        raise invalid(str(exc)) from None
    return Response(png, media_type="image/png", headers={"Cache-Control": "max-age=60"})


@router.get("/{map_id}/export", response_class=Response,
            responses={200: {"content": {"application/zip": {}}, "description": "YAML + image (+ walls.json)"}})
def export_map(map_id: PathId, session: SessionDep, blobs: BlobsDep,
               format: Annotated[Literal["pgm", "png"], Query()] = "pgm"):
    row = get_map_or_404(session, map_id)
    data = blobs.read(row.image_sha256, row.image_format)
    zipped = map_io.export_zip(data, row.image_format, _meta(row), row.walls, row.name, format)
    return Response(zipped, media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="map-{map_id}.zip"'})
