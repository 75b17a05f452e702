"""Jobs: long work (an eval sweep, a training run, a blob check, detection on many captures) in the background
with progress."""

from __future__ import annotations

from fastapi import APIRouter, Request
from sqlalchemy import select

from app.api.deps import Limit, Offset, PathId, SessionDep
from app.core.errors import ApiError, invalid
from app.db.models import JobRow
from app.schemas import ErrorPublic, JobCreate, JobPublic
from app.services.detect_batch import DETECT_BATCH_JOB_KIND, check_batch_params
from app.services.jobs import CLI_KINDS, check_kind_available, cli_args
from app.services.records import job_public

router = APIRouter(prefix="/jobs", tags=["jobs"], responses={404: {"model": ErrorPublic}})


def get_job_or_404(session, job_id: int) -> JobRow:
    row = session.get(JobRow, job_id)
    if row is None:
        raise ApiError(404, f"job_id: job {job_id} not found", "job_id")
    return row


@router.post("", response_model=JobPublic, status_code=202,
             responses={422: {"model": ErrorPublic}, 501: {"model": ErrorPublic}})
def create_job(body: JobCreate, request: Request, session: SessionDep):
    """Queue a job. CLI kinds run ``doorkit <kind> --<param> <value> ...``; ``detect-batch`` detects on stored
    captures in the service (its params are checked now, and stored with the filters resolved to
    ``capture_ids``; its detections are listed by ``GET /api/detections?job_id=``); poll ``GET /api/jobs/{id}``."""
    check_kind_available(body.kind)
    params = body.params
    if body.kind in CLI_KINDS:
        try:
            data_dir = request.app.state.settings.data_dir
            cli_args(body.kind, params, data_dir / "jobs" / "new" / "out", data_dir / "jobs")
        except ValueError as exc:
            raise invalid(str(exc)) from None
    elif body.kind == DETECT_BATCH_JOB_KIND:
        params = check_batch_params(session, request.app.state.settings, params)
    elif params:
        raise ApiError(422, f"params: job kind {body.kind} takes no parameters", "params")
    row = JobRow(kind=body.kind, params=params, status="queued", progress=0.0, message="")
    session.add(row)
    session.commit()
    request.app.state.services.jobs.submit(row.id)
    return job_public(row)


@router.get("", response_model=list[JobPublic])
def list_jobs(session: SessionDep, status: str | None = None, limit: Limit = 100,
              offset: Offset = 0):
    q = select(JobRow).order_by(JobRow.id.desc())
    if status is not None:
        q = q.where(JobRow.status == status)
    return [job_public(r) for r in session.scalars(q.offset(offset).limit(limit))]


@router.get("/{job_id}", response_model=JobPublic)
def get_job(job_id: PathId, session: SessionDep):
    return job_public(get_job_or_404(session, job_id))


@router.post("/{job_id}/cancel", response_model=JobPublic, responses={409: {"model": ErrorPublic}})
def cancel_job(job_id: PathId, request: Request, session: SessionDep):
    row = get_job_or_404(session, job_id)
    if row.status not in ("queued", "running"):
        raise ApiError(409, f"job_id: job {job_id} is already {row.status}", "job_id")
    request.app.state.services.jobs.cancel(job_id)
    session.refresh(row)
    return job_public(row)
