"""The handle's z axis from the leaf: a robust plane over the widest reliable region of the door
leaf around the handle, with its own 1-σ angle.

Real depth is worst right at the handle: the rosette or escutcheon, the handle's own occlusion
shadow and the flying pixels at its edges, a lock cylinder, multipath in the corner the handle
makes with the leaf. A plane fitted there tilts by degrees; the leaf a few decimetres around it
does not. So the normal comes from

- with a map: the mapped leaf (``leaf_region_mask``: near the a-priori face, ``leaf_margin_m``
  inside its edges: not the frame, the casing or the wall);
- without one: region growing. The dominant plane (MSAC) of a window ``leaf_window_m`` across
  around the handle (the ring around the box alone may lie on a plate or a panel), refitted; then
  the 4-connected region of the grid lying on it (within 3σ(z) clipped to
  [``leaf_band_min_m``, ``leaf_band_max_m``], and not across a step of 1.5 x that between grid
  neighbours: it stops at the leaf's edges, where the depth leaves the plane or jumps, even to a
  wall 2 cm behind it), the one with most of the window (else of the pixels around the handle)
  whose plane the handle can be on; grown three times with the plane refitted in between;

minus a keep-out around the handle (the box grown by ``leaf_keepout_scale`` of its sides'
geometric mean and, with a map, a ``leaf_keepout_m`` disc around the mapped grasp point) and
minus the pixels the sensor model marks unreliable: no depth, beyond ``leaf_max_range_m`` (the
D435i's error grows as z²), and next to a depth discontinuity (the second difference of the
disparity over the grid above ``leaf_edge_disparity_px``: flying pixels, shadow borders, the
leaf's edge; on a plane the disparity is linear in the pixel, so its second difference is noise).

"The handle can be on it" (``_under``; for the MSAC hypotheses too): some of the depth in the
keep-out box lies on the plane and not much of it behind (a casing or a wall beside a latch-side
handle can fill most of the window, but the leaf around the handle lies behind it).

The fit: MSAC (3-point hypotheses scored by truncated squared standardised residuals) on at most
``leaf_max_points`` of these points, then iteratively reweighted total least squares with Huber
weights on the residuals standardised by the noise model σ(z) = σ₀ (z / z_handle)² (clipped to
0.5–2 x; cut off at ``leaf_cutoff`` σ₀: panels, plates, a neighbouring leaf) times the inverse
noise variance. σ₀ starts from the grid's pixel-to-pixel noise (``white_noise_scale``) and is
re-estimated on the inliers. The offset stays local (the leaf's pixels on the ring around the
box): a leaf that is not quite flat does not move the plane under the handle.

``sigma_n_rad``, the 1-σ angle of the normal, is the larger of the fit's covariance
(σ₀² Σ 1/λₖ over the two in-plane directions, λₖ the weighted second moments of the inliers
along them, σ₀ the weighted residual RMS: the residuals and the spatial spread) and a
leave-one-block-out jackknife over a 4 × 4 grid of image blocks (depth noise is correlated over
the stereo window and ripples over tens of pixels, which the i.i.d. covariance does not see).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane

from ..config import DetectConfig
from ..context import oriented_to_camera, strided_points
from .door_plane import ring_box
from .ransac import JACKKNIFE_BLOCKS, PlaneFit, normal_sigma, plane_hypotheses

__all__ = ["reliable_depth", "white_noise_scale", "robust_plane_fit", "msac_plane", "leaf_plane", "keepout_box"]

_NOMINAL_BASELINE_M = 0.05  # the D435i's; the disparity test only needs its order of magnitude


def keepout_box(box: np.ndarray, scale: float) -> np.ndarray:
    """The box (4,) xyxy grown by ``scale`` x the geometric mean of its sides (at least 30 px) on
    every side (its longest side would swallow the frame around a push bar)."""
    grow = scale * max(float(np.sqrt(max(box[2] - box[0], 1.0) * max(box[3] - box[1], 1.0))), 30.0)
    return np.array([box[0] - grow, box[1] - grow, box[2] + grow, box[3] + grow])


def reliable_depth(z: np.ndarray, fx: float, max_range_m: float, edge_disparity_px: float) -> np.ndarray:
    """(h, w) bool over a strided depth grid z [m] (0 = no depth): depth present, within
    ``max_range_m``, and no disparity second difference above ``edge_disparity_px`` [px, in the
    full-resolution image's pixels] at the pixel or a grid neighbour (a depth discontinuity)."""
    valid = (z > 0) & (z <= max_range_m)
    d = np.where(valid, fx * _NOMINAL_BASELINE_M / np.where(valid, z, 1.0), np.nan)
    # second differences over the grid; per full-resolution pixel^2 they scale as stride^2, but a
    # step's does not: compare the raw second difference (a step of Δd gives ~Δd whatever the stride)
    bad = ~valid
    for axis in (0, 1):
        dd = np.abs(np.diff(d, n=2, axis=axis))
        hit = ~(dd <= edge_disparity_px)  # NaN (a neighbour without depth) counts as an edge
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 1)
        bad |= np.pad(hit, pad, constant_values=False)
    grown = bad.copy()  # and their 4-neighbours: the other side of the step, the mixed pixels
    grown[1:] |= bad[:-1]
    grown[:-1] |= bad[1:]
    grown[:, 1:] |= bad[:, :-1]
    grown[:, :-1] |= bad[:, 1:]
    return ~grown


def white_noise_scale(z: np.ndarray, reliable: np.ndarray, rel_noise: np.ndarray) -> float | None:
    """The depth's pixel-to-pixel noise [m] where ``rel_noise`` is 1, from the second differences
    of a strided depth grid z (h, w) [m] along rows and columns over ``reliable`` pixels (robust:
    1.4826 x median / sqrt(6)). A plane's own second difference is negligible at a grid step, and
    tilts, ripple and steps do not move the median: unlike a plane fit's residuals it is the
    noise that tells a step (the leaf's edge to a frame or a wall just behind it) from the leaf.
    None with fewer than 50 triples."""
    t = [((z[:, :-2] - 2 * z[:, 1:-1] + z[:, 2:]) / rel_noise[:, 1:-1])[reliable[:, :-2] & reliable[:, 1:-1] & reliable[:, 2:]],
         ((z[:-2] - 2 * z[1:-1] + z[2:]) / rel_noise[1:-1])[reliable[:-2] & reliable[1:-1] & reliable[2:]]]
    t = np.concatenate(t)
    if len(t) < 50:
        return None
    return 1.4826 * float(np.median(np.abs(t))) / math.sqrt(6.0)


def _weights(t: np.ndarray, s0: float, huber_k: float, cutoff: float) -> np.ndarray:
    """Huber weights of standardised residuals t at scale s0, zero beyond ``cutoff`` s0."""
    a = np.abs(t) / s0
    return np.where(a <= huber_k, 1.0, np.where(a <= cutoff, huber_k / np.maximum(a, 1e-12), 0.0))


def _trimmed_scale(t: np.ndarray, s_prev: float, cutoff: float) -> float:
    """1.4826 x the median |t| of the residuals within ``cutoff`` x s_prev: the inliers' scale
    (a median over all of them grows with the share of a second surface, a step off the leaf)."""
    inside = np.abs(t)[np.abs(t) <= cutoff * s_prev]
    if len(inside) < 10:
        return s_prev
    # the median of |t| truncated at c sigma is a little smaller than the untruncated one
    return max(1.4826 * float(np.median(inside)), 1e-6)


def robust_plane_fit(points: np.ndarray, plane: Plane, noise: np.ndarray, huber_k: float, cutoff: float,
                     iterations: int = 4, blocks: np.ndarray | None = None,
                     scale_m: float | None = None, with_sigma: bool = True) -> tuple[PlaneFit, float] | None:
    """Iteratively reweighted total least squares from ``plane``.

    points (N, 3) [m]; noise (N,) the relative depth noise of each point (σ_i = σ₀ noise_i),
    weights 1 / noise² times Huber(|r_i / noise_i| / (huber_k σ₀)), zero beyond ``cutoff`` σ₀;
    σ₀ the scale of the standardised residuals within the cut-off (from ``scale_m`` [m], the
    expected one, when given; else their median). Returns (the fit, with ``inliers`` over points
    and its ``sigma_n_rad`` (None unless ``with_sigma``); the weighted inlier residual RMS [m]) or None with fewer than 10
    inliers.
    """
    w0 = 1.0 / noise**2
    n, off = plane.normal, plane.offset
    t = (points @ n + off) / noise
    s0 = scale_m if scale_m is not None else max(1.4826 * float(np.median(np.abs(t))), 1e-6)
    for _ in range(iterations):
        s0 = _trimmed_scale(t, s0, cutoff)
        h = _weights(t, s0, huber_k, cutoff)
        keep = h > 0
        if keep.sum() < 10:
            return None
        w = (w0 * h)[keep]
        q = points[keep]
        c = w @ q / w.sum()
        d = q - c
        vecs = np.linalg.eigh((d * w[:, None]).T @ d)[1]
        n = vecs[:, 0] if vecs[:, 0] @ n >= 0 else -vecs[:, 0]
        off = float(-n @ c)
        t = (points @ n + off) / noise
    s0 = _trimmed_scale(t, s0, cutoff)
    h = _weights(t, s0, huber_k, cutoff)
    keep = h > 0
    if keep.sum() < 10:
        return None
    r = points[keep] @ n + off
    w = w0[keep] * h[keep]
    sigma = normal_sigma(points[keep], w, n, r, None if blocks is None else blocks[keep]) if with_sigma else None
    rms = float(np.sqrt(np.average(r**2, weights=w)))
    fit = PlaneFit(plane=Plane(n, off), inliers=keep, rms_m=rms, n_inliers=int(keep.sum()), sigma_n_rad=sigma,
                   normal_source="leaf")
    return fit, rms


def msac_plane(points: np.ndarray, noise: np.ndarray, scale_m: float, n_hypotheses: int, seed: int,
               max_score_points: int = 800, cutoff: float = 3.0, anchor: np.ndarray | None = None,
               anchor_tol_m: float = 0.015) -> Plane | None:
    """MSAC: of ``n_hypotheses`` 3-point planes, the one with the least truncated squared
    standardised residual Σ min((r_i / (scale_m noise_i))², cutoff²) over a random subset: unlike an
    inlier count it prefers the precise plane (the leaf) to one that slices through the leaf and
    a surface a step behind it. With ``anchor`` (M, 3) [m], the depth points around the handle
    (C: the camera at the origin), only planes that can be the leaf the handle is on compete
    (``_under``: a wall or casing beside it, however large in view, has the leaf behind it)."""
    rng = np.random.default_rng(seed)
    normals, offsets = plane_hypotheses(points, n_hypotheses, rng)
    if anchor is not None and len(anchor):
        h = (anchor @ normals.T + offsets) * np.where(offsets >= 0, 1.0, -1.0)  # toward the camera
        normals[~_under(h, anchor_tol_m)] = 0.0
    pick = rng.integers(0, len(points), size=min(max_score_points, len(points)))
    sample, inv = points[pick], 1.0 / (scale_m * noise[pick])
    t = (sample @ normals.T + offsets) * inv[:, None]
    cost = np.minimum(t * t, cutoff * cutoff).sum(axis=0)
    cost[np.all(normals == 0, axis=1)] = np.inf
    best = int(np.argmin(cost))
    return None if not np.isfinite(cost[best]) else Plane(normals[best], float(offsets[best]))


def _under(h: np.ndarray, tol_m: float) -> np.ndarray:
    """(K,) bool from heights h (M, K) [m] toward the camera of M points around the handle over K
    planes: whether a plane can be the leaf the handle is on. The handle, its rosette or a plate
    stand in front of the leaf, and some of the depth around it is on the leaf (at least 5 % within
    ``tol_m``); less lies behind it (at most 40 % more than ``tol_m``: a flush handle's recess, the
    frame or wall past a latch-side leaf's edge; not the leaf seen beside a casing or a wall the
    plane would be on)."""
    return ((np.abs(h) <= tol_m).mean(axis=0) >= 0.05) & ((h < -tol_m).mean(axis=0) <= 0.4)


def _holds(plane: Plane, points: np.ndarray, tol_m: float) -> bool:
    """``_under`` for one plane (True with no points around the handle)."""
    if not len(points):
        return True
    h = (points @ plane.normal + plane.offset) * (1.0 if plane.offset >= 0 else -1.0)
    return bool(_under(h[:, None], tol_m)[0])


def _block_labels(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) int: a 4 x 4 grid over the points' pixel extent."""
    B = JACKKNIFE_BLOCKS
    bu = np.clip(((u - u.min()) * B / max(np.ptp(u), 1)).astype(int), 0, B - 1)
    bv = np.clip(((v - v.min()) * B / max(np.ptp(v), 1)).astype(int), 0, B - 1)
    return bv * B + bu


def leaf_plane(fit: PlaneFit, depth: np.ndarray, scale: float, intr: CameraIntrinsics, box: np.ndarray,
               config: DetectConfig, rng: np.random.Generator, on_leaf=None, keep_out=None) -> PlaneFit:
    """The door plane with its normal from the leaf (see the module's docstring).

    ``fit``: the local plane (C, camera on its positive side); ``box`` (4,) xyxy px (the handle's,
    widened); ``on_leaf(points_C) -> (N,) bool``: with a map, the mapped leaf shrunk by its margin;
    ``keep_out(points_C) -> (N,) bool``: with a map, the disc around the mapped handle; ``rng``
    draws the subsamples. Returns ``fit`` with the leaf's plane (offset from the leaf's pixels on
    the ring around the box), ``normal_source`` "leaf" and the leaf fit's ``sigma_n_rad`` (its
    rms_m and inliers stay the local fit's), or ``fit`` itself (``normal_source`` "local") when
    the leaf region is no wider than the local fit, the robust fit fails, its normal turns more
    than ``leaf_max_turn_rad`` from the local one, or it is no plane the handle can be on.
    """
    import cv2

    s = max(1, int(config.leaf_stride_px))
    points, z = strided_points(depth, scale, intr, s)
    gh, gw = z.shape
    reliable = reliable_depth(z, intr.fx, config.leaf_max_range_m, config.leaf_edge_disparity_px)
    flat = points.reshape(-1, 3)
    if on_leaf is not None:  # (the masks are read only where the depth is reliable: half the cost)
        at = np.flatnonzero(reliable)
        reliable.reshape(-1)[at] = on_leaf(flat[at])
    vv, uu = np.mgrid[0:gh, 0:gw] * s
    ko = keepout_box(box, config.leaf_keepout_scale)
    outside = ~((uu >= ko[0]) & (uu <= ko[2]) & (vv >= ko[1]) & (vv <= ko[3]))
    if keep_out is not None:
        at = np.flatnonzero(reliable & outside)
        outside.reshape(-1)[at] = ~keep_out(flat[at])
    ring = ring_box(box, config.ring_scale) / s  # where the offset is measured
    rx0, ry0 = max(0, int(ring[0])), max(0, int(ring[1]))
    rx1, ry1 = min(gw, int(np.ceil(ring[2])) + 1), min(gh, int(np.ceil(ring[3])) + 1)

    cu, cv_ = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    r_c = np.array([(cu - intr.cx) / intr.fx, (cv_ - intr.cy) / intr.fy, 1.0])
    denom = float(r_c @ fit.plane.normal)
    z_box = -fit.plane.offset / denom if abs(denom) > 1e-6 and -fit.plane.offset / denom > 0 else float(
        np.median(z[z > 0])) if np.any(z > 0) else 1.0
    z_box = max(z_box, 0.1)
    # the depth in the keep-out box: the leaf shows around and behind the handle (the anchor of
    # the leaf's plane and of its offset)
    bx0, by0 = max(0, int(ko[0] // s)), max(0, int(ko[1] // s))
    bx1, by1 = min(gw, int(np.ceil(ko[2] / s)) + 1), min(gh, int(np.ceil(ko[3] / s)) + 1)
    in_box = points[by0:by1, bx0:bx1][reliable[by0:by1, bx0:bx1]]  # (with a map: on the mapped leaf)
    if len(in_box) > 300:
        in_box = in_box[rng.choice(len(in_box), 300, replace=False)]
    rel_noise = (np.where(z > 0, z, z_box) / z_box) ** 2  # σ(z) / σ(z_box)
    # weights capped at 4 x the handle's (the near part of an oblique leaf must not take them
    # all), the residuals' standardisation at 2 x (a wall or frame a step behind the leaf's far
    # part is not made an inlier by the noise expected there)
    noise = np.clip(rel_noise, 0.5, 2.0)
    # the depth noise at the handle: from the grid's second differences (the local fit's RMS
    # holds a rosette or a plate)
    white = white_noise_scale(z, reliable, rel_noise)
    scale_m = max(white if white is not None else fit.rms_m, 3e-4)

    def band_of(scale: float) -> np.ndarray:
        return np.clip(3.0 * scale * noise, config.leaf_band_min_m, config.leaf_band_max_m)

    band = band_of(scale_m)

    def sample(mask: np.ndarray) -> np.ndarray:
        idx = np.flatnonzero(mask.reshape(-1))
        if len(idx) > config.leaf_max_points:
            idx = np.sort(rng.choice(idx, config.leaf_max_points, replace=False))
        return idx

    def fit_on(idx: np.ndarray, start: Plane, final: bool = True) -> PlaneFit | None:
        """The robust fit on these grid points; its sigma (and 4 iterations) only for a ``final`` one."""
        blocks = _block_labels(uu.reshape(-1)[idx], vv.reshape(-1)[idx]) if final else None
        out = robust_plane_fit(flat[idx], start, noise.reshape(-1)[idx], config.leaf_huber_k, config.leaf_cutoff,
                               iterations=4 if final else 2, blocks=blocks, scale_m=scale_m, with_sigma=final)
        return None if out is None else out[0]

    def dominant(idx: np.ndarray) -> Plane:
        """MSAC's plane of these points among those the handle can be on (else the local one)."""
        # twice the hypotheses without a map: the window may hold a casing, a wall, a plate
        n_hyp = config.ransac_hypotheses * (1 if on_leaf is not None else 2)
        found = msac_plane(flat[idx], noise.reshape(-1)[idx], scale_m, n_hyp, config.seed,
                           anchor=in_box, anchor_tol_m=config.leaf_anchor_m)
        if found is None:
            return fit.plane
        if float(found.normal @ fit.plane.normal) < 0:
            found = Plane(-found.normal, -found.offset)
        return found if float(found.normal @ fit.plane.normal) >= math.cos(config.leaf_max_turn_rad) else fit.plane

    leaf: PlaneFit | None = None
    if on_leaf is not None:
        # with a map: the mapped leaf is the region; MSAC picks its dominant plane
        region = reliable & outside
        idx = sample(region)
        if len(idx) < 50:
            return fit
        leaf = fit_on(idx, dominant(idx))
        n_region = int(region.sum())
    else:
        # without: the dominant plane of a window about leaf_window_m across around the handle
        # (the ring alone may lie on a plate or a panel around it), then the connected region on
        # it, grown three times with the plane refitted
        half = 0.5 * config.leaf_window_m * intr.fx / z_box / s
        gx, gy = cu / s, cv_ / s
        wx0, wy0 = max(0, int(gx - half)), max(0, int(gy - half))
        wx1, wy1 = min(gw, int(np.ceil(gx + half)) + 1), min(gh, int(np.ceil(gy + half)) + 1)
        window = np.zeros(z.shape, bool)
        window[wy0:wy1, wx0:wx1] = True
        idx = sample(reliable & outside & window)
        if len(idx) < 50:
            return fit
        plane = dominant(idx)
        first = fit_on(idx, plane, final=False)  # MSAC's plane refitted on the window: the region's seed
        if first is None:
            return fit
        plane = first.plane

        n_region = 0
        for round_ in range(3):
            h = points @ plane.normal + plane.offset
            inband = reliable & (np.abs(h) < band)
            # no region across a step between grid neighbours (the leaf's edge to a frame or a
            # wall a little behind it: both may lie within the band, never next to each other)
            for axis in (0, 1):
                step = np.abs(np.diff(h, axis=axis)) > 1.5 * (band[1:] if axis == 0 else band[:, 1:])
                if axis == 0:
                    inband[1:] &= ~step
                    inband[:-1] &= ~step
                else:
                    inband[:, 1:] &= ~step
                    inband[:, :-1] &= ~step
            inband = inband.astype(np.uint8)
            n_labels, labels = cv2.connectedComponents(inband, connectivity=4)
            if n_labels < 2:
                return fit
            # the region with most of the window's pixels (a plate around the handle is smaller
            # than the leaf around it), else the one with most of the pixels around the handle
            # (a casing or a wall beside it may hold most of the window): the first whose plane
            # passes through the depth around the handle
            candidates = []
            for y0_, y1_, x0_, x1_ in ((wy0, wy1, wx0, wx1), (by0, by1, bx0, bx1)):
                inside = labels[y0_:y1_, x0_:x1_]
                counts = np.bincount(inside[inside > 0], minlength=n_labels)
                if counts.max() > 0 and int(np.argmax(counts)) not in candidates:
                    candidates.append(int(np.argmax(counts)))
            chosen = None
            for label in candidates:
                region = (labels == label) & outside
                idx = sample(region)
                if len(idx) < 50:
                    continue
                trial = fit_on(idx, plane, final=round_ == 2)
                if trial is not None and _holds(trial.plane, in_box, config.leaf_anchor_m):
                    chosen = (trial, region)
                    break
            if chosen is None:
                return fit
            leaf, region = chosen
            plane = leaf.plane
            n_region = int(region.sum())
    if leaf is None:
        return fit
    n = leaf.plane.normal
    if n_region * s * s <= fit.n_inliers or float(n @ fit.plane.normal) < math.cos(config.leaf_max_turn_rad):
        return fit
    # the offset from the leaf's pixels on the ring around the box (the keep-out included: the
    # leaf right around the handle is where its points' heights are measured from)
    ok = reliable[ry0:ry1, rx0:rx1].reshape(-1)
    near = points[ry0:ry1, rx0:rx1].reshape(-1, 3)[ok]
    near = near[np.abs(near @ n + leaf.plane.offset) < band[ry0:ry1, rx0:rx1].reshape(-1)[ok]]
    if len(near) < 10:  # the leaf fit does not pass under the handle (a wall, a neighbouring leaf)
        return fit
    offset = -float(np.median(near @ n))
    if not _holds(Plane(n, offset), in_box, config.leaf_anchor_m):
        return fit  # nor around the handle: a casing or a wall beside it
    # the local fit's RMS and inliers stay: the flush stage reads the noise under the handle from it
    return replace(fit, plane=oriented_to_camera(Plane(n, offset)), sigma_n_rad=leaf.sigma_n_rad, normal_source="leaf")
