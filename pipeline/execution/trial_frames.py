"""What the robot saw at each look of a trial, kept in its record for the console's replay: one
colour frame of the capture, downscaled and JPEG-encoded (a few kB), the intrinsics scaled to it,
the camera pose the robot believed and the true one, the detection's box in the small image, and
the estimate beside the truth.

Frames of reference (docs/conventions.md): the image was rendered from ``X_WC_true`` (the camera
where it truly was, in W); the robot labelled it with ``X_WC`` (where it believed the camera was,
in the frame W it believes it is in) and estimated ``X_WH`` through that. ``X_WH_true`` is the
true handle in W; ``X_WH_true_believed`` the true handle in the frame the robot believes it is in
(W moved by the localisation error), the one ``error_mm`` is measured against (as the trial's
``estimate_error_mm``); ``error_in_W_mm`` is against ``X_WH_true``.

In the small image, ``uv_true`` is where the true grasp point lies (projected through the true
camera) and ``uv_estimate`` where the estimate lies as the camera saw it (projected through the
believed camera, the pose it was computed with): the two coincide when the camera measured the
handle right, whatever the pose errors; ``box_xyxy`` is the detector's box, scaled to the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics, project_points
from pipeline.geometry.se3 import invert

__all__ = ["TrialFrameConfig", "TrialFrame", "trial_frame", "decode_jpeg"]


@dataclass(frozen=True)
class TrialFrameConfig:
    """width_px: the kept image's width [px] (its height follows the aspect ratio; never wider
    than the capture); jpeg_quality: JPEG quality in [1, 100]."""

    width_px: int = 320
    jpeg_quality: int = 85

    def __post_init__(self) -> None:
        if isinstance(self.width_px, bool) or not isinstance(self.width_px, int) or self.width_px < 16:
            raise ValueError(f"width_px: expected an integer >= 16 [px], got {self.width_px!r}")
        if isinstance(self.jpeg_quality, bool) or not isinstance(self.jpeg_quality, int) \
                or not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality: expected an integer in [1, 100], got {self.jpeg_quality!r}")


def _matrix_or_none(X) -> list | None:
    return None if X is None else np.asarray(X, dtype=float).tolist()


def _float_or_none(x) -> float | None:
    return None if x is None else float(x)


@dataclass(frozen=True)
class TrialFrame:
    """One look's frame (module doc). jpeg: the image (``width`` × ``height`` px, RGB encoded as
    JPEG); K (3, 3) intrinsics of that image; X_WC, X_WC_true (4, 4); box_xyxy (4,) [px in this
    image] or None; box_source, box_score: the estimate's (None when not given); found, reason:
    the estimate's; X_WH (4, 4) the estimate or None; X_WH_true, X_WH_true_believed (4, 4);
    error_mm, error_in_W_mm [mm] (None when not found); sigma_p_m [m]; uv_true, uv_estimate (2,)
    [px in this image] or None (behind the camera / not found); stage ("look", "refine"; without
    a map also "survey", "type"), t_s the sim time [s], frame_index the capture frame kept (the
    estimate's reference frame)."""

    stage: str
    t_s: float
    frame_index: int
    width: int
    height: int
    jpeg: bytes
    K: np.ndarray
    X_WC: np.ndarray
    X_WC_true: np.ndarray
    found: bool
    reason: str
    X_WH: np.ndarray | None
    X_WH_true: np.ndarray
    X_WH_true_believed: np.ndarray
    error_mm: float | None
    error_in_W_mm: float | None
    sigma_p_m: float | None
    box_xyxy: np.ndarray | None
    box_source: str | None
    box_score: float | None
    uv_true: np.ndarray | None
    uv_estimate: np.ndarray | None

    def to_json(self) -> dict:
        """Everything but the image, JSON-ready; ``jpeg_bytes`` says its size."""
        return {"stage": self.stage, "t_s": float(self.t_s), "frame_index": int(self.frame_index),
                "width": int(self.width), "height": int(self.height), "jpeg_bytes": len(self.jpeg),
                "K": _matrix_or_none(self.K), "X_WC": _matrix_or_none(self.X_WC),
                "X_WC_true": _matrix_or_none(self.X_WC_true), "found": bool(self.found), "reason": self.reason,
                "X_WH": _matrix_or_none(self.X_WH), "X_WH_true": _matrix_or_none(self.X_WH_true),
                "X_WH_true_believed": _matrix_or_none(self.X_WH_true_believed),
                "error_mm": _float_or_none(self.error_mm), "error_in_W_mm": _float_or_none(self.error_in_W_mm),
                "sigma_p_m": _float_or_none(self.sigma_p_m), "box_xyxy": _matrix_or_none(self.box_xyxy),
                "box_source": self.box_source, "box_score": _float_or_none(self.box_score),
                "uv_true": _matrix_or_none(self.uv_true), "uv_estimate": _matrix_or_none(self.uv_estimate)}

    @classmethod
    def from_json(cls, d: dict, jpeg: bytes) -> "TrialFrame":
        """The inverse of :meth:`to_json` with the image's bytes (ValueError naming a missing field)."""
        required = ("stage", "t_s", "frame_index", "width", "height", "K", "X_WC", "X_WC_true", "found",
                    "X_WH_true", "X_WH_true_believed")
        missing = [k for k in required if k not in d]
        if missing:
            raise ValueError(f"frame: lacks {missing}")

        def arr(name):
            v = d.get(name)
            return None if v is None else np.asarray(v, dtype=float)

        return cls(stage=str(d["stage"]), t_s=float(d["t_s"]), frame_index=int(d["frame_index"]),
                   width=int(d["width"]), height=int(d["height"]), jpeg=bytes(jpeg), K=arr("K"), X_WC=arr("X_WC"),
                   X_WC_true=arr("X_WC_true"), found=bool(d["found"]), reason=str(d.get("reason", "")),
                   X_WH=arr("X_WH"), X_WH_true=arr("X_WH_true"), X_WH_true_believed=arr("X_WH_true_believed"),
                   error_mm=_float_or_none(d.get("error_mm")), error_in_W_mm=_float_or_none(d.get("error_in_W_mm")),
                   sigma_p_m=_float_or_none(d.get("sigma_p_m")), box_xyxy=arr("box_xyxy"),
                   box_source=d.get("box_source"), box_score=_float_or_none(d.get("box_score")),
                   uv_true=arr("uv_true"), uv_estimate=arr("uv_estimate"))


def _project(X_WC: np.ndarray, K: np.ndarray, width: int, height: int, p_W: np.ndarray) -> np.ndarray | None:
    p_C = (invert(X_WC) @ np.r_[np.asarray(p_W, dtype=float)[:3], 1.0])[:3]
    uv, in_front = project_points(p_C[None], CameraIntrinsics.from_K(K, width, height))
    return uv[0] if in_front[0] else None


def decode_jpeg(jpeg: bytes) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a frame's JPEG (ValueError when it is not one)."""
    import cv2  # noqa: PLC0415

    bgr = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("jpeg: not a decodable JPEG image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def trial_frame(capture, est, *, stage: str, X_WC_true: np.ndarray, X_WH_true: np.ndarray,
                X_WH_true_believed: np.ndarray, config: TrialFrameConfig = TrialFrameConfig()) -> TrialFrame:
    """The :class:`TrialFrame` of one look: ``capture`` (a Capture labelled with the believed
    camera pose), ``est`` its HandleEstimate, ``X_WC_true`` (4, 4) where the camera truly was,
    ``X_WH_true`` (4, 4) the true handle in W and ``X_WH_true_believed`` (4, 4) in the frame the
    robot believes it is in; the frame kept is the estimate's reference frame (else the first),
    its time the capture's timestamp of that frame (0 without timestamps)."""
    import cv2  # noqa: PLC0415

    i = int(est.frame_index) if est.found and est.frame_index is not None else 0
    if not 0 <= i < capture.n_frames:
        raise ValueError(f"est.frame_index: {i} is not a frame of the {capture.n_frames}-frame capture")
    H, W = capture.height, capture.width
    width = min(config.width_px, W)
    height = max(1, int(round(H * width / W)))
    s = width / W
    small = cv2.resize(capture.color[i], (width, height), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
    if not ok:
        raise ValueError("color: the frame could not be JPEG-encoded")
    K = capture.intrinsics.scaled(s).K
    X_WC = np.asarray(capture.camera_pose(i), dtype=float)
    X_true, H_true, H_believed = (np.asarray(X, dtype=float) for X in (X_WC_true, X_WH_true, X_WH_true_believed))
    X_WH = None if not est.found or est.X_WH is None else np.asarray(est.X_WH, dtype=float)
    error = error_W = p_est = None
    if X_WH is not None:  # the grasp point as the trial's estimate entry measures it
        p_est = np.asarray(est.p_WH if est.p_WH is not None else X_WH[:3, 3], dtype=float)
        error = float(np.linalg.norm(p_est - H_believed[:3, 3]) * 1e3)
        error_W = float(np.linalg.norm(p_est - H_true[:3, 3]) * 1e3)
    box = None if est.box_xyxy is None else np.asarray(est.box_xyxy, dtype=float) * s
    t_s = float(capture.timestamp[i]) if capture.timestamp is not None else 0.0
    return TrialFrame(stage=str(stage), t_s=t_s, frame_index=i, width=width, height=height,
                      jpeg=data.tobytes(), K=K, X_WC=X_WC, X_WC_true=X_true, found=bool(est.found),
                      reason=str(est.reason), X_WH=X_WH, X_WH_true=H_true, X_WH_true_believed=H_believed,
                      error_mm=error, error_in_W_mm=error_W, sigma_p_m=_float_or_none(est.sigma_p_m),
                      box_xyxy=box, box_source=est.box_source, box_score=_float_or_none(est.box_score),
                      uv_true=_project(X_true, K, width, height, H_true[:3, 3]),
                      uv_estimate=None if p_est is None else _project(X_WC, K, width, height, p_est))
