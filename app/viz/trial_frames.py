"""What the robot saw, in a played-back trial: at time t the last look's camera as a frustum at the
pose the robot *believed* it had, its captured image on it (the detector's box yellow, the true
handle a green ring, the estimate a red cross, as the console draws them), a thin grey frustum where
the camera truly was, and the estimated grasp point (red) beside the true one (green) in W.

The frames are a record's ``frames`` (``pipeline.execution.trial_frames.TrialFrame``); a record
without them (prior mode, an older record) draws nothing. Nodes change only when the look shown
changes, so playing back at 30 Hz sends each picture once."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.geometry.se3 import rotation_to_quat_wxyz

FRAMES_ROOT = "/trial/frames"
CAMERA_NODE = f"{FRAMES_ROOT}/camera"  # the believed camera with the picture
TRUE_CAMERA_NODE = f"{FRAMES_ROOT}/camera_true"
ESTIMATE_NODE = f"{FRAMES_ROOT}/estimate"
TRUTH_NODE = f"{FRAMES_ROOT}/truth"
BOX_RGB = (255, 212, 0)
TRUE_RGB = (32, 208, 64)
ESTIMATE_RGB = (255, 32, 32)
CAMERA_RGB = (40, 90, 200)
TRUE_CAMERA_RGB = (150, 150, 150)


def frame_picture(frame) -> np.ndarray:
    """The frame's image (RGB, its own size) with the box and the two grasp points drawn."""
    from pipeline.execution.trial_frames import decode_jpeg  # noqa: PLC0415

    img = np.ascontiguousarray(decode_jpeg(frame.jpeg))
    if frame.box_xyxy is not None:
        x0, y0, x1, y1 = (int(round(float(v))) for v in frame.box_xyxy)
        cv2.rectangle(img, (x0, y0), (x1, y1), BOX_RGB, 1)
    if frame.uv_true is not None:  # a ring, so the estimate's cross stays visible inside it when they agree
        cv2.circle(img, (int(round(float(frame.uv_true[0]))), int(round(float(frame.uv_true[1])))), 8, TRUE_RGB, 1)
    if frame.uv_estimate is not None:
        uv = frame.uv_estimate
        cv2.drawMarker(img, (int(round(float(uv[0]))), int(round(float(uv[1])))), ESTIMATE_RGB, cv2.MARKER_CROSS, 9, 2)
    return img


def shown_index(frames, t: float) -> int | None:
    """Index of the last frame captured at or before t [s] (None before the first look)."""
    times = np.array([f.t_s for f in frames], dtype=float)
    k = int(np.searchsorted(times, float(t) + 1e-9, side="right")) - 1
    return k if k >= 0 else None


class TrialFramesLayer:
    """The frames of one played-back record in a viser scene (``scene_api``: ``server.scene``)."""

    def __init__(self, scene_api) -> None:
        self.scene_api = scene_api
        self.frames: list = []
        self.shown: int | None = None
        self._pictures: dict[int, np.ndarray] = {}

    def load(self, frames) -> None:
        self.clear()
        self.frames = sorted(frames, key=lambda f: f.t_s)

    def clear(self) -> None:
        self.frames, self._pictures = [], {}
        self._show(None)

    def show_at(self, t: float) -> int | None:
        """The look seen last at time t [s] (nodes replaced only when it changes); its index."""
        self._show(shown_index(self.frames, t) if self.frames else None)
        return self.shown

    def _remove_all(self) -> None:
        for name in (CAMERA_NODE, TRUE_CAMERA_NODE, ESTIMATE_NODE, TRUTH_NODE, FRAMES_ROOT):
            handle = self.scene_api.get_handle_by_name(name)
            if handle is not None:
                handle.remove()

    def _show(self, k: int | None) -> None:
        if k == self.shown:
            return
        self.shown = k
        self._remove_all()
        if k is None:
            return
        f = self.frames[k]
        if k not in self._pictures:
            self._pictures[k] = frame_picture(f)
        K = np.asarray(f.K, dtype=float)
        fov, aspect = float(2 * np.arctan2(f.height / 2, K[1, 1])), f.width / f.height
        X_WC, X_true = np.asarray(f.X_WC, dtype=float), np.asarray(f.X_WC_true, dtype=float)
        api = self.scene_api
        api.add_camera_frustum(CAMERA_NODE, fov=fov, aspect=aspect, scale=0.2, color=CAMERA_RGB,
                               image=self._pictures[k], format="jpeg", jpeg_quality=85,
                               wxyz=rotation_to_quat_wxyz(X_WC[:3, :3]), position=X_WC[:3, 3])
        api.add_camera_frustum(TRUE_CAMERA_NODE, fov=fov, aspect=aspect, scale=0.2, thickness=0.004,
                               color=TRUE_CAMERA_RGB, wxyz=rotation_to_quat_wxyz(X_true[:3, :3]),
                               position=X_true[:3, 3])
        api.add_icosphere(TRUTH_NODE, radius=0.012, color=TRUE_RGB, position=np.asarray(f.X_WH_true)[:3, 3])
        if f.X_WH is not None:
            api.add_icosphere(ESTIMATE_NODE, radius=0.012, color=ESTIMATE_RGB, position=np.asarray(f.X_WH)[:3, 3])
