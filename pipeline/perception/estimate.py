"""The handle estimate: the contract printed by ``doorkit detect --json``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CLUSTER_UV_MAX", "HandleEstimate"]

CLUSTER_UV_MAX = 4000  # pixels kept in cluster_uv: enough to draw, small in JSON


@dataclass(frozen=True)
class HandleEstimate:
    """Result of handle localisation.

    p_WH (3,) grasp point in W [m]; n_W (3,) unit door normal pointing to the camera side;
    X_WH (4, 4) grasp frame; plane_W (4,) [a, b, c, d] with n.p + d = 0 in W;
    box_xyxy (4,) pixels in the reference frame; sigma_p_m the believed 1-sigma position error [m].
    sigma_n_rad the believed 1-sigma angle of n_W (X_WH's z) [rad]; normal_source where n_W came
    from: "leaf" (a plane over the leaf around the handle), "local" (the plane near the handle),
    "+"-joined when fused frames differ.
    cluster_uv (N, 2) int32 [u, v] pixels of the handle cluster found in the reference frame (``frame_index``)
    used, subsampled evenly to at most ``CLUSTER_UV_MAX`` points (None when not found / not given).
    box_source: which source gave the box used ("prior", "detector", "scale:640", "tile",
    "depth-proposal"); box_score: its score in the ranking in [0, 1] (without a map: the ranking's
    probability that the box holds the handle, boxes/rank.py; with a map: the detector's score,
    1 for the prior box); confidence: without a map, the
    calibrated probability in [0, 1] that the estimate is on the handle (the ranking's score,
    fitted on simulated frames), for the caller to threshold; None with a map.
    When ``found`` is False every geometric field is None and ``reason`` says why.
    """

    found: bool
    reason: str
    method: str
    p_WH: np.ndarray | None = None
    n_W: np.ndarray | None = None
    X_WH: np.ndarray | None = None
    plane_W: np.ndarray | None = None
    box_xyxy: np.ndarray | None = None
    n_points: int = 0
    sigma_p_m: float | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)
    handle_type: str | None = None
    detector: str | None = None
    frame_index: int | None = None
    sigma_n_rad: float | None = None
    normal_source: str | None = None
    cluster_uv: np.ndarray | None = None
    box_source: str | None = None
    box_score: float | None = None
    confidence: float | None = None

    @classmethod
    def not_found(cls, reason: str, method: str, timing_ms: dict | None = None, **extra) -> "HandleEstimate":
        return cls(found=False, reason=reason, method=method, timing_ms=dict(timing_ms or {}), **extra)

    def to_json(self, with_pixels: bool = True) -> dict:
        """As JSON; ``with_pixels=False`` leaves ``cluster_uv`` out (None): up to 4,000 pixel pairs,
        about 7 kB, that a live stream's state and events do not need."""
        def arr(a):
            return None if a is None else np.asarray(a, dtype=float).tolist()

        return {
            "found": self.found,
            "reason": self.reason,
            "p_WH": arr(self.p_WH),
            "n_W": arr(self.n_W),
            "X_WH": arr(self.X_WH),
            "plane_W": arr(self.plane_W),
            "box_xyxy": arr(self.box_xyxy),
            "n_points": int(self.n_points),
            "sigma_p_m": None if self.sigma_p_m is None else float(self.sigma_p_m),
            "method": self.method,
            "timing_ms": {k: round(float(v), 3) for k, v in self.timing_ms.items()},
            "handle_type": self.handle_type,
            "detector": self.detector,
            "frame_index": self.frame_index,
            "sigma_n_rad": None if self.sigma_n_rad is None else float(self.sigma_n_rad),
            "normal_source": self.normal_source,
            "cluster_uv": (None if self.cluster_uv is None or not with_pixels
                           else np.asarray(self.cluster_uv, dtype=np.int64).tolist()),
            "box_source": self.box_source,
            "box_score": None if self.box_score is None else float(self.box_score),
            "confidence": None if self.confidence is None else float(self.confidence),
        }
