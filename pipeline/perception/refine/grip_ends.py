"""The grip's ends from the rays through its fitted cylinder (docs/perception.md, "The refined
method", step 2).

Counting the depth points near an end (``handle.grip_extent``) assumes that missing pixels are
scattered at random. On chrome and polished handles a stereo camera loses depth in blobs several
pixels wide, and a blob at one end moves that count by millimetres. Here each pixel whose ray
passes close to the fitted grip axis answers a yes/no question instead: did the ray stop on the
cylinder's skin where it enters it ("stopped": a side hit, or an end cap seen near its rim), or
did it pass through the cylinder and stop behind it ("passed": leaf, post, neck)? A stopped ray's
entry (and hit) lies on the grip, a passed ray crossed the cylinder only beyond an end, so each end
is the threshold along the axis that best separates the two; it is placed just outside the last
stopped ray (see ``ray_grip_ends``). Pixels without depth answer nothing, so holes (chrome blobs,
the occlusion shadow beside the handle, dropout) do not move an end unless they take its last
pixels; hits deep inside the cylinder (an end cap far from its rim, a post or neck at the very
end) answer nothing; a pixel at a depth discontinuity (stereo "flying pixels" that mix both
surfaces) may count as a side hit when its depth is within the tolerance of the skin, never as
passed. Nothing here depends on how the depth was made: only the fitted cylinder, the depth
image, its noise level and the intrinsics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics

__all__ = ["RayEndsConfig", "RayEnd", "ray_labels", "step_threshold", "ray_grip_ends"]


@dataclass(frozen=True)
class RayEndsConfig:
    """Settings of :func:`ray_grip_ends`.

    core_frac: only rays passing within core_frac x radius of the axis are used [1] (grazing rays
        see the silhouette's sides, where depth is least reliable).
    tol_min_m: a ray "stopped" when its depth is within tol = max(tol_min_m, tol_sigmas x the
        points' noise) of the cylinder's entry [m] (but see tol_max_radius_frac); "passed" when
        more than tol beyond its exit.
    tol_sigmas: see tol_min_m [1].
    tol_max_radius_frac: tol is at most this fraction of the radius [1]: a post or neck under the
        very end is hit less than a radius deeper than the skin; noisier side hits are then missed
        at random rather than such hits taken for the grip. A compromise: at 0.4 the post under a
        ray-cast test bar's end (tests/.../test_detect.py, fused frames) was taken for the grip
        in one view; at 0.3 two noisy chrome lever tips at 1 m (simulator, seed 0) lost their
        last side hits (+1 mm each).
    edge_jump_m: a pixel with an 8-neighbour more than max(edge_jump_m, 2 x tol) nearer or farther
        is at a depth discontinuity: it may be a side hit, never "passed" [m].
    window_m: only rays whose axis coordinate lies within this of the rough end are used [m].
    min_rays: fewer "stopped" or fewer "passed" rays than this near an end: no estimate [1].
    inside_px: at an end whose cap faces away, the last ray that stopped (a side hit) lies this
        many pixel footprints along the axis inside the end [px]: a pixel centre is uniform within
        its footprint (0.5), the few rows of rays across the grip dither it toward the end.
    sigma_px: 1-sigma of an end [pixel footprints along the axis (or the depth noise along it)].
    """

    core_frac: float = 0.7
    tol_min_m: float = 0.004
    tol_sigmas: float = 3.0
    tol_max_radius_frac: float = 0.35
    edge_jump_m: float = 0.012
    window_m: float = 0.025
    min_rays: int = 6
    inside_px: float = 0.25
    sigma_px: float = 0.35

    def __post_init__(self) -> None:
        if not 0.0 < self.core_frac <= 1.0:
            raise ValueError(f"core_frac: must be in (0, 1], got {self.core_frac}")
        if (self.tol_min_m <= 0 or self.tol_sigmas <= 0 or self.tol_max_radius_frac <= 0 or self.edge_jump_m <= 0
                or self.window_m <= 0):
            raise ValueError("tol_min_m [m], tol_sigmas, tol_max_radius_frac, edge_jump_m [m] and window_m [m] must be > 0")
        if not 0.0 <= self.inside_px <= 1.0 or self.sigma_px <= 0:
            raise ValueError(f"inside_px must be in [0, 1] px and sigma_px > 0 px, got {self.inside_px}, {self.sigma_px}")
        if self.min_rays < 1:
            raise ValueError(f"min_rays: must be >= 1, got {self.min_rays}")


@dataclass(frozen=True)
class RayEnd:
    """One end: ``t`` its axis coordinate [m], ``sigma_m`` its 1-sigma [m], ``n_stopped`` /
    ``n_passed`` the rays that decided it, ``misfit`` how many of them disagree with it,
    ``n_beyond`` the rays seen passing beyond it (the grip is seen to stop there: the end is not
    an artefact of the window's border)."""

    t: float
    sigma_m: float
    n_stopped: int
    n_passed: int
    misfit: int
    n_beyond: int


# the 8-neighbourhood without the pixel itself
_NEIGHBOURS_3X3 = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.uint8)


def depth_discontinuity(z_m: np.ndarray, jump_m: float) -> np.ndarray:
    """(h, w) bool: a valid pixel with a valid 8-neighbour more than ``jump_m`` nearer or farther.

    The neighbours' max and min are OpenCV's dilation and erosion by the 8-neighbourhood (exact,
    in the depth's own dtype; outside the image counts as no depth)."""
    import cv2

    if z_m.ndim != 2:
        raise ValueError(f"z_m: expected a 2-D depth image, got shape {z_m.shape}")
    valid = z_m > 0
    hi = np.where(valid, z_m, -np.inf)
    lo = np.where(valid, z_m, np.inf)
    nb_max = cv2.dilate(hi, _NEIGHBOURS_3X3, borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
    nb_min = cv2.erode(lo, _NEIGHBOURS_3X3, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    return valid & ((nb_max - z_m > jump_m) | (z_m - nb_min > jump_m))


def ray_labels(z_m: np.ndarray, u0: int, v0: int, intr: CameraIntrinsics, point_C: np.ndarray, axis_C: np.ndarray,
               radius_m: float, noise_m: float, config: RayEndsConfig = RayEndsConfig(), stride: int = 1
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays of the depth window z_m (h, w) [m, 0 = none] at image offset (u0, v0) (its pixels
    ``stride`` image pixels apart) that pass within core_frac x radius of the axis (point_C, unit
    axis_C) and answer.

    Returns s_high, s_low (M,) axis coordinates [m] and stopped (M,) bool. stopped: the ray stopped
    on the cylinder's skin where it enters (a side hit, or an end cap seen near its rim); else it
    passed through the cylinder and stopped behind it. A stopped ray's s_high / s_low are the
    lower / higher of its entry's and its hit's axis coordinates (the hit lies on the grip, so
    E_lo <= s_low and s_high <= E_hi; at a cap the hit's coordinate is the end itself); a passed
    ray's are the lowest / highest coordinate it crossed inside the cylinder (all of it outside
    the grip: s_high > E_hi beyond the high end, s_low < E_lo beyond the low one).
    """
    if radius_m <= 0 or not np.isfinite(radius_m):
        raise ValueError(f"radius_m: must be a positive finite radius [m], got {radius_m}")
    if z_m.ndim != 2:
        raise ValueError(f"z_m: expected a 2-D depth image, got shape {z_m.shape}")
    if stride < 1:
        raise ValueError(f"stride: must be >= 1 px, got {stride}")
    a = np.asarray(axis_C, dtype=float)
    a = a / np.linalg.norm(a)
    c = np.asarray(point_C, dtype=float)
    tol = min(max(config.tol_min_m, config.tol_sigmas * noise_m), config.tol_max_radius_frac * radius_m)
    edge = depth_discontinuity(z_m, max(config.edge_jump_m, 2.0 * tol))
    rr, cc = np.nonzero(z_m > 0)
    z = z_m[rr, cc].astype(float)
    at_edge = edge[rr, cc]
    d = np.stack([(u0 + stride * cc - intr.cx) / intr.fx, (v0 + stride * rr - intr.cy) / intr.fy, np.ones(len(z))],
                 axis=1)
    # ray x(lam) = lam d (lam is the depth z); distance to the axis squared = A lam^2 - 2 B lam + C
    da = d @ a
    d_perp = d - np.outer(da, a)
    c_perp = c - (c @ a) * a
    A = np.einsum("ij,ij->i", d_perp, d_perp)
    B = d_perp @ c_perp
    C = float(c_perp @ c_perp)
    ok = A > 1e-12
    A_safe = np.where(ok, A, 1.0)
    closest2 = C - B * B / A_safe  # squared distance of the ray's closest approach
    core = ok & (closest2 < (config.core_frac * radius_m) ** 2)
    disc = np.sqrt(np.maximum(B * B - A * (C - radius_m**2), 0.0))
    lam_in, lam_out = (B - disc) / A_safe, (B + disc) / A_safe
    ca = float(c @ a)
    t_in = lam_in * da - ca
    t_hit = np.clip(z, lam_in, lam_out) * da - ca
    # a side hit: the depth is the entry's. A hit deeper inside the cylinder (an end cap away from
    # its rim, a post or neck under the very end, or a side hit with a large depth error: stereo
    # noise is correlated over patches) answers nothing. A pixel at a discontinuity may mix both
    # surfaces: it may count as a side hit (a mixed depth rarely lands within tol of the skin),
    # never as "passed".
    stopped = np.abs(z - lam_in) <= tol
    passed = (z > lam_out + tol) & ~at_edge
    keep = core & (lam_in > 0) & (stopped | passed)
    # a stopped ray's hit (or entry) lies on the grip; a passed one crossed the cylinder outside it
    t_out = lam_out * da - ca
    s_high = np.where(stopped, np.minimum(t_in, t_hit), np.minimum(t_in, t_out))
    s_low = np.where(stopped, np.maximum(t_in, t_hit), np.maximum(t_in, t_out))
    return s_high[keep], s_low[keep], stopped[keep]


def step_threshold(s: np.ndarray, on: np.ndarray) -> tuple[int, float | None, float | None]:
    """The threshold that best separates on (expected where s < E) from off (s > E): fewest
    disagreements. Returns (disagreements, the last on sample below the best thresholds, the
    first off sample above them); None where there is no such sample [units of s]."""
    if len(s) == 0 or len(s) != len(on):
        raise ValueError(f"s, on: need the same non-zero length, got {len(s)} and {len(on)}")
    order = np.argsort(s, kind="stable")
    s, on = s[order], np.asarray(on, dtype=bool)[order]
    off_below = np.r_[0, np.cumsum(~on)]          # threshold after k samples: off ones below it
    on_above = np.r_[np.cumsum(on[::-1])[::-1], 0]  # and on ones above it
    cost = off_below + on_above
    best = int(cost.min())
    ks = np.flatnonzero(cost == best)
    below = np.flatnonzero(on[:ks[0]])
    above = np.flatnonzero(~on[ks[-1]:])
    return (best, float(s[below[-1]]) if len(below) else None,
            float(s[ks[-1] + above[0]]) if len(above) else None)


def ray_grip_ends(z_m: np.ndarray, u0: int, v0: int, intr: CameraIntrinsics, point_C: np.ndarray,
                  axis_C: np.ndarray, radius_m: float, noise_m: float, t_low_rough: float, t_high_rough: float,
                  config: RayEndsConfig = RayEndsConfig(), reach_m: float | None = None,
                  stride: int = 1) -> tuple[RayEnd | None, RayEnd | None]:
    """Both ends (low, high) of a grip along its fitted axis (coordinate t = (p - point_C) . axis_C
    [m]) from the depth window z_m (h, w) [m] at image offset (u0, v0), its pixels ``stride`` apart;
    ``t_*_rough`` are rough ends (e.g. from point counts): each end is sought from window_m inside
    to ``reach_m`` [m] (default window_m) outside its rough end. An end without enough deciding
    rays on both sides is None."""
    if not t_low_rough < t_high_rough:
        raise ValueError(f"t_low_rough < t_high_rough required, got {t_low_rough}, {t_high_rough}")
    s_high, s_low, stopped = ray_labels(z_m, u0, v0, intr, point_C, axis_C, radius_m, noise_m, config, stride)
    mid = 0.5 * (t_low_rough + t_high_rough)
    window = min(config.window_m, 0.5 * (t_high_rough - t_low_rough))
    reach = window if reach_m is None else max(float(reach_m), window)
    a = np.asarray(axis_C, float) / np.linalg.norm(axis_C)
    ends: list[RayEnd | None] = []
    # the low end mirrored (s = -s_low), then the high end; only rays on that end's half of the grip
    for s, rough, half, sign in ((-s_low, -t_low_rough, -mid, -1.0), (s_high, t_high_rough, mid, 1.0)):
        near = (s > half) & (s > rough - window) & (s < rough + reach)
        on = stopped[near]
        if int(on.sum()) < config.min_rays or int((~on).sum()) < config.min_rays:
            ends.append(None)
            continue
        misfit, last_on, first_off = step_threshold(s[near], on)
        if last_on is None:
            ends.append(None)
            continue
        p_end = np.asarray(point_C, float) + a * (sign * last_on)
        cos_out = float(-(p_end @ (sign * a))) / np.linalg.norm(p_end)  # > 0: the end cap faces the camera
        if cos_out > 0:
            # the last stopped ray hit the cap, at the end itself plus its depth noise along the
            # axis (sigma_t); it is the largest of the k hits near the end: E[max] ~ sqrt(2 ln k) sigma_t
            sigma_t = noise_m * cos_out
            k = int(np.count_nonzero(on & (s[near] > last_on - 3.0 * sigma_t)))
            E = last_on - math.sqrt(2.0 * math.log(max(k, 1))) * sigma_t
            delta = max(sigma_t, stride * float(p_end[2]) / intr.fx)
        else:
            # a side hit's entry is exact; its pixel centre lies inside the end by a fraction of the
            # pixel footprint along the axis, delta = (z / f) / sin(angle between view ray and axis)
            delta = stride * float(p_end[2]) / intr.fx / max(math.sqrt(max(1.0 - cos_out**2, 0.0)), 0.2)
            E = last_on + config.inside_px * delta
        if first_off is not None:
            E = min(E, first_off)
        sigma = float(config.sigma_px * delta * np.sqrt(1.0 + misfit))
        n_beyond = int(np.count_nonzero(~on & (s[near] > E)))
        ends.append(RayEnd(t=E, sigma_m=sigma, n_stopped=int(on.sum()), n_passed=int((~on).sum()), misfit=misfit,
                           n_beyond=n_beyond))
    low, high = ends
    if low is not None:
        low = replace(low, t=-low.t)
    return low, high
