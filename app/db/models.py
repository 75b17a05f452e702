"""Typed SQLAlchemy 2 models. Large arrays live in blobs on disk (see app.services.blobs); rows keep
their sha256 and the metadata. Rows that users edit carry ``version`` (optimistic locking: SQLAlchemy
adds ``WHERE version = :old`` to every UPDATE, and the API checks ``If-Match`` first)."""

from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import JSON, Boolean, Float, ForeignKey, Integer, String, Text
from sqlalchemy import false as sa_false
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import DateTime as _DateTime
from sqlalchemy.types import TypeDecorator


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class DateTime(TypeDecorator):
    """Timezone-aware UTC on both backends (SQLite hands back naive datetimes)."""

    impl = _DateTime(timezone=True)
    cache_ok = True

    def __init__(self, timezone: bool = True):
        super().__init__()

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is not None:
            value = value.astimezone(timezone.utc)
        return value

    def process_result_value(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value


class Base(DeclarativeBase):
    pass


class Timestamps:
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class MapRow(Timestamps, Base):
    """A ROS map_server occupancy map; the image (PGM/PNG as uploaded) is a blob."""

    __tablename__ = "maps"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    resolution_m: Mapped[float] = mapped_column(Float)
    origin_xyyaw: Mapped[list] = mapped_column(JSON)
    occupied_thresh: Mapped[float] = mapped_column(Float)
    free_thresh: Mapped[float] = mapped_column(Float)
    negate: Mapped[bool] = mapped_column(Boolean)
    mode: Mapped[str] = mapped_column(String(20))
    width_px: Mapped[int] = mapped_column(Integer)
    height_px: Mapped[int] = mapped_column(Integer)
    image_format: Mapped[str] = mapped_column(String(8))
    image_sha256: Mapped[str] = mapped_column(String(64))
    walls: Mapped[list] = mapped_column(JSON, default=list)
    version: Mapped[int] = mapped_column(Integer, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)
    __mapper_args__ = {"version_id_col": version}


class DoorRow(Timestamps, Base):
    """The contract's door spec (JSON) on a map."""

    __tablename__ = "doors"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    map_id: Mapped[int | None] = mapped_column(ForeignKey("maps.id", ondelete="RESTRICT"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    spec: Mapped[dict] = mapped_column(JSON)
    version: Mapped[int] = mapped_column(Integer, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)
    __mapper_args__ = {"version_id_col": version}


class RobotRow(Timestamps, Base):
    """A robot: URDF reference, camera mount, last known base pose M (4x4) and arm joints a (7,)."""

    __tablename__ = "robots"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    urdf: Mapped[str] = mapped_column(String(500))
    camera_mount: Mapped[dict] = mapped_column(JSON)
    map_id: Mapped[int | None] = mapped_column(ForeignKey("maps.id", ondelete="RESTRICT"))
    target_door_id: Mapped[int | None] = mapped_column(ForeignKey("doors.id", ondelete="SET NULL"))
    M: Mapped[list | None] = mapped_column(JSON)
    a: Mapped[list | None] = mapped_column(JSON)
    state: Mapped[dict] = mapped_column(JSON, default=dict)
    version: Mapped[int] = mapped_column(Integer, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)
    __mapper_args__ = {"version_id_col": version}


class CaptureRow(Timestamps, Base):
    """Metadata of a capture bundle; the .npz and its display cloud are blobs named by sha256."""

    __tablename__ = "captures"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    source: Mapped[str] = mapped_column(String(20))
    robot_id: Mapped[int | None] = mapped_column(ForeignKey("robots.id", ondelete="SET NULL"), index=True)
    map_id: Mapped[int | None] = mapped_column(ForeignKey("maps.id", ondelete="SET NULL"))
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    size_bytes: Mapped[int] = mapped_column(Integer)
    n_frames: Mapped[int] = mapped_column(Integer)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    depth_scale: Mapped[float] = mapped_column(Float)
    K: Mapped[list] = mapped_column(JSON)
    has_pose: Mapped[bool] = mapped_column(Boolean)
    X_WC: Mapped[list | None] = mapped_column(JSON, nullable=True)  # (l, 4, 4) camera poses; None: W = C
    cloud_sha256: Mapped[str] = mapped_column(String(64))
    cloud_points: Mapped[int] = mapped_column(Integer)


class DetectionRow(Timestamps, Base):
    """One run of detect_handle on a capture, against a door's prior or (door_id null) without a door
    (no map: no prior, so face, prior_X_WH and the offsets are null too), and whether it was applied."""

    __tablename__ = "detections"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    door_id: Mapped[int | None] = mapped_column(ForeignKey("doors.id", ondelete="CASCADE"), index=True)
    capture_id: Mapped[int | None] = mapped_column(ForeignKey("captures.id", ondelete="SET NULL"), index=True)
    door_version: Mapped[int | None] = mapped_column(Integer)
    face: Mapped[str | None] = mapped_column(String(4))
    found: Mapped[bool] = mapped_column(Boolean)
    reason: Mapped[str] = mapped_column(Text)
    estimate: Mapped[dict] = mapped_column(JSON)
    config: Mapped[dict] = mapped_column(JSON)
    prior_X_WH: Mapped[list | None] = mapped_column(JSON)
    distance_m: Mapped[float | None] = mapped_column(Float)
    angle_rad: Mapped[float | None] = mapped_column(Float)
    se3_distance_m: Mapped[float | None] = mapped_column(Float)
    applied_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    applied_door_version: Mapped[int | None] = mapped_column(Integer)
    # the door it was applied to: its own door, or for a door-less detection the one the request named
    applied_door_id: Mapped[int | None] = mapped_column(
        ForeignKey("doors.id", ondelete="SET NULL", name="fk_detections_applied_door_id_doors"))
    # the detect-batch job that stored it (also in config.job_id, as the API shows it); null: a request's
    job_id: Mapped[int | None] = mapped_column(Integer, index=True)


class PlanRow(Timestamps, Base):
    """A door-opening trajectory request and the planner's answer (status ok | refused)."""

    __tablename__ = "plans"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    door_id: Mapped[int] = mapped_column(ForeignKey("doors.id", ondelete="CASCADE"), index=True)
    door_version: Mapped[int] = mapped_column(Integer)
    robot_id: Mapped[int | None] = mapped_column(ForeignKey("robots.id", ondelete="SET NULL"))
    face: Mapped[str | None] = mapped_column(String(4))
    status: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str] = mapped_column(Text)
    colliding_part: Mapped[str | None] = mapped_column(String(200))
    request: Mapped[dict] = mapped_column(JSON)
    result: Mapped[dict] = mapped_column(JSON)
    n_waypoints: Mapped[int] = mapped_column(Integer)
    duration_s: Mapped[float] = mapped_column(Float)
    trigger: Mapped[str] = mapped_column(String(16), default="request")


class JobRow(Timestamps, Base):
    """Long work run in the background; progress in [0, 1]. A queued job is claimed by one service
    worker (``worker_id``; ``SELECT ... FOR UPDATE SKIP LOCKED`` on PostgreSQL); one whose worker died
    is queued again (``attempts`` counts the starts)."""

    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(40))
    params: Mapped[dict] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), index=True)
    worker_id: Mapped[int | None] = mapped_column(Integer)
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False, server_default=sa_false())
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str] = mapped_column(Text, default="")
    result: Mapped[dict | None] = mapped_column(JSON)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))


class TrialRow(Timestamps, Base):
    """A stored plan executed in simulation (``pipeline.execution.trial.run_trial``) and its outcome. The
    recorded time series is two blobs, as ``save_record`` writes them: ``trial.npz`` (arrays, phases) and
    ``trial.json`` (events, estimates, meta)."""

    __tablename__ = "trials"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    plan_id: Mapped[int | None] = mapped_column(ForeignKey("plans.id", ondelete="SET NULL"), index=True)
    door_id: Mapped[int] = mapped_column(ForeignKey("doors.id", ondelete="CASCADE"), index=True)
    door_version: Mapped[int] = mapped_column(Integer)
    robot_id: Mapped[int | None] = mapped_column(ForeignKey("robots.id", ondelete="SET NULL"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    face: Mapped[str] = mapped_column(String(4))
    mode: Mapped[str] = mapped_column(String(16))
    seed: Mapped[int] = mapped_column(Integer)
    detector: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16))
    message: Mapped[str] = mapped_column(Text, default="")
    success: Mapped[bool | None] = mapped_column(Boolean)
    cause: Mapped[str] = mapped_column(Text, default="")
    time_to_open_s: Mapped[float | None] = mapped_column(Float)
    peak_force_n: Mapped[float | None] = mapped_column(Float)
    result: Mapped[dict | None] = mapped_column(JSON)
    record_sha256: Mapped[str | None] = mapped_column(String(64))
    meta_sha256: Mapped[str | None] = mapped_column(String(64))
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))


class ServiceWorkerRow(Base):
    """A service process on this database (``doorkit serve``, one of ``--workers N``). On PostgreSQL it
    holds an advisory lock on its id while it lives, so any other worker can tell it is gone."""

    __tablename__ = "service_workers"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    host: Mapped[str] = mapped_column(String(200))
    pid: Mapped[int] = mapped_column(Integer)
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class EventPayloadRow(Base):
    """An event too large for a NOTIFY (8000 bytes): stored here, the notification carries its id."""

    __tablename__ = "event_payloads"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
