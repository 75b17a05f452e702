"""A perforated metal panel added to a simulated frame: the distractor real cabinets and racks stand beside.

Real server racks and cabinets put a perforated mesh door next to the handle's door. Its depth
alternates: the sensor sees the panel's face between the holes and, through them, whatever lies
behind (the rack's interior, a wall); its colour is a regular pattern of bright metal and dark
holes, which a colour detector may box as a handle. ``add_perforated_panel`` draws one into a
capture's frame by ray casting against two planes: the panel (the given plane shifted toward the
camera by ``standoff_m``) and the surface behind it (``behind_m`` farther), the holes a square
grid of circles of ``hole_radius_m`` every ``pitch_m`` laid out on the panel's own plane (so they
shrink with distance and foreshorten with the view), with the sensor's depth noise.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.geometry.plane import Plane
from pipeline.io.capture import Capture

__all__ = ["PanelConfig", "add_perforated_panel", "panel_region_beside"]


@dataclass(frozen=True)
class PanelConfig:
    """pitch_m: hole spacing on the panel [m]; hole_radius_m: hole radius [m]; standoff_m: the
    panel's face this far in front of the given plane [m]; behind_m: what the holes show lies this
    far behind the panel [m]; depth_rms_at_1m_m: depth noise at 1 m (grows with z^2) [m];
    hole_dropout: share of the hole pixels with no depth (mixed returns at the rims) [0-1];
    metal_rgb / hole_rgb: colours [0-255]; seed: noise seed."""

    pitch_m: float = 0.008
    hole_radius_m: float = 0.0025
    standoff_m: float = 0.0
    behind_m: float = 0.15
    depth_rms_at_1m_m: float = 0.0024
    hole_dropout: float = 0.3
    metal_rgb: tuple[int, int, int] = (150, 152, 155)
    hole_rgb: tuple[int, int, int] = (25, 25, 28)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < 2.0 * self.hole_radius_m < self.pitch_m:
            raise ValueError(f"hole_radius_m / pitch_m: need 0 < 2 r < pitch [m], got {self.hole_radius_m}, {self.pitch_m}")
        if self.behind_m <= 0.0 or not 0.0 <= self.hole_dropout <= 1.0:
            raise ValueError("behind_m > 0 [m] and hole_dropout in [0, 1] required")


def add_perforated_panel(capture: Capture, frame: int, region_xyxy: tuple[int, int, int, int], plane_C: Plane,
                         config: PanelConfig = PanelConfig()) -> Capture:
    """``capture`` with a perforated panel covering ``region_xyxy`` (x0, y0, x1, y1) px of frame
    ``frame``, its face on ``plane_C`` (camera on the positive side) moved ``standoff_m`` toward the
    camera. Only that frame's colour and depth change."""
    x0, y0, x1, y1 = (int(v) for v in region_xyxy)
    height, width = capture.depth.shape[1:]
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ValueError(f"region_xyxy: need a non-empty region inside the {width}x{height} image, got {region_xyxy}")
    if not 0 <= frame < capture.n_frames:
        raise ValueError(f"frame: the capture has {capture.n_frames} frame(s), got {frame}")
    K = capture.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    vv, uu = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    rays = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], axis=-1)
    n = np.asarray(plane_C.normal, dtype=float)
    denom = rays @ n
    if np.any(denom >= -1e-6):
        raise ValueError("plane_C: the panel region must look at the plane's camera side (every ray meeting it)")
    face_offset = plane_C.offset - config.standoff_m  # n.p + d = 0 moved toward the camera (n points to it)
    z_face = -face_offset / denom
    z_back = -(face_offset + config.behind_m) / denom
    # hole pattern in the panel's own 2D basis
    p = rays * z_face[..., None]
    e1 = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a, b = p @ e1, p @ e2
    da = (a / config.pitch_m) - np.round(a / config.pitch_m)
    db = (b / config.pitch_m) - np.round(b / config.pitch_m)
    hole = (da * da + db * db) * config.pitch_m ** 2 < config.hole_radius_m ** 2
    rng = np.random.default_rng(config.seed)
    z = np.where(hole, z_back, z_face)
    z = z + rng.normal(0.0, 1.0, z.shape) * config.depth_rms_at_1m_m * z * z
    scale = capture.depth_scale
    raw = np.clip(np.round(z / scale), 0, 65535).astype(np.uint16)
    raw[hole & (rng.random(z.shape) < config.hole_dropout)] = 0
    depth = capture.depth.copy()
    depth[frame, y0:y1, x0:x1] = raw
    color = capture.color.copy()
    shade = np.where(hole[..., None], np.array(config.hole_rgb, float), np.array(config.metal_rgb, float))
    shade = shade + rng.normal(0.0, 6.0, shade.shape)
    color[frame, y0:y1, x0:x1] = np.clip(shade, 0, 255).astype(np.uint8)
    return replace(capture, depth=depth, color=color)


def panel_region_beside(box_xyxy: np.ndarray, width: int, height: int, min_width_px: int = 200
                        ) -> tuple[int, int, int, int] | None:
    """A band beside ``box_xyxy`` (the handle's box; on the side with more room) for a panel, a
    margin of 1.5 box widths (>= 60 px) away, 520 px tall at most around the box's centre, reaching
    the image's edge; None when neither side leaves ``min_width_px``."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    margin = max(60.0, 1.5 * (x1 - x0))
    cy = 0.5 * (y0 + y1)
    top, bottom = int(max(0, cy - 260)), int(min(height, cy + 260))
    left_room, right_room = x0 - margin, width - (x1 + margin)
    if max(left_room, right_room) < min_width_px:
        return None
    if right_room >= left_room:
        return int(x1 + margin), top, int(width), bottom
    return 0, top, int(x0 - margin), bottom
