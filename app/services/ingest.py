"""Store a validated capture: the bundle and its display cloud as blobs, the metadata as a row."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.db.models import CaptureRow
from app.services.captures import cloud_to_bytes, display_cloud, normalised_bundle
from app.services.storage import BlobWrites
from pipeline.io.capture import Capture


def ingest_capture(session: Session, writes: BlobWrites, capture: Capture, *, name: str, source: str,
                   display_points: int, raw_npz: bytes | None = None, robot_id: int | None = None,
                   map_id: int | None = None) -> tuple[CaptureRow, dict]:
    """Adds (not commits) the row; returns it with the event payload (display cloud of the last frame with
    depth). ValueError when that cloud would be empty: a capture is never stored showing nothing."""
    bundle = raw_npz if raw_npz is not None else normalised_bundle(capture)
    ref = writes.put(bundle, "npz")
    # the display cloud of the last frame that has depth (a last frame without any would show nothing)
    with_depth = [i for i in range(capture.n_frames) if capture.depth[i].any()]
    frame = with_depth[-1] if with_depth else capture.n_frames - 1
    points_W, colors = display_cloud(capture, frame, display_points, seed=int(ref.sha256[:8], 16))
    if len(points_W) == 0:  # capture_from_arrays refuses all-zero depth; this is the last line of defence
        raise ValueError(f"depth: frame {frame} gives no 3D point (no valid depth), nothing to store")
    cloud = writes.put(cloud_to_bytes(points_W, colors, frame), "cloud.npz")
    row = CaptureRow(name=name[:200], source=source, robot_id=robot_id, map_id=map_id, sha256=ref.sha256,
                     size_bytes=ref.size_bytes, n_frames=capture.n_frames, width=capture.width, height=capture.height,
                     depth_scale=float(capture.depth_scale), K=capture.K.tolist(), has_pose=capture.X_WC is not None,
                     X_WC=None if capture.X_WC is None else capture.X_WC.tolist(),
                     cloud_sha256=cloud.sha256, cloud_points=int(len(points_W)))
    session.add(row)
    payload = {"robot_id": robot_id, "map_id": map_id, "points_W": points_W, "colors": colors,
               "X_WC": None if capture.X_WC is None else capture.X_WC[frame].tolist(), "frame_index": frame}
    return row, payload
