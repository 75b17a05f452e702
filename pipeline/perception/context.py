"""Per-frame working state of ``detect_handle`` and the small pixel/plane helpers its stages share."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane
from pipeline.io.door_spec import HandleSpec

__all__ = ["FrameContext", "DepthReader", "deproject_region", "strided_points", "oriented_to_camera", "box_int", "box_iou", "project_dir"]


def deproject_region(depth: np.ndarray, depth_scale: float, intr: CameraIntrinsics, x0: int, y0: int,
                      x1: int, y1: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Valid pixels of depth[y0:y1:stride, x0:x1:stride] -> points_C (N, 3) and pixels uv (N, 2)."""
    crop = depth[y0:y1:stride, x0:x1:stride]
    rr, cc = np.nonzero(crop)
    z = crop[rr, cc].astype(np.float64) * depth_scale
    u = x0 + cc * stride
    v = y0 + rr * stride
    pts = np.empty((len(z), 3))
    pts[:, 0] = (u - intr.cx) * (z / intr.fx)
    pts[:, 1] = (v - intr.cy) * (z / intr.fy)
    pts[:, 2] = z
    return pts, np.stack([u, v], axis=1)


def strided_points(depth: np.ndarray, depth_scale: float, intr: CameraIntrinsics, stride: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The whole depth image at ``stride`` as a grid: points_C (h, w, 3) [m] (0 where no depth) and
    z (h, w) [m], pixel (r, c) of the grid being image pixel (stride c, stride r)."""
    z = depth[::stride, ::stride].astype(np.float64) * depth_scale
    gh, gw = z.shape
    v, u = np.mgrid[0:gh, 0:gw] * stride
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(z.shape)], axis=-1)
    return rays * z[..., None], z


def oriented_to_camera(plane: Plane) -> Plane:
    """The camera (origin of C) is on the positive side: n . 0 + d > 0."""
    return plane if plane.offset > 0 else Plane(-plane.normal, -plane.offset)


def box_int(box: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    return (max(0, int(math.floor(x0))), max(0, int(math.floor(y0))), min(width, int(math.ceil(x1))),
            min(height, int(math.ceil(y1))))


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def project_dir(v: np.ndarray, n: np.ndarray) -> np.ndarray | None:
    w = v - (v @ n) * n
    norm = np.linalg.norm(w)
    return None if norm < 1e-6 else w / norm


@dataclass(frozen=True)
class DepthReader:
    """One frame's depth image (raw units, times depth_scale = metres) read back by region: what the
    grip refinement re-reads finer than the box's stride (``region``) and what the ray grip-end test
    reads in metres (``window``)."""

    depth: np.ndarray
    depth_scale: float
    intr: CameraIntrinsics

    def region(self, x0: int, y0: int, x1: int, y1: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
        """``deproject_region`` of this frame: points_C (N, 3) [m], uv (N, 2) px."""
        return deproject_region(self.depth, self.depth_scale, self.intr, x0, y0, x1, y1, stride)

    def window(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """depth[y0:y1, x0:x1] in metres (float64; 0 where no depth)."""
        return self.depth[y0:y1, x0:x1].astype(np.float64) * self.depth_scale


@dataclass
class FrameContext:
    """Per-frame working state (mutable on purpose: filled stage by stage). up_C (3,): world up in C;
    X_CH_prior (4, 4): the mapped grasp frame in C (None without a map); prior_box (4,) px."""

    index: int
    X_WC: np.ndarray
    up_C: np.ndarray
    face: str | None = None
    handle: HandleSpec | None = None
    X_CH_prior: np.ndarray | None = None
    prior_box: np.ndarray | None = None
    note: str = ""
    detector_name: str = "prior"
