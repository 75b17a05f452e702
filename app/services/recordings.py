"""MCAP recordings of stored items (pipeline.recording.writer): a capture, a detection (its capture, door and
estimate), a plan (its door, robot and trajectory) or a trial (its door and the measured run), written to a
temporary file the route streams."""

from __future__ import annotations

import tempfile
from datetime import timezone
from pathlib import Path

import numpy as np

from app.db.models import CaptureRow, DetectionRow, DoorRow, PlanRow, RobotRow, TrialRow
from app.services import planning as plan_svc
from app.services.doors import spec_of
from pipeline.io.door_spec import parse_door_spec
from pipeline.recording import publish
from pipeline.recording.writer import (Recording, RecordingConfig, RecordingSummary, RobotDescription,
                                       default_robot_description, write_recording)

__all__ = ["capture_recording", "detection_recording", "plan_recording", "trial_recording", "robot_description"]


def robot_description(urdf: str | None) -> RobotDescription:
    """Joint names and URDF text of a robot row's model ("default" or a URDF path)."""
    if urdf in (None, "default"):
        return default_robot_description()
    model = plan_svc.robot_model(urdf)
    return RobotDescription(tuple(model.arm_joint_names), Path(model.urdf_path).read_text())


def _robot_of(session, robot_id: int | None) -> RobotDescription:
    row = session.get(RobotRow, robot_id) if robot_id is not None else None
    return robot_description(row.urdf if row is not None else None)


def _temp_file(prefix: str) -> Path:
    handle = tempfile.NamedTemporaryFile(prefix=f"doorkit-{prefix}-", suffix=".mcap", delete=False)
    handle.close()
    return Path(handle.name)


def _write(prefix: str, **items) -> tuple[Path, RecordingSummary]:
    path = _temp_file(prefix)
    try:
        return path, write_recording(path, **items)
    except BaseException:
        path.unlink(missing_ok=True)
        raise


def _door_note(door_row: DoorRow, version: int, what: str) -> tuple[str, str] | None:
    if door_row.version == version:
        return None
    return ("warning", f"the door is drawn at its current version {door_row.version}; the {what} was made on "
                       f"version {version}")


def capture_recording(services, session, row: CaptureRow) -> tuple[Path, RecordingSummary]:
    capture = services.captures.get(row.sha256)
    return _write(f"capture-{row.id}", capture=capture, robot=_robot_of(session, row.robot_id),
                  notes=(("info", f"doorkit capture {row.id}: {row.name}"),))


def detection_recording(services, session, row: DetectionRow) -> tuple[Path, RecordingSummary]:
    """The capture, the estimate and the door it was made against with its prior (none for a detection
    made without a door: capture and estimate only)."""
    door_row = session.get(DoorRow, row.door_id) if row.door_id is not None else None
    capture_row = session.get(CaptureRow, row.capture_id) if row.capture_id is not None else None
    if door_row is not None:
        notes = [("info", f"doorkit detection {row.id} of door {row.door_id} ({door_row.name})")]
    else:
        notes = [("info", f"doorkit detection {row.id} without a door (no map: no prior)")]
    if capture_row is None:
        notes.append(("warning", "the detection's capture was deleted: "
                                 + ("door and estimate only" if door_row is not None else "estimate only")))
    if door_row is not None and (note := _door_note(door_row, row.door_version, "detection")) is not None:
        notes.append(note)
    capture = services.captures.get(capture_row.sha256) if capture_row is not None else None
    robot_id = capture_row.robot_id if capture_row is not None else None
    door = spec_of(door_row.spec) if door_row is not None else None
    return _write(f"detection-{row.id}", capture=capture, door=door, estimate=row.estimate,
                  prior_X_WH=row.prior_X_WH, robot=_robot_of(session, robot_id), notes=tuple(notes))


def plan_recording(services, session, row: PlanRow) -> tuple[Path, RecordingSummary]:
    """The plan from the moment it was stored (its waypoints' t on top of created_at)."""
    door_row = session.get(DoorRow, row.door_id)
    notes = [("info", f"doorkit plan {row.id} ({row.trigger}) of door {row.door_id} ({door_row.name}): {row.status}")]
    if (note := _door_note(door_row, row.door_version, "plan")) is not None:
        notes.append(note)
    created = row.created_at if row.created_at.tzinfo else row.created_at.replace(tzinfo=timezone.utc)
    return _write(f"plan-{row.id}", door=spec_of(door_row.spec), plan=row.result or {"ok": False,
                                                                                      "reason": row.reason},
                  robot=_robot_of(session, row.robot_id), plan_start_s=created.timestamp(), notes=tuple(notes))


def trial_recording(services, session, row: TrialRow) -> tuple[Path, RecordingSummary]:
    """The trial as it ran, from the moment it was stored (its samples' t on top of created_at): the simulated
    door, per sample the true base pose and joints, the leaf's angle, the handle's turn (lever, knob), the
    contact wrench in the TCP frame; the executor's events, phase starts and the outcome as Log lines; at each
    look, the image the robot saw (JPEG), its calibration, the believed camera pose and the box."""
    from app.services.trials import load_trial_record  # noqa: PLC0415 — the trials service pulls in physics
    from pipeline.robot.model import planar_to_transform  # noqa: PLC0415

    record = load_trial_record(services.blobs, row)
    meta = record.meta or {}
    door = parse_door_spec(meta["door"])
    face = meta.get("face") or row.face
    robot_row = session.get(RobotRow, row.robot_id) if row.robot_id is not None else None
    model = plan_svc.robot_model(robot_row.urdf if robot_row is not None else "default")
    arrays = record.arrays
    created = row.created_at if row.created_at.tzinfo else row.created_at.replace(tzinfo=timezone.utc)
    t0_ns = int(round(created.timestamp() * 1e9))
    t_ns = t0_ns + np.round(arrays["t_s"] * 1e9).astype(np.int64)
    M = np.stack([planar_to_transform(b) for b in arrays["base_xytheta"]])
    # the executor's wrench is in W at the TCP; /wrench's frame is the TCP's: turn it by the true hand pose
    R_WE = np.stack([model.ee_pose(b, q)[:3, :3] for b, q in zip(arrays["base_xytheta"], arrays["q"])])
    wrench_E = np.concatenate([np.einsum("nji,nj->ni", R_WE, arrays["force_W"]),
                               np.einsum("nji,nj->ni", R_WE, arrays["torque_W"])], axis=1)
    turns = door.handle_on(face) is not None and door.handle_on(face).type in ("lever", "knob")
    path = _temp_file(f"trial-{row.id}")
    try:
        with Recording(path, RecordingConfig(), _robot_of(session, row.robot_id)) as rec:
            result = meta.get("result") or {}
            rec.note("info", f"doorkit trial {row.id} ({row.mode}, seed {row.seed}) of plan {row.plan_id}, door "
                             f"{row.door_id}: the door as stored, simulated", t0_ns)
            rec.add_door(door, t0_ns)
            rec.add_robot_series(t_ns, M=M, a=arrays["q"], leaf_angle_rad=arrays["leaf_angle_rad"],
                                 handle_turn_rad=arrays["handle_position"] if turns else None, wrench=wrench_E,
                                 face=face)
            previous = None
            for t, phase in zip(t_ns.tolist(), record.phase):
                if phase != previous:
                    rec.note("info", f"trial phase {phase} from t = {(t - t0_ns) * 1e-9:.2f} s", t, "doorkit.trial")
                    previous = phase
            for t_s, text in record.events:
                rec.note("info", str(text), t0_ns + int(round(float(t_s) * 1e9)), "doorkit.trial")
            for frame in record.frames:  # what the robot saw at each look
                publish.trial_frame(rec, frame, t0_ns + int(round(frame.t_s * 1e9)))
            end = int(t_ns[-1]) if len(t_ns) else t0_ns
            from pipeline.execution.outcome_text import outcome_of_result, outcome_sentence  # noqa: PLC0415

            said = outcome_sentence({"cause": row.cause, **result})
            level = {"passed": "info", "opened": "info",
                     "opened_stopped": "warning"}.get(outcome_of_result(result), "error")
            rec.note(level, said, end)
        return path, rec.close()
    except BaseException:
        path.unlink(missing_ok=True)
        raise

