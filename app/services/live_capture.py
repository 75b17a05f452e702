"""A live robot's latest frame kept as a capture (``POST /api/robots/{id}/captures``), and its depth as a
picture for the console's live view (``GET /api/robots/{id}/depth.png``)."""

from __future__ import annotations

from datetime import datetime, timezone

from app.core.errors import ApiError
from app.db.models import RobotRow
from app.services import captures as cap_io
from app.services import events
from app.services.ingest import ingest_capture
from app.services.records import capture_public
from app.services.storage import blob_transaction


def _latest_or_404(hub, robot_id: int):
    capture = hub.latest_capture(robot_id)
    if capture is None:
        raise ApiError(404, f"robot_id: robot {robot_id} has streamed no frame to this server since it started",
                       "robot_id")
    return capture


def keep_latest_frame(hub, session, blobs, session_factory, robot: RobotRow, name: str | None,
                      display_points: int):
    """Store the robot's latest processed frame as a one-frame capture (source ``live``, the robot's id and
    map); publish ``capture.created``. Returns the CapturePublic. 404 when it has streamed no frame here."""
    capture = _latest_or_404(hub, robot.id)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    with blob_transaction(blobs, session_factory) as writes:
        row, payload = ingest_capture(session, writes, capture, name=name or f"{robot.name} live frame {stamp}",
                                      source="live", display_points=display_points, robot_id=robot.id,
                                      map_id=robot.map_id)
        session.commit()
    events.publish("capture.created", {"capture_id": row.id, **payload})
    return capture_public(row)


def latest_depth_png(hub, robot_id: int) -> bytes:
    """The latest frame's depth, colour-mapped as a capture's is (turbo, near blue, no data black)."""
    capture = _latest_or_404(hub, robot_id)
    if not (capture.depth[0] > 0).any():
        raise ApiError(404, f"robot_id: robot {robot_id}'s latest frame has no valid depth", "robot_id")
    return cap_io.depth_png(capture, 0, None, None, False)

