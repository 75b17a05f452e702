"""Trials: a built plan executed in simulation (physics, closed loop) as a background job, streamed live to
the 3D views, its outcome and recorded time series stored (app.services.trials)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response
from pydantic import BaseModel
from sqlalchemy import select

from app.api.deps import Limit, Offset, PathId, QueryId, SessionDep
from app.api.routes.plans import get_plan_or_404
from app.core.errors import ApiError
from app.db.models import TrialRow
from app.schemas import ErrorPublic, TrialCreate, TrialFramePublic, TrialPublic
from app.services import events
from app.services import trials as trial_svc
from app.services.records import trial_public
from app.services.storage import TRIAL_META_EXT, TRIAL_RECORD_EXT

router = APIRouter(prefix="/trials", tags=["trials"], responses={404: {"model": ErrorPublic}})
plan_router = APIRouter(prefix="/plans", tags=["trials"], responses={404: {"model": ErrorPublic}})


class TrialReplayPublic(BaseModel):
    trial_id: int


def get_trial_or_404(session, trial_id: int) -> TrialRow:
    row = session.get(TrialRow, trial_id)
    if row is None:
        raise ApiError(404, f"trial_id: trial {trial_id} not found", "trial_id")
    return row


def recorded_or_409(row: TrialRow) -> TrialRow:
    if row.record_sha256 is None:
        raise ApiError(409, f"trial_id: trial {row.id} has no record ({row.status}"
                            + (f": {row.message}" if row.message and row.status != "finished" else "") + ")",
                       "trial_id")
    return row


@plan_router.post("/{plan_id}/trials", response_model=TrialPublic, status_code=202,
                  responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}, 501: {"model": ErrorPublic}})
def create_trial(plan_id: PathId, body: TrialCreate, request: Request, session: SessionDep, response: Response):
    """Execute the plan in simulation: its door (as stored) in physics, its map's walls, its base start;
    runs as a job (``kind: trial``); its state streams to the 3D views as robot state messages. Poll
    ``GET /api/trials/{id}`` for the outcome."""
    plan_row = get_plan_or_404(session, plan_id)
    row = trial_svc.create_trial(request.app.state.services, session, plan_row, body.mode, body.seed, body.detector,
                                 body.realtime)
    response.headers["Location"] = f"/api/trials/{row.id}"
    return trial_public(session, row)


@router.get("", response_model=list[TrialPublic])
def list_trials(session: SessionDep, plan_id: QueryId = None, door_id: QueryId = None, limit: Limit = 100,
                offset: Offset = 0):
    q = select(TrialRow).order_by(TrialRow.id)
    if plan_id is not None:
        q = q.where(TrialRow.plan_id == plan_id)
    if door_id is not None:
        q = q.where(TrialRow.door_id == door_id)
    return [trial_public(session, r) for r in session.scalars(q.offset(offset).limit(limit))]


@router.get("/{trial_id}", response_model=TrialPublic)
def get_trial(trial_id: PathId, session: SessionDep):
    return trial_public(session, get_trial_or_404(session, trial_id))


@router.post("/{trial_id}/cancel", response_model=TrialPublic, responses={409: {"model": ErrorPublic}})
def cancel_trial(trial_id: PathId, request: Request, session: SessionDep):
    """Stop a queued or running trial (its job); it ends ``cancelled`` within a telemetry period."""
    row = get_trial_or_404(session, trial_id)
    if row.status not in ("queued", "running") or row.job_id is None:
        raise ApiError(409, f"trial_id: trial {trial_id} is already {row.status}", "trial_id")
    request.app.state.services.jobs.cancel(row.job_id)
    return trial_public(session, row)


@router.post("/{trial_id}/replay", response_model=TrialReplayPublic, status_code=202,
             responses={409: {"model": ErrorPublic}})
def replay_trial(trial_id: PathId, session: SessionDep):
    """Play the trial back in every 3D view (publishes trial.replay; the views fetch the record)."""
    recorded_or_409(get_trial_or_404(session, trial_id))
    events.publish("trial.replay", {"trial_id": trial_id})
    return TrialReplayPublic(trial_id=trial_id)


_NPZ = {200: {"content": {"application/octet-stream": {}}, "description": "trial.npz as save_record writes it"}}
_JSON = {200: {"content": {"application/json": {}}, "description": "trial.json as save_record writes it"}}


@router.get("/{trial_id}/record.npz", response_class=Response, responses={**_NPZ, 409: {"model": ErrorPublic}})
def trial_record_arrays(trial_id: PathId, request: Request, session: SessionDep):
    """The time series (``TrialRecord.arrays`` and ``phase``); with ``record.json`` beside it as
    ``trial.npz`` / ``trial.json`` in a folder, ``load_record`` and ``doorkit serve --trial`` read it."""
    row = recorded_or_409(get_trial_or_404(session, trial_id))
    data = request.app.state.blobs.read(row.record_sha256, TRIAL_RECORD_EXT)
    return Response(data, media_type="application/octet-stream",
                    headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.npz"'})


@router.get("/{trial_id}/record.json", response_class=Response, responses={**_JSON, 409: {"model": ErrorPublic}})
def trial_record_meta(trial_id: PathId, request: Request, session: SessionDep):
    """The record's events, handle estimates and meta (result, door, face, plans, dynamics)."""
    row = recorded_or_409(get_trial_or_404(session, trial_id))
    data = request.app.state.blobs.read(row.meta_sha256, TRIAL_META_EXT)
    return Response(data, media_type="application/json")


_JPEG = {200: {"content": {"image/jpeg": {}}, "description": "the frame's image, as the trial record keeps it"}}


@router.get("/{trial_id}/frames", response_model=list[TrialFramePublic], responses={409: {"model": ErrorPublic}})
def list_trial_frames(trial_id: PathId, request: Request, session: SessionDep):
    """What the robot saw at each look, in order: the image's size and intrinsics, the camera pose it
    believed and the true one, the detector's box, the estimate beside the truth and its error (an
    empty list for a trial that did not look: prior mode, or a record made before frames were kept)."""
    row = recorded_or_409(get_trial_or_404(session, trial_id))
    return trial_svc.trial_frames(request.app.state.blobs, row)


@router.get("/{trial_id}/frames/{index}/image.jpg", response_class=Response,
            responses={**_JPEG, 409: {"model": ErrorPublic}})
def trial_frame_image(trial_id: PathId, index: Annotated[int, Path(ge=0, le=10_000)], request: Request,
                      session: SessionDep):
    """Frame ``index``'s image (JPEG, a few kB: the capture's frame downscaled)."""
    row = recorded_or_409(get_trial_or_404(session, trial_id))
    data = trial_svc.trial_frame_jpeg(request.app.state.blobs, row, index)
    return Response(data, media_type="image/jpeg", headers={"Cache-Control": "max-age=3600"})
