"""Batch detection on stored captures: the ``detect-batch`` job kind (``POST /api/jobs {"kind": "detect-batch",
"params": DetectBatchParams}``), an in-process job of :class:`app.services.jobs.JobRunner`.

Each capture is detected as the single endpoints detect it (``pipeline.perception.capture_detect``, with the
request checks of :func:`app.services.detection.resolve_request`) and stored as the same detection row, with
the job's id in its ``config`` (``job_id``), one transaction per capture as its result arrives: the row,
the job's progress and running counts together, then ``detection.created`` is published.

Where the captures are detected: with the service's ``ray_address`` (``DOORKIT_RAY_ADDRESS``; ``local``:
a Ray started in the service process the first time, kept until the service stops) each capture is a Ray
task (``pipeline.eval.ray_backend.imap_on_ray``); what is shipped is the capture's stored bundle bytes,
the door spec, the detector's name and the DetectConfig, and what comes back is the estimate and the
handle cluster in W: the database stays in the service. Unset: ``detect_batch_workers`` threads in the
service process (1: one capture after another in the job's own thread), with the detector the single
endpoints use. Either way a capture's detection depends only on the capture and the options.

Resume: a run first reads which captures this job already stored (its own detections) and detects only
the others, so a job queued again after its worker died (JobRunner, up to MAX_ATTEMPTS starts) goes on
where it stopped. A store first locks the job's row and checks that the capture has no detection of this
job yet, so even two runs of one job at once (a worker taken for dead that was not) never store a capture
twice. A cancel stops the job between captures; what is stored stays.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

from pydantic import ValidationError
from sqlalchemy import func, select, update

from app.core.errors import ApiError
from app.db.models import CaptureRow, DetectionRow, DoorRow, JobRow, MapRow, RobotRow
from app.schemas import MAX_BATCH_CAPTURES, CaptureDetectionCreate, DetectBatchParams
from app.services.detection import DetectionRequest, detection_row, publish_detection, resolve_request
from app.services.pipeline_bridge import load_detector, require

log = logging.getLogger(__name__)

__all__ = ["DETECT_BATCH_JOB_KIND", "check_batch_params", "made_by_job", "DetectBatchRunner"]

DETECT_BATCH_JOB_KIND = "detect-batch"
# the options of the single endpoints, as a batch's params carry them
_DETECT_OPTIONS = tuple(CaptureDetectionCreate.model_fields)
# errors listed in a job's result (the count is always whole)
_MAX_LISTED_ERRORS = 100


def made_by_job(job_id: int):
    """The detections a batch job stored (an indexed column; their ``config`` says it too)."""
    return DetectionRow.job_id == job_id


def _params_error(exc: ValidationError) -> ApiError:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err.get("loc", ()))
    name = f"params.{loc}" if loc else "params"
    return ApiError(422, f"{name}: {err.get('msg', 'invalid')}", name)


def _under_params(exc: ApiError) -> ApiError:
    """A single endpoint's ApiError (field ``detector``, ``config.x``, ``door_id``) as one about the job's params."""
    name = f"params.{exc.field}" if exc.field else "params"
    detail = exc.detail if not exc.field or not exc.detail.startswith(exc.field) else exc.detail[len(exc.field):]
    return ApiError(exc.status_code, f"{name}{detail}" if exc.field else f"params: {detail}", name)


def _options(params: DetectBatchParams) -> CaptureDetectionCreate:
    return CaptureDetectionCreate(**{k: getattr(params, k) for k in _DETECT_OPTIONS})


def check_batch_params(session, settings, raw: dict) -> dict:
    """A detect-batch job's params, checked before it is queued: the params to store, with ``capture_ids``
    the captures it will detect on, in id order (the filters resolved now, so a run queued again covers the
    same captures). Bad params raise ApiError naming ``params.<field>``: 404 for an unknown capture, door,
    map or robot; 422 for a bad option, an empty selection, or a ``frame_index`` a capture does not have."""
    require("pipeline.perception.capture_detect", "detect_in_capture")  # 501 when the build has no detection
    try:
        params = DetectBatchParams.model_validate(raw)
    except ValidationError as exc:
        raise _params_error(exc) from None
    door_row = None
    if params.door_id is not None:
        door_row = session.get(DoorRow, params.door_id)
        if door_row is None:
            raise ApiError(404, f"params.door_id: door {params.door_id} not found", "params.door_id")
    try:
        resolve_request(settings, _options(params), door_row)
    except ApiError as exc:
        raise _under_params(exc) from None
    for name, model in (("map_id", MapRow), ("robot_id", RobotRow)):
        value = getattr(params, name)
        if value is not None and session.get(model, value) is None:
            raise ApiError(404, f"params.{name}: {name[:-3]} {value} not found", f"params.{name}")
    if params.capture_ids is None and params.map_id is None and params.robot_id is None:
        raise ApiError(422, "params.capture_ids: name the captures (capture_ids) or select them by map_id or "
                            "robot_id", "params.capture_ids")
    captures = _select_captures(session, params)
    if params.frame_index is not None:
        short = next((c for c in captures if params.frame_index >= c.n_frames), None)
        if short is not None:
            raise ApiError(422, f"params.frame_index: capture {short.id} has {short.n_frames} frame(s)",
                           "params.frame_index")
    stored = params.model_dump(exclude_none=True)
    if not stored.get("config"):
        stored.pop("config", None)
    stored["capture_ids"] = [c.id for c in captures]
    return stored


def _select_captures(session, params: DetectBatchParams) -> list:
    q = select(CaptureRow.id, CaptureRow.n_frames, CaptureRow.map_id, CaptureRow.robot_id).order_by(CaptureRow.id)
    if params.capture_ids is not None:
        twice = next((i for i, n in Counter(params.capture_ids).items() if n > 1), None)
        if twice is not None:
            raise ApiError(422, f"params.capture_ids: capture {twice} is listed twice", "params.capture_ids")
        rows = {r.id: r for r in session.execute(q.where(CaptureRow.id.in_(params.capture_ids)))}
        unknown = next((i for i in params.capture_ids if i not in rows), None)
        if unknown is not None:
            raise ApiError(404, f"params.capture_ids: capture {unknown} not found", "params.capture_ids")
        for name in ("map_id", "robot_id"):
            wanted = getattr(params, name)
            off = next((r for r in rows.values() if wanted is not None and getattr(r, name) != wanted), None)
            if off is not None:
                raise ApiError(422, f"params.capture_ids: capture {off.id} is not on {name[:-3]} {wanted} "
                                    f"({name} {getattr(off, name)})", "params.capture_ids")
        return sorted(rows.values(), key=lambda r: r.id)
    if params.map_id is not None:
        q = q.where(CaptureRow.map_id == params.map_id)
    if params.robot_id is not None:
        q = q.where(CaptureRow.robot_id == params.robot_id)
    captures = list(session.execute(q.limit(MAX_BATCH_CAPTURES + 1)))
    filters = ", ".join(f"{k}={getattr(params, k)}" for k in ("map_id", "robot_id") if getattr(params, k) is not None)
    if not captures:
        raise ApiError(422, f"params: no stored capture has {filters}", "params")
    if len(captures) > MAX_BATCH_CAPTURES:
        raise ApiError(422, f"params: more than {MAX_BATCH_CAPTURES} captures have {filters}; split the batch "
                            "(capture_ids)", "params")
    return captures


@dataclass
class BatchCounts:
    """One run's tally. ``resumed``: captures an earlier run of this job had stored already."""

    captures: int
    resumed: int = 0
    detected: int = 0
    found: int = 0
    missing: list[int] = field(default_factory=list)
    errors: dict[int, str] = field(default_factory=dict)

    @property
    def processed(self) -> int:
        return self.resumed + self.detected + len(self.missing) + len(self.errors)

    def to_json(self, backend: str) -> dict:
        listed = dict(list(self.errors.items())[:_MAX_LISTED_ERRORS])
        return {"captures": self.captures, "stored": self.resumed + self.detected, "found": self.found,
                "detected_now": self.detected, "resumed": self.resumed, "missing": list(self.missing),
                "n_errors": len(self.errors), "errors": {str(k): v for k, v in listed.items()}, "backend": backend}


class DetectBatchRunner:
    """Runs a detect-batch job in the job runner's worker thread (``JobRunner.register``); holds the Ray
    this service joined or started for its batches, from the first one until :meth:`close`."""

    def __init__(self, services):
        self.services = services
        self._ray_session = None
        self._ray_lock = threading.Lock()

    @property
    def backend(self) -> str:
        return "ray" if self.services.settings.ray_address else "local"

    def __call__(self, job_id: int, params: dict, progress, cancelled) -> tuple[str, str, dict | None]:
        # progress is written with each capture's row instead (one transaction), never ahead of what is stored
        capture_ids = [int(i) for i in params["capture_ids"]]
        with self.services.session_factory() as s:
            door_row = None
            if params.get("door_id") is not None:
                door_row = s.get(DoorRow, int(params["door_id"]))
                if door_row is None:
                    return "failed", f"params.door_id: door {params['door_id']} was deleted before the job ran", None
            options = CaptureDetectionCreate(**{k: params[k] for k in _DETECT_OPTIONS if k in params})
            try:
                request = resolve_request(self.services.settings, options, door_row)
            except ApiError as exc:
                return "failed", str(exc.detail), None
            sha_of = dict(s.execute(select(CaptureRow.id, CaptureRow.sha256)
                                    .where(CaptureRow.id.in_(capture_ids))).all())
            stored = dict(s.execute(select(DetectionRow.capture_id, DetectionRow.found)
                                    .where(made_by_job(job_id), DetectionRow.capture_id.in_(capture_ids))).all())
        counts = BatchCounts(len(capture_ids), resumed=len(stored), found=sum(map(bool, stored.values())),
                             missing=[i for i in capture_ids if i not in sha_of])
        todo = [i for i in capture_ids if i in sha_of and i not in stored]
        if stored:
            log.info("job %s: %d of %d captures were stored by an earlier run; detecting the other %d",
                     job_id, len(stored), len(capture_ids), len(todo))
        self._write_progress(job_id, counts)
        if todo and not cancelled():
            results = self._results(self._tasks(todo, sha_of, request, counts), request.detector_name)
            try:
                for result in results:
                    self._store(job_id, request, result, counts)  # a capture detected is kept, cancel or not
                    if cancelled():
                        break
            finally:
                results.close()  # stops handing out captures; Ray tasks in flight are cancelled
        summary = self._summary(job_id, counts)
        if cancelled():
            return "cancelled", f"cancelled after {summary['stored']} of {counts.captures} captures", summary
        message = (f"{summary['stored']} of {counts.captures} captures stored ({summary['found']} found a handle); "
                   f"{counts.resumed} from an earlier run, {len(counts.missing)} deleted, "
                   f"{len(counts.errors)} could not be detected")
        return "succeeded", message, summary

    # ---------------------------------------------------------------- the captures and their results
    def _tasks(self, todo: list[int], sha_of: dict[int, str], request: DetectionRequest, counts: BatchCounts):
        """The CaptureTasks, each capture's bytes read only when it is about to be sent."""
        CaptureTask = require("pipeline.perception.capture_detect", "CaptureTask")
        for capture_id in todo:
            try:
                data = self.services.blobs.read(sha_of[capture_id], "npz")
            except FileNotFoundError as exc:
                counts.errors[capture_id] = f"capture_id: {exc}"
                continue
            yield CaptureTask(capture_id, data, request.door, request.detector_name, request.config,
                              request.frame_index)

    def _results(self, tasks, detector_name: str):
        return self._on_ray(tasks, detector_name) if self.backend == "ray" else self._in_threads(tasks, detector_name)

    def _in_threads(self, tasks, detector_name: str):
        """Each task's result as it finishes, ``detect_batch_workers`` at once in this process."""
        run_capture_task = require("pipeline.perception.capture_detect", "run_capture_task")
        detector = load_detector(detector_name)  # the single endpoints' own detector object
        workers = self.services.settings.detect_batch_workers
        if workers == 1:
            for task in tasks:
                yield run_capture_task(task, detector)
            return
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="doorkit-detect") as pool:
            in_flight: set = set()
            for task in tasks:
                in_flight.add(pool.submit(run_capture_task, task, detector))
                if len(in_flight) >= 2 * workers:  # bounded: each task holds a capture's bytes
                    done, in_flight = wait(in_flight, return_when=FIRST_COMPLETED)
                    yield from (f.result() for f in done)
            while in_flight:
                done, in_flight = wait(in_flight, return_when=FIRST_COMPLETED)
                yield from (f.result() for f in done)

    def _on_ray(self, tasks, detector_name: str):
        """Each task's result as it finishes, one Ray task per capture (a worker lost mid-capture has Ray
        run that capture again; its detector is loaded once per worker process)."""
        imap_on_ray = require("pipeline.eval.ray_backend", "imap_on_ray")
        worker = require("pipeline.perception.capture_detect", "capture_task_on_worker")
        initializer = require("pipeline.perception.capture_detect", "init_capture_worker")
        self._join_ray()
        yield from imap_on_ray(worker, tasks, initializer, (detector_name,), chunksize=1)

    def _join_ray(self) -> None:
        """Connect this process to the service's Ray once: the cluster at ``ray_address``, or for ``local``
        a Ray of ``detect_batch_workers`` CPUs started here. A Ray already initialised in the process (a
        test's) is used as it is."""
        with self._ray_lock:
            if self._ray_session is not None:
                return
            ray_session = require("pipeline.eval.ray_backend", "ray_session")
            settings = self.services.settings
            session = ray_session(settings.ray_address, settings.detect_batch_workers)  # "local" is understood
            session.__enter__()
            self._ray_session = session

    def close(self) -> None:
        """Shut down the Ray this service started (a cluster is left running, only disconnected)."""
        with self._ray_lock:
            session, self._ray_session = self._ray_session, None
        if session is not None:
            session.__exit__(None, None, None)

    # ---------------------------------------------------------------- the database
    def _store(self, job_id: int, request: DetectionRequest, result, counts: BatchCounts) -> None:
        """One capture's result, the job's progress and running counts in one transaction; then the event."""
        row = None
        with self.services.session_factory() as s:
            # Lock the job's row: its results are written by one run at a time (PostgreSQL; SQLite has a
            # single writer), so the check below cannot race another run of the same job.
            s.execute(select(JobRow.id).where(JobRow.id == job_id).with_for_update())
            if result.detection is None:
                counts.errors[result.capture_id] = result.error
            else:
                earlier = s.scalar(select(DetectionRow.found).where(
                    DetectionRow.capture_id == result.capture_id, made_by_job(job_id)).limit(1))
                if earlier is not None:
                    log.warning("job %s: capture %s was stored meanwhile by another run of the job; not again",
                                job_id, result.capture_id)
                    counts.resumed += 1
                    counts.found += bool(earlier)
                else:
                    row = detection_row(self.services.settings, request, result.capture_id, result.detection, job_id)
                    s.add(row)
                    counts.detected += 1
                    counts.found += bool(row.found)
            s.execute(update(JobRow).where(JobRow.id == job_id).values(
                progress=counts.processed / max(counts.captures, 1), result=counts.to_json(self.backend)))
            s.commit()
        if row is not None:
            publish_detection(row, result.detection)

    def _write_progress(self, job_id: int, counts: BatchCounts) -> None:
        with self.services.session_factory() as s:
            s.execute(update(JobRow).where(JobRow.id == job_id).values(
                progress=counts.processed / max(counts.captures, 1), result=counts.to_json(self.backend)))
            s.commit()

    def _summary(self, job_id: int, counts: BatchCounts) -> dict:
        """The job's result: the counts of this run, with ``stored`` and ``found`` read back from the
        detections the job has stored (over all its runs), so each capture counts once."""
        with self.services.session_factory() as s:
            by_found = dict(s.execute(select(DetectionRow.found, func.count(DetectionRow.id))
                                      .where(made_by_job(job_id)).group_by(DetectionRow.found)).all())
        out = counts.to_json(self.backend)
        out["stored"] = int(sum(by_found.values()))
        out["found"] = int(by_found.get(True, 0))
        return out
