"""Execute a stored plan in simulation: ``pipeline.execution.trial.run_trial`` in a background job, its
state streamed live as robot state messages, its outcome and recorded time series stored.

What is simulated (docs/api.md, "Trials"): the door is the stored door spec (only the plan's face's
handle: the physics world holds one), the occupancy map is the door's map, the robot starts at the plan's
base start, and it executes the stored plan (``plan=``). The map-prior error is off — the plan was built
on the stored door, which here *is* the door — while localisation, arm-kinematics, camera-mount and
door-dynamics errors are drawn from the seed. So ``prior`` executes the plan blind and ``perception``
first looks, detects and replans when the estimate (in the frame the robot believes it is in) is more than
ξ off; ``oracle`` is ``prior`` with the true door declared known, which here is the same door.

Telemetry: every sample the executor records (50 Hz of simulated time) is offered to
:class:`TrialTelemetry`, which sends at most ``TELEMETRY_RATE_HZ`` per second of wall time (and every
phase change) as the state message a robot streams (``app.robot_client.state_message``) into
``LiveHub.apply_state(..., trial_id=...)``: viewers get ``robot.state`` events with ``trial_id``; no
robot row is written (a simulation must not move a real robot's last known pose).
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from app.core.errors import ApiError
from app.db.models import DoorRow, JobRow, PlanRow, RobotRow, TrialRow
from app.robot_client import state_message
from app.services import events
from app.services import planning as plan_svc
from app.services.doors import spec_of
from app.services.pipeline_bridge import Unavailable, load_detector, present
from app.services.storage import TRIAL_META_EXT, TRIAL_RECORD_EXT, blob_transaction

log = logging.getLogger(__name__)

__all__ = ["TRIAL_JOB_KIND", "TELEMETRY_RATE_HZ", "TrialCancelled", "TrialTelemetry", "TrialRunner",
           "create_trial", "load_trial_record", "trial_frames", "trial_frame_jpeg"]

TRIAL_JOB_KIND = "trial"
TELEMETRY_RATE_HZ = 15.0


class TrialCancelled(Exception):
    """Raised from the telemetry callback to stop a trial the job was cancelled for."""


def _now() -> datetime:
    return datetime.now(timezone.utc)


def check_plan_runnable(services, session, plan_row: PlanRow) -> tuple[DoorRow, object]:
    """The plan's door row and occupancy map, or an ApiError saying why this plan cannot be executed."""
    if not present("pipeline.execution.trial") or not present("pipeline.physics.world"):
        raise Unavailable("pipeline.execution.trial is not available in this build (physics execution)")
    if plan_row.status != "ok" or not plan_row.n_waypoints:
        raise ApiError(422, f"plan_id: plan {plan_row.id} was refused ({plan_row.reason}); only a built plan "
                            "can be executed", "plan_id")
    door_row = session.get(DoorRow, plan_row.door_id)
    if plan_row.door_version != door_row.version:
        raise ApiError(409, f"plan_id: plan {plan_row.id} was built on version {plan_row.door_version} of door "
                            f"{door_row.id}, which is now at version {door_row.version}: build a new plan",
                       "plan_id")
    occupancy = services.occupancy_for(session, door_row.map_id)
    if occupancy is None:
        raise ApiError(422, f"plan_id: door {door_row.id} has no usable map; the simulation takes its walls and "
                            "the robot's localisation from the door's map", "plan_id")
    face = plan_row.face or (plan_row.result or {}).get("face")
    if face is None or spec_of(door_row.spec).handle_on(face) is None:
        raise ApiError(422, f"plan_id: door {door_row.id} has no handle on the plan's face {face}", "plan_id")
    return door_row, occupancy


def create_trial(services, session, plan_row: PlanRow, mode: str, seed: int, detector: str,
                 realtime: bool) -> TrialRow:
    """Check the plan can run, store a queued trial and its job, and hand the job to the runner."""
    door_row, _ = check_plan_runnable(services, session, plan_row)
    face = plan_row.face or plan_row.result.get("face")
    job = JobRow(kind=TRIAL_JOB_KIND, params={}, status="queued", progress=0.0, message="")
    session.add(job)
    session.flush()
    row = TrialRow(plan_id=plan_row.id, door_id=door_row.id, door_version=door_row.version,
                   robot_id=plan_row.robot_id, job_id=job.id, face=face, mode=mode, seed=seed, detector=detector,
                   status="queued", message="", cause="")
    session.add(row)
    session.flush()
    job.params = {"trial_id": row.id, "realtime": bool(realtime)}
    session.commit()
    services.jobs.submit(job.id)
    return row


class TrialTelemetry:
    """The executor's ``telemetry(phase, sample)``: sends the sample as a robot state message at most
    ``rate_hz`` times a second of wall time (and at every phase change), reports progress, stops the
    trial when the job is cancelled, and with ``realtime`` holds the simulation to the wall clock."""

    def __init__(self, send, *, door_id: int, face: str, duration_s: float, rate_hz: float = TELEMETRY_RATE_HZ,
                 realtime: bool = False, cancelled=lambda: False, progress=lambda fraction: None):
        self.send, self.door_id, self.face = send, door_id, face
        self.duration_s, self.period_s, self.realtime = max(duration_s, 1e-6), 1.0 / rate_hz, realtime
        self.cancelled, self.progress = cancelled, progress
        self.sent = 0
        self._t0: float | None = None
        self._last_sent = -np.inf
        self._last_phase: str | None = None
        self._last: tuple[str, dict] | None = None

    def message(self, phase: str, sample: dict) -> dict:
        from pipeline.robot.model import planar_to_transform  # noqa: PLC0415

        wrench = np.concatenate([np.asarray(sample["force_W"], float), np.asarray(sample["torque_W"], float)])
        door = {"door_id": self.door_id, "face": self.face, "leaf_angle_rad": float(sample["leaf_angle_rad"]),
                "handle_position": float(sample["handle_position"])}
        return state_message(timestamp_s=float(sample["t_s"]), X_WM=planar_to_transform(sample["base_xytheta"]),
                             a=sample["q"], phase=phase, wrench=wrench,
                             gripper_width_m=float(sample["gripper_width_m"]), door=door)

    def __call__(self, phase: str, sample: dict) -> None:
        if self.cancelled():
            raise TrialCancelled()
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
        self._last = (phase, {k: np.array(v, dtype=float) for k, v in sample.items()})  # the world moves on
        if self.realtime:  # the simulation may not run ahead of the wall clock
            while (ahead := float(sample["t_s"]) - (time.monotonic() - self._t0)) > 0:
                time.sleep(min(ahead, 0.1))
                if self.cancelled():
                    raise TrialCancelled()
            now = time.monotonic()
        if now - self._last_sent >= self.period_s or phase != self._last_phase:
            self._last_sent, self._last_phase = now, phase
            self.send(self.message(phase, sample))
            self.sent += 1
            self.progress(min(float(sample["plan_time_s"]) / self.duration_s, 0.99))

    def flush(self) -> None:
        """Send the last sample seen (where the trial ended), if it was not sent."""
        if self._last is not None:
            phase, sample = self._last
            self.send(self.message(phase, sample))
            self.sent += 1


def _trial_case(door_row: DoorRow, plan_row: PlanRow, occupancy):
    """The world of a console trial: the stored door (both faces' handles), the plan's face, the map, the start."""
    from pipeline.execution.trial import TrialCase  # noqa: PLC0415

    door = spec_of(door_row.spec)
    face = plan_row.face or plan_row.result["face"]
    start = np.asarray(plan_row.request["base_start_xytheta"], dtype=float)
    if door.handle_on(face) is None:
        raise ValueError(f"face: the door has no handle on face {face!r}")
    return TrialCase(door=door, occupancy=occupancy, face=face,
                     start_xytheta=start, label=f"plan {plan_row.id} on {door_row.name}")


class TrialRunner:
    """Runs a trial job in the job runner's worker thread (``JobRunner.register``)."""

    def __init__(self, services):
        self.services = services

    def _update(self, trial_id: int, **values) -> None:
        with self.services.session_factory() as s:
            row = s.get(TrialRow, trial_id)
            for key, value in values.items():
                setattr(row, key, value)
            s.commit()

    def __call__(self, job_id: int, params: dict, progress, cancelled) -> tuple[str, str, dict | None]:
        trial_id = int(params["trial_id"])
        services = self.services
        with services.session_factory() as s:
            trial = s.get(TrialRow, trial_id)
            plan_row = s.get(PlanRow, trial.plan_id) if trial.plan_id is not None else None
            if plan_row is None:
                return self._finish(trial_id, "error", "the plan was deleted before the trial started")
            door_row, occupancy = check_plan_runnable(services, s, plan_row)
            robot_row = s.get(RobotRow, plan_row.robot_id) if plan_row.robot_id is not None else None
            case = _trial_case(door_row, plan_row, occupancy)
            plan = plan_svc.plan_from_json(plan_row.result)
            robot = plan_svc.robot_model(robot_row.urdf if robot_row is not None else "default")
            mode, seed, detector_name, door_id = trial.mode, trial.seed, trial.detector, trial.door_id
            robot_id, plan_id, duration = trial.robot_id, trial.plan_id, float(plan_row.duration_s)
        self._update(trial_id, status="running", started_at=_now())
        from pipeline.execution.errors import ErrorConfig  # noqa: PLC0415
        from pipeline.execution.outcome_text import outcome_sentence  # noqa: PLC0415
        from pipeline.execution.trial import TrialConfig, run_trial  # noqa: PLC0415

        telemetry = TrialTelemetry(lambda m: services.live.apply_state(robot_id, m, trial_id=trial_id),
                                   door_id=door_id, face=case.face, duration_s=duration,
                                   realtime=bool(params.get("realtime")), cancelled=cancelled,
                                   progress=progress)
        detector = load_detector(detector_name) if mode == "perception" else None
        # the referee judges the pass when the stored plan drives through the doorway
        passes = any(w.phase == "pass" for w in plan.waypoints) if plan.ok else False
        # the stored plan was made on the user's map, which is this world: no drawn furniture or door stop
        # it never knew of (scene dressing is for doorkit trials: docs/trials.md)
        config = TrialConfig(mode=mode, record=True, errors=ErrorConfig(prior=False), pass_through=passes,
                             scene="plain")
        try:
            result, record = run_trial(0, seed, config, detector=detector, robot=robot, case=case, plan=plan,
                                       telemetry=telemetry)
        except TrialCancelled:
            return self._finish(trial_id, "cancelled", "cancelled by request", plan_id=plan_id, door_id=door_id)
        telemetry.flush()
        outcome = result.to_json()
        self._store_outcome(trial_id, record, status="finished", success=bool(result.success), cause=result.cause,
                            time_to_open_s=result.time_to_open_s, peak_force_n=result.peak_force_n, result=outcome,
                            finished_at=_now(), message=f"{telemetry.sent} telemetry samples streamed")
        events.publish("trial.finished", {"trial_id": trial_id, "plan_id": plan_id, "door_id": door_id,
                                          "status": "finished", "result": outcome, "error": ""})
        summary = outcome_sentence(outcome)  # passed through, opened, opened then stopped, not opened, locked
        return "succeeded", f"trial {trial_id}: {summary}", {"trial_id": trial_id, "success": bool(result.success),
                                                             "cause": result.cause}

    def aborted(self, job_id: int, params: dict, status: str, message: str) -> None:
        """The job was cancelled before it started, or raised: the trial says so (and why)."""
        trial_id = params.get("trial_id")
        if trial_id is not None:
            self._finish(int(trial_id), "cancelled" if status == "cancelled" else "error", message)

    def _finish(self, trial_id: int, status: str, message: str, plan_id=None, door_id=None):
        self._update(trial_id, status=status, message=message, finished_at=_now())
        events.publish("trial.finished", {"trial_id": trial_id, "plan_id": plan_id, "door_id": door_id,
                                          "status": status, "result": None, "error": message})
        return ("cancelled" if status == "cancelled" else "failed"), message, {"trial_id": trial_id}

    def _store_outcome(self, trial_id: int, record, **values) -> None:
        """The record as save_record writes it (two blobs) and the outcome, in one transaction: a
        failed commit takes its blobs away again."""
        from pipeline.execution.record import save_record  # noqa: PLC0415

        with tempfile.TemporaryDirectory(prefix="doorkit-trial-") as folder:
            npz, js = save_record(record, folder)
            data_npz, data_json = npz.read_bytes(), js.read_bytes()
        services = self.services
        with blob_transaction(services.blobs, services.session_factory) as writes:
            values["record_sha256"] = writes.put(data_npz, TRIAL_RECORD_EXT).sha256
            values["meta_sha256"] = writes.put(data_json, TRIAL_META_EXT).sha256
            self._update(trial_id, **values)

    def recover(self) -> int:
        """Trials left queued or running whose job will not run them any more (it ended, or is gone):
        errors. A trial whose job is queued again after its worker stopped stays as it is."""
        from sqlalchemy import or_, select, update  # noqa: PLC0415

        live_jobs = select(JobRow.id).where(JobRow.status.in_(("queued", "running")))
        with self.services.session_factory() as s:
            res = s.execute(update(TrialRow).where(TrialRow.status.in_(("queued", "running")),
                                                   or_(TrialRow.job_id.is_(None), TrialRow.job_id.not_in(live_jobs)))
                            .values(status="error", message="the server stopped before the trial finished",
                                    finished_at=_now()))
            s.commit()
            return res.rowcount or 0


def load_trial_record(blobs, row: TrialRow):
    """The stored TrialRecord of a finished trial (``load_record`` on its two blobs)."""
    from pipeline.execution.record import load_record  # noqa: PLC0415

    with tempfile.TemporaryDirectory(prefix="doorkit-trial-") as folder:
        Path(folder, "trial.npz").write_bytes(blobs.read(row.record_sha256, TRIAL_RECORD_EXT))
        Path(folder, "trial.json").write_bytes(blobs.read(row.meta_sha256, TRIAL_META_EXT))
        return load_record(folder)


def trial_frames(blobs, row: TrialRow) -> list[dict]:
    """The frames a recorded trial's robot saw (``record.json``'s ``frames``; none in a prior-mode
    trial or a record made before frames were kept), each with its ``index`` and ``image_url``."""
    extra = json.loads(blobs.read(row.meta_sha256, TRIAL_META_EXT))
    return [dict(frame, index=i, image_url=f"/api/trials/{row.id}/frames/{i}/image.jpg")
            for i, frame in enumerate(extra.get("frames") or [])]


def trial_frame_jpeg(blobs, row: TrialRow, index: int) -> bytes:
    """Frame ``index``'s JPEG from the stored ``record.npz`` (only that member is read); a 404
    ApiError naming ``index`` when the trial has no such frame."""
    from pipeline.execution.record import read_frame_jpeg  # noqa: PLC0415

    n = len(trial_frames(blobs, row))
    if index >= n:
        why = ("a prior-mode trial does not look" if row.mode == "prior" else "none was kept") if n == 0 \
            else f"0..{n - 1}"
        raise ApiError(404, f"index: trial {row.id} has {n} frame(s) ({why}), not frame {index}", "index")
    return read_frame_jpeg(blobs.path_for(row.record_sha256, TRIAL_RECORD_EXT), index)
