"""The live robot's camera in the 3D view: a frustum at its pose X_WC with the latest colour frame on it,
the detection drawn in (box yellow, handle points magenta, grasp point estimated red / prior blue), as
the console's live view draws it."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.geometry.se3 import rotation_to_quat_wxyz

LIVE_CAMERA_NODE = "/live/camera"
IMAGE_WIDTH_PX = 320  # the picture on the frustum: enough to see the handle, ≈ 10 kB of JPEG a frame


def _project(K: np.ndarray, X_CW: np.ndarray, p_W) -> tuple[float, float] | None:
    q = X_CW[:3, :3] @ np.asarray(p_W, dtype=float) + X_CW[:3, 3]
    if q[2] <= 1e-6:
        return None
    return float(K[0, 0] * q[0] / q[2] + K[0, 2]), float(K[1, 1] * q[1] / q[2] + K[1, 2])


def detection_picture(color: np.ndarray, estimate: dict | None, X_WC, K, prior_X_WH=None,
                      width_px: int = IMAGE_WIDTH_PX) -> np.ndarray:
    """``color`` (H, W, 3) RGB scaled to ``width_px`` wide with the detection drawn on it."""
    H, W = color.shape[:2]
    s = width_px / W
    img = cv2.resize(np.ascontiguousarray(color), (width_px, max(1, round(H * s))), interpolation=cv2.INTER_AREA)
    est = estimate or {}
    uv = est.get("cluster_uv")
    if uv is not None and not isinstance(uv, dict) and len(uv):
        px = np.round(np.asarray(uv, dtype=float) * s).astype(int)
        ok = (px[:, 0] >= 0) & (px[:, 0] < img.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < img.shape[0])
        img[px[ok, 1], px[ok, 0]] = (255, 0, 220)
    if est.get("box_xyxy") is not None:
        x0, y0, x1, y1 = (int(round(v * s)) for v in est["box_xyxy"])
        cv2.rectangle(img, (x0, y0), (x1, y1), (255, 212, 0), 1)
    if X_WC is not None and K is not None:
        K = np.asarray(K, dtype=float)
        X_WC = np.asarray(X_WC, dtype=float)
        X_CW = np.linalg.inv(X_WC)
        marks = [(est.get("p_WH") if est.get("found") else None, (255, 32, 32)),
                 (None if prior_X_WH is None else np.asarray(prior_X_WH, dtype=float)[:3, 3], (42, 123, 255))]
        for p_W, rgb in marks:
            q = None if p_W is None else _project(K, X_CW, p_W)
            if q is not None:
                cv2.drawMarker(img, (int(round(q[0] * s)), int(round(q[1] * s))), rgb, cv2.MARKER_CROSS, 9, 2)
    return img


def show_live_camera(scene_api, payload: dict) -> bool:
    """Put the frustum with the picture at the frame's X_WC (node replaced in place). False when the
    event has no colour frame (streamed to another worker, or nothing in this process wanted arrays)."""
    color, X_WC, K = payload.get("color"), payload.get("X_WC"), payload.get("K")
    if not isinstance(color, np.ndarray) or color.ndim != 3 or X_WC is None or K is None:
        return False
    K = np.asarray(K, dtype=float)
    X_WC = np.asarray(X_WC, dtype=float)
    H, W = color.shape[:2]
    picture = detection_picture(color, payload.get("estimate"), X_WC, K, payload.get("prior_X_WH"))
    scene_api.add_camera_frustum(LIVE_CAMERA_NODE, fov=float(2 * np.arctan2(H / 2, K[1, 1])), aspect=W / H,
                                 scale=0.2, color=(40, 90, 200), image=picture, format="jpeg", jpeg_quality=80,
                                 wxyz=rotation_to_quat_wxyz(X_WC[:3, :3]), position=X_WC[:3, 3])
    return True
