"""Fuse per-frame handle estimates in W: Huber-weighted mean around the median, honest sigma."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.se3 import make_transform

__all__ = ["FrameEstimate", "FusedEstimate", "fuse_estimates", "grasp_frame"]


@dataclass(frozen=True)
class FrameEstimate:
    """One frame's answer in W: p_W (3,), x_W (3,) grip axis, n_W (3,) face normal toward the
    camera, plane_W (4,), sigma_m its own 1-sigma position error [m], frame index, box (4,),
    n_points used."""

    p_W: np.ndarray
    x_W: np.ndarray
    n_W: np.ndarray
    plane_W: np.ndarray
    sigma_m: float
    frame_index: int
    box_xyxy: np.ndarray
    n_points: int
    sigma_n_rad: float | None = None
    normal_source: str | None = None


@dataclass(frozen=True)
class FusedEstimate:
    """p_W (3,), X_WH (4, 4), n_W (3,), plane_W (4,), sigma_m, the frame chosen as reference,
    its box, total points, the indices of frames that the robust weights rejected, sigma_n_rad
    (the normal's 1-sigma angle [rad], None when no frame had one) and normal_source ("+"-joined
    when the frames' differ)."""

    p_W: np.ndarray
    X_WH: np.ndarray
    n_W: np.ndarray
    plane_W: np.ndarray
    sigma_m: float
    frame_index: int
    box_xyxy: np.ndarray
    n_points: int
    rejected: tuple[int, ...]
    sigma_n_rad: float | None = None
    normal_source: str | None = None


def grasp_frame(p_W: np.ndarray, x_W: np.ndarray, n_W: np.ndarray) -> np.ndarray:
    """X_WH (4, 4): +z = n_W, +x = x_W made orthogonal to it, +y = z x x."""
    z = n_W / np.linalg.norm(n_W)
    x = x_W - (x_W @ z) * z
    norm = np.linalg.norm(x)
    if norm < 1e-9:  # grip axis along the normal: any in-plane x will do
        x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0])
        norm = np.linalg.norm(x)
    x = x / norm
    return make_transform(np.column_stack([x, np.cross(z, x), z]), p_W)


def fuse_estimates(frames: list[FrameEstimate], huber_k: float = 2.0, sigma_floor_m: float = 0.0) -> FusedEstimate:
    """Robustly merge k >= 1 frames.

    Position: start at the coordinate-wise median, then three rounds of a weighted mean with
    weights (1 / sigma_i^2) x Huber(|p_i - p| / (huber_k x scale)), where scale is the larger of
    the frames' median sigma and their robust spread. Directions: sign-aligned weighted means.
    sigma: sqrt(1 / sum w_i  +  between-frame spread^2 / k  +  floor^2) -- the fit noise of the
    combination, plus what the frames disagree by, plus a floor for what no fit can see.
    """
    if not frames:
        raise ValueError("frames: need at least one frame estimate to fuse")
    P = np.stack([f.p_W for f in frames])
    sig = np.array([max(f.sigma_m, 1e-6) for f in frames])
    k = len(frames)
    p = np.median(P, axis=0)
    w = 1.0 / sig**2
    for _ in range(3):
        dist = np.linalg.norm(P - p, axis=1)
        spread = 1.4826 * np.median(dist) if k >= 3 else 0.0
        scale = huber_k * max(float(np.median(sig)), spread)
        huber = np.where(dist <= scale, 1.0, scale / np.maximum(dist, 1e-12))
        w = huber / sig**2
        p = (w[:, None] * P).sum(axis=0) / w.sum()
    rejected = tuple(int(f.frame_index) for f, h in zip(frames, w * sig**2) if h < 0.5)
    ref = int(np.argmax(w))
    n_ref = frames[ref].n_W

    def mean_dir(vs: np.ndarray, ref_v: np.ndarray, weights: np.ndarray) -> np.ndarray:
        signs = np.sign(vs @ ref_v)
        signs[signs == 0] = 1.0
        m = (weights[:, None] * vs * signs[:, None]).sum(axis=0)
        return m / np.linalg.norm(m)

    known = [f.sigma_n_rad for f in frames if f.sigma_n_rad is not None and np.isfinite(f.sigma_n_rad)]
    sigma_n = None
    if known:
        fill = float(np.median(known))
        sn = np.array([max(f.sigma_n_rad if f.sigma_n_rad is not None and np.isfinite(f.sigma_n_rad) else fill, 1e-6)
                       for f in frames])
        w_n = (w * sig**2) / sn**2  # the position's Huber factor over the normal's own variance
    else:
        w_n = w
    N = np.stack([f.n_W for f in frames])
    n_W = mean_dir(N, n_ref, w_n)
    x_W = mean_dir(np.stack([f.x_W for f in frames]), frames[ref].x_W, w)
    if known:
        angles = np.arccos(np.clip(np.abs(N @ n_W), -1.0, 1.0))
        spread_n = float(np.sum(w_n * angles**2) / w_n.sum()) if k >= 2 else 0.0
        sigma_n = float(np.sqrt(1.0 / np.sum(1.0 / sn**2) + spread_n / k))
    sources = sorted({f.normal_source for f in frames if f.normal_source})
    fit_var = 1.0 / np.sum(1.0 / sig**2)
    between = float(np.sum(w[:, None] * (P - p) ** 2) / w.sum()) if k >= 2 else 0.0
    sigma = float(np.sqrt(fit_var + between / k + sigma_floor_m**2))
    return FusedEstimate(p_W=p, X_WH=grasp_frame(p, x_W, n_W), n_W=n_W, plane_W=frames[ref].plane_W,
                         sigma_m=sigma, frame_index=frames[ref].frame_index, box_xyxy=frames[ref].box_xyxy,
                         n_points=int(sum(f.n_points for f in frames)), rejected=rejected, sigma_n_rad=sigma_n,
                         normal_source="+".join(sources) if sources else None)
