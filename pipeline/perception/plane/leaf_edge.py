"""The leaf's latch edge, measured in depth: how far the closed leaf's face runs from the handle
toward the latch side before the frame begins.

A map's handle offset on the leaf (X_DH) can be centimetres off, and a door moved onto the seen
handle keeps that error at its hinge and jambs: the jamb the fingers must clear in a knob turn, or
the hand in the first degrees of a push, is then where the map says, not where it is. The leaf's
edge is in view whenever the handle is (a backset of 6–8 cm), and it is a plain depth feature: the
leaf's face ends, and beyond it lie the gap, the jamb and the casing, none of them in the leaf's
plane. So the distance is taken along the leaf, on bare strips of it above and below the handle
(the handle, its rosette and any escutcheon lie between them), as the end of the first run of
leaf that is followed by a run of frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import deproject_depth
from pipeline.io.capture import Capture

__all__ = ["LeafEdgeConfig", "LeafEdge", "latch_edge_distance", "capture_points_W"]


@dataclass(frozen=True)
class LeafEdgeConfig:
    """strip_m: (near, far) vertical distance [m] of the bare leaf strips above and below the
    grasp point; search_m: how far along the leaf from the grasp point to look [m]; start_m: where
    the walk starts [m] (behind the grasp point, toward the hinge); inlier_m: a point within this
    of the fitted face plane is leaf [m]; bin_m: bin width along the leaf [m]; min_points: a bin
    with fewer depth points is a hole (neither leaf nor frame); leaf_fraction: a bin is leaf when
    at least this share of its points is [1]; frame_run_m: the frame must run at least this far
    past the edge [m] (a smaller run of off-plane points is a scratch, a hole or a screw);
    lead_m: at least this much leaf before the edge [m]; gap_m: the door gap between the leaf's
    edge and a proud frame's inner edge [m] (the edge placed by the frame when the frame hides the
    leaf's last part); occlusion_max_m: the widest strip of leaf a proud frame may hide, with
    the mixed depths beside it [m]; hole_proud_max_m: with ``resume_m``, a hole in the leaf may
    have this much standing proud in it, its beads [m] (more is a frame); stride_px: pixel stride
    of the cloud."""

    strip_m: tuple[float, float] = (0.06, 0.16)
    search_m: float = 0.25
    start_m: float = -0.02
    inlier_m: float = 0.006
    bin_m: float = 0.002
    min_points: int = 3
    leaf_fraction: float = 0.5
    frame_run_m: float = 0.010
    lead_m: float = 0.015
    gap_m: float = 0.003
    occlusion_max_m: float = 0.04
    hole_proud_max_m: float = 0.03
    stride_px: int = 2


@dataclass(frozen=True)
class LeafEdge:
    """found: whether an edge was measured (``reason`` says why not); distance_m: from the grasp
    point's foot on the face plane to the leaf's last point toward the latch edge, along the leaf
    [m]; n_points: depth points on the strips."""

    found: bool
    reason: str
    distance_m: float | None = None
    n_points: int = 0


def capture_points_W(capture: Capture, frame_index: int, stride_px: int = 2) -> np.ndarray:
    """Depth points (N, 3) of frame ``frame_index`` in W (the capture's X_WC; C when it has none)."""
    points_C, _ = deproject_depth(capture.depth_m(frame_index), capture.intrinsics, stride_px)
    X_WC = capture.camera_pose(frame_index)
    return points_C @ X_WC[:3, :3].T + X_WC[:3, 3]


def _runs_of(mask: np.ndarray, n: int) -> np.ndarray:
    """(len(mask),) bool: True where a run of at least ``n`` True values starts."""
    if n <= 1:
        return mask.copy()
    windows = np.lib.stride_tricks.sliding_window_view(np.concatenate([mask, np.zeros(n - 1, bool)]), n)
    return windows.all(axis=1)


def latch_edge_distance(points_W: np.ndarray, plane_W: np.ndarray, p_WH: np.ndarray, u_W: np.ndarray,
                        config: LeafEdgeConfig = LeafEdgeConfig(), clear_m: float = 0.0,
                        resume_m: float | None = None) -> LeafEdge:
    """The leaf's extent from the grasp point toward the latch edge.

    points_W (N, 3) [m]: the depth cloud in W; plane_W (4,): the fitted face plane [a, b, c, d],
    n·p + d = 0; p_WH (3,) [m]: the grasp point; u_W (3,): along the leaf toward the latch edge
    (projected onto the plane here; W's +z is up, doors hang plumb); clear_m [m]: the handle's
    own half-width along the leaf where it runs through the strips (a vertical pull bar), the walk
    starting past it; resume_m [m]: when given, an edge followed by a run of leaf at least this
    long was a hole in the leaf (a vision panel, a letter plate) and the walk goes on past it to
    the next edge (the far edge of a leaf is looked for so; None: the first edge is the edge).
    ValueError on malformed input.
    """
    points_W = np.asarray(points_W, dtype=float)
    if points_W.ndim != 2 or points_W.shape[1] != 3:
        raise ValueError(f"points_W: expected shape (N, 3), got {points_W.shape}")
    plane = np.asarray(plane_W, dtype=float).reshape(-1)
    if plane.shape != (4,) or not np.all(np.isfinite(plane)) or np.linalg.norm(plane[:3]) < 1e-9:
        raise ValueError(f"plane_W: expected 4 finite coefficients with a non-zero normal, got {plane.tolist()}")
    n = plane[:3] / np.linalg.norm(plane[:3])
    d = plane[3] / np.linalg.norm(plane[:3])
    u = np.asarray(u_W, dtype=float).reshape(3)
    u = u - (u @ n) * n
    if np.linalg.norm(u) < 1e-6:
        raise ValueError("u_W: lies along the plane normal; no direction along the leaf")
    u /= np.linalg.norm(u)
    p = np.asarray(p_WH, dtype=float).reshape(3)
    foot = p - (p @ n + d) * n

    rel = points_W - foot
    s, h = rel @ u, rel[:, 2]
    near, far = config.strip_m
    start = max(config.start_m, float(clear_m))
    if start >= config.search_m:
        raise ValueError(f"clear_m: {clear_m} m leaves nothing of the {config.search_m} m searched")
    on_strip = (np.abs(h) >= near) & (np.abs(h) <= far) & (s >= start) & (s < config.search_m)
    s = s[on_strip]
    height = points_W[on_strip] @ n + d  # over the face, toward the camera side
    leaf = np.abs(height) < config.inlier_m
    if len(s) == 0:
        return LeafEdge(False, "no depth points on the leaf beside the handle")
    n_bins = int(np.ceil((config.search_m - start) / config.bin_m))
    k = np.clip(((s - start) / config.bin_m).astype(int), 0, n_bins - 1)
    all_count = np.bincount(k, minlength=n_bins)
    leaf_count = np.bincount(k, weights=leaf, minlength=n_bins)
    has_points = all_count >= config.min_points
    is_leaf = has_points & (leaf_count >= config.leaf_fraction * np.maximum(all_count, 1))
    is_frame = has_points & ~is_leaf

    # the edge: the first bin after some leaf that opens a run of bins none of which is leaf and
    # at least half of which hold frame points (a hole alone is not an edge: dropout, a gap)
    run = max(int(round(config.frame_run_m / config.bin_m)), 1)
    not_leaf_runs = _runs_of(~is_leaf, run)
    frame_share = np.convolve(is_frame.astype(float), np.ones(run), "full")[run - 1:] / run
    lead = max(int(round(config.lead_m / config.bin_m)), 1)
    leaf_before = np.concatenate([[0], np.cumsum(is_leaf)])[:-1]
    candidates = np.flatnonzero(not_leaf_runs & (frame_share >= 0.5) & (leaf_before >= lead))
    if len(candidates) == 0:
        return LeafEdge(False, f"the leaf's face runs on past {config.search_m * 1e3:.0f} mm (or no frame seen "
                               "beyond it)", n_points=int(len(s)))
    first = int(candidates[0])
    proud = height > config.inlier_m
    proud_count = np.bincount(k, weights=proud, minlength=n_bins)
    if resume_m is not None:
        # a stretch of leaf: no frame in it and leaf in a quarter of its bins at least (a sparse
        # cloud leaves empty bins between its columns)
        span = max(int(round(resume_m / config.bin_m)), 1)
        leaf_share = np.convolve(is_leaf.astype(float), np.ones(span), "full")[span - 1:] / span
        leaf_again = np.flatnonzero(_runs_of(~is_frame, span) & (leaf_share >= 0.25))
        while True:  # over the holes in the leaf, a few at most
            resumed = leaf_again[leaf_again > first]
            if not len(resumed):
                break
            # a hole in the leaf shows through it (glass) or nothing; what stands proud of the leaf
            # for more than two beads' width between two leaves is a frame (a second door beside it)
            proud_bins = (proud_count >= 0.5 * np.maximum(all_count, 1)) & has_points
            if proud_bins[first:resumed[0]].sum() * config.bin_m > config.hole_proud_max_m:
                break
            later = candidates[candidates > resumed[0]]
            if not len(later):
                return LeafEdge(False, f"the leaf resumes {(resumed[0] * config.bin_m + start) * 1e3:.0f} mm along "
                                       f"past a hole in it and runs on past {config.search_m * 1e3:.0f} mm",
                                n_points=int(len(s)))
            first = int(later[0])
    last_leaf = int(np.flatnonzero(is_leaf[:first])[-1])
    s_leaf = float(np.max(s[(k == last_leaf) & leaf]))
    # a frame standing proud of the leaf (a casing, a stop) hides the leaf's last millimetres from
    # a camera on the handle side; its own inner edge, a door gap further on, places the edge then.
    # Its edge is the first bin past the leaf as dense as the leaf and mostly proud: the sparse
    # mixed depths a real sensor spreads across a depth step (flying pixels) are not the frame
    dense = all_count >= 0.5 * float(np.median(all_count[is_leaf]))
    bins = np.arange(n_bins)
    window = (bins >= first) & (bins < first + int(round(config.occlusion_max_m / config.bin_m)))
    frame_bins = np.flatnonzero(window & dense & (proud_count >= 0.5 * all_count))
    if len(frame_bins):
        in_bin = (k == frame_bins[0]) & proud
        s_leaf = max(s_leaf, float(np.percentile(s[in_bin], 5.0)) - config.gap_m)
    return LeafEdge(True, "", s_leaf, int(len(s)))
