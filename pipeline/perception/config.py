"""``DetectConfig``: the settings of every perception stage, in one frozen dataclass.

The stages read their fields from it (``plane/door_plane.py``, ``refine/refine.py``,
``refine/flush.py``, ...) and ``detect.py`` passes it down; the stage configs (RANSAC, clustering,
frame selection) are built from it here so no stage imports the orchestrator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .boxes.rank import RankConfig
from .boxes.region import RegionConfig
from .cluster.clustering import CLUSTERERS, ClusterConfig
from .frames.frames import FrameSelectConfig
from .plane.ransac import RansacConfig

__all__ = ["DetectConfig", "METHODS"]

METHODS = ("refined", "paper")


@dataclass(frozen=True)
class DetectConfig:
    """Settings of ``detect_handle`` (lengths in metres, pixels in px).

    method: "refined" (shape fit, default) or "paper" (largest-cluster centroid).
    clusterer: "dbscan" | "kmeans" | "optics" | "em".
    box_margin_px: the paper's fixed widening of the detector box [px].
    learned_box_margin_frac: a learned detector's box is also widened by this fraction of its
        width / height on each side [1] (its boxes are loosely fitted: a box that cuts a lever or
        bar short moves the grip-end estimate); the widened box is then treated as loose, like
        the prior box, so a frame edge running across it is discounted.
    prior_uncertainty_m: how far the mapped handle may be off; inflates the prior box [m].
    plane_stride_px: pixel stride of the depth used for the plane fit [px].
    plane_max_points: RANSAC input is subsampled to at most this many points.
    plane_roi_radius_m: with a door, plane points lie within this radius of the prior handle on
        the leaf [m]; plane_band_m: and within this distance of the prior leaf plane [m];
        plane_inset_m: and this far inside the prior leaf's edges [m].
    plane_max_tilt_rad: a fitted plane tilted more than this from the prior face is rejected.
    ring_scale: without a door, the plane ring reaches this many box sizes beyond the box.
    ransac_threshold_m / ransac_hypotheses / ransac_backend: RANSAC settings.
    min_height_m / max_height_m: candidate handle points lie this far off the plane on the camera
        side [m] (closer ones are the door and its rosette).
    max_box_pixels: the box is subsampled with an integer stride to at most this many pixels;
    max_grip_pixels: the fitted grip's own region is then re-read at (up to) full resolution.
    voxel_m / dbscan_eps_m / dbscan_min_samples / n_clusters: clustering (see ClusterConfig).
    min_cluster_points: fewer handle points than this means "no handle points".
    fit_iterations / huber_k: robust shape fit settings (Gauss-Newton steps, Huber threshold in
        robust sigmas); max_fit_points: the shape is fitted to at most this many (random) points,
        the grip's ends are then measured on all of them.
    sigma_floor_m: model error no fit can see (sensor bias, handle shape off the nominal) [m],
        added in quadrature to sigma_p_m.
    flush_min_depth_m / flush_max_depth_m: with nothing standing off the plane in the box (a
        flush handle), pixels this far behind the plane [m], averaged over flush_smooth_px [px],
        are its recess (refine/flush.py).
    leaf_plane: widen the door plane to the leaf region connected to the box (plane/door_plane.py
        ``widen_to_leaf``): its normal (n_W, X_WH's z) from every depth pixel on it at
        leaf_stride_px [px], within max(leaf_band_min_m [m], 3 sigma) of the plane; refused when
        it turns more than leaf_max_turn_rad [rad] from the local plane. With leaf_normal (default)
        the normal instead comes from plane/leaf_normal.py ``leaf_plane``: the mapped leaf
        leaf_margin_m [m] inside its edges (without a map: the region grown on the dominant plane
        of a window leaf_window_m [m] across around the handle, within 3 sigma(z) clipped to
        [leaf_band_min_m, leaf_band_max_m] [m] of it and not across a step 1.5 x that between grid
        neighbours; the dominant plane only among those the handle can be on: >= 5 % of the depth
        in the keep-out box within leaf_anchor_m [m] of it, <= 40 % further behind it), minus a keep-out (the box grown by leaf_keepout_scale [1] of its sides' geometric mean; with
        a map also a leaf_keepout_m [m] disc around the mapped grasp point), minus depth beyond
        leaf_max_range_m [m] or next to a disparity step over leaf_edge_disparity_px [px]; at most
        leaf_max_points points, RANSAC then Huber-weighted (leaf_huber_k, cut at leaf_cutoff robust
        sigmas [1]) total least squares; its 1-sigma angle is the estimate's sigma_n_rad.
    ray_ends: place each grip end by the rays through the fitted cylinder (refine/grip_ends.py: a ray
        stopped on the grip or passed it; holes answer nothing) instead of by counting points,
        reading the depth within ray_ends_pad_m [m] of the grip's pixels (inside the box).
    multiscale: without a map, run the learned detector at more input sizes and on
        native-resolution tiles of the door boxes it found (detectors/multiscale.py; close-up and
        far handles) when no box of the cheap sources ranks ``rank.enough_score``.
    rgbd_proposals: without a map, propose the regions that stand off or lie behind the door
        plane in depth and let the refiner score them (boxes/proposals.py).
    rank: without a map, every source's boxes are ranked together on colour and geometry
        (boxes/rank.py); its score is the estimate's ``box_score`` and ``confidence``.
    learned_region: with a map, run the learned detector only on a window around the projected
        prior box (boxes/region.py: ``region`` sizes it), not on the whole frame.
    frames: frame selection thresholds.
    seed: RANSAC / clusterer seed.
    """

    method: str = "refined"
    clusterer: str = "dbscan"
    box_margin_px: float = 5.0
    learned_box_margin_frac: float = 0.2
    prior_uncertainty_m: float = 0.04
    plane_stride_px: int = 8
    plane_max_points: int = 3000
    plane_roi_radius_m: float = 0.45
    plane_band_m: float = 0.10
    plane_inset_m: float = 0.03
    plane_max_tilt_rad: float = 0.5
    ring_scale: float = 1.0
    ransac_threshold_m: float = 0.01
    ransac_hypotheses: int = 96
    ransac_backend: str = "numpy"
    min_height_m: float = 0.012
    max_height_m: float = 0.15
    max_box_pixels: int = 25000
    max_grip_pixels: int = 60000
    voxel_m: float = 0.004
    dbscan_eps_m: float = 0.010
    dbscan_min_samples: int = 3
    n_clusters: int = 2
    min_cluster_points: int = 30
    fit_iterations: int = 12
    max_fit_points: int = 1000
    huber_k: float = 1.5
    sigma_floor_m: float = 0.00015
    flush_min_depth_m: float = 0.003
    flush_max_depth_m: float = 0.06
    flush_smooth_px: int = 5
    leaf_plane: bool = True
    leaf_stride_px: int = 8
    leaf_band_min_m: float = 0.004
    leaf_max_turn_rad: float = 0.2
    leaf_normal: bool = True
    leaf_margin_m: float = 0.04
    leaf_window_m: float = 0.5
    leaf_band_max_m: float = 0.012
    leaf_anchor_m: float = 0.015
    leaf_keepout_scale: float = 0.25
    leaf_keepout_m: float = 0.10
    leaf_max_range_m: float = 3.0
    leaf_edge_disparity_px: float = 1.0
    leaf_max_points: int = 1500
    leaf_huber_k: float = 1.5
    leaf_cutoff: float = 3.5
    ray_ends: bool = True
    ray_ends_pad_m: float = 0.03
    multiscale: bool = True
    rgbd_proposals: bool = True
    rank: RankConfig = field(default_factory=RankConfig)
    learned_region: bool = True
    region: RegionConfig = field(default_factory=RegionConfig)
    frames: FrameSelectConfig = field(default_factory=FrameSelectConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method: must be one of {METHODS}, got {self.method!r}")
        if self.clusterer not in CLUSTERERS:
            raise ValueError(f"clusterer: must be one of {CLUSTERERS}, got {self.clusterer!r}")
        if self.ransac_backend not in ("numpy", "open3d"):
            raise ValueError(f"ransac_backend: must be 'numpy' or 'open3d', got {self.ransac_backend!r}")
        if self.box_margin_px < 0:
            raise ValueError(f"box_margin_px: must be >= 0 px, got {self.box_margin_px}")
        if not 0.0 <= self.learned_box_margin_frac <= 2.0:
            raise ValueError(f"learned_box_margin_frac: must be in [0, 2], got {self.learned_box_margin_frac}")
        if not 0 <= self.min_height_m < self.max_height_m:
            raise ValueError("min_height_m / max_height_m: need 0 <= min < max [m]")
        if self.plane_stride_px < 1 or self.max_box_pixels < 100:
            raise ValueError("plane_stride_px >= 1 and max_box_pixels >= 100 required")
        if self.leaf_stride_px < 1 or self.leaf_band_min_m <= 0 or not 0.0 < self.leaf_max_turn_rad <= math.pi / 2:
            raise ValueError("leaf_stride_px >= 1 px, leaf_band_min_m > 0 m and leaf_max_turn_rad in (0, pi/2] required")
        if (self.leaf_margin_m < 0 or self.leaf_window_m <= 0 or self.leaf_anchor_m <= 0 or self.leaf_band_max_m < self.leaf_band_min_m or self.leaf_keepout_scale < 0 or self.leaf_keepout_m < 0 or self.leaf_max_range_m <= 0
                or self.leaf_edge_disparity_px <= 0 or self.leaf_max_points < 100 or self.leaf_huber_k <= 0
                or self.leaf_cutoff <= self.leaf_huber_k):
            raise ValueError("leaf_window_m, leaf_anchor_m > 0 m, leaf_band_max_m >= leaf_band_min_m, leaf_margin_m, leaf_keepout_scale, leaf_keepout_m >= 0, leaf_max_range_m > 0 m, "
                             "leaf_edge_disparity_px > 0 px, leaf_max_points >= 100 and 0 < leaf_huber_k < leaf_cutoff "
                             "required")
        if not 0.0 < self.flush_min_depth_m < self.flush_max_depth_m or self.flush_smooth_px < 1:
            raise ValueError("flush_min_depth_m / flush_max_depth_m: need 0 < min < max [m], and flush_smooth_px >= 1 px")

    @property
    def ransac(self) -> RansacConfig:
        return RansacConfig(distance_threshold_m=self.ransac_threshold_m, n_hypotheses=self.ransac_hypotheses,
                            backend=self.ransac_backend, seed=self.seed)

    @property
    def clustering(self) -> ClusterConfig:
        return ClusterConfig(method=self.clusterer, voxel_m=self.voxel_m, dbscan_eps_m=self.dbscan_eps_m,
                             dbscan_min_samples=self.dbscan_min_samples, n_clusters=self.n_clusters, seed=self.seed)
