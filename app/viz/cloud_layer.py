"""Clouds and handle estimates in the 3D view: a capture's cloud (sent once, downsampled, float16 where
precision allows, plane inliers tinted, the handle cluster highlighted), the estimated vs a-priori handle
frames, and the live cloud replaced in place at the frame rate.

``CloudLayer`` is a mixin of :class:`app.viz.scene.DoorkitScene`: it uses the scene's ``server``,
``_lock``, ``config``, ``counters`` and ``_remove``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viz import shapes
from app.viz.door_layer import wxyz_pos

PRIOR_COLOR = (60, 120, 255)
ESTIMATE_COLOR = (255, 60, 60)
PLANE_TINT = np.array([70, 130, 255], dtype=np.float64)
CLUSTER_COLOR = (255, 40, 200)


class CloudLayer:
    """Captures, estimates and the live cloud (a mixin of DoorkitScene; see the module docstring)."""

    def show_capture(self, capture_id: Any, points_W: np.ndarray, colors: np.ndarray | None,
                     plane_W: np.ndarray | None = None, p_WH: np.ndarray | None = None,
                     cluster_mask: np.ndarray | None = None,
                     cluster_points_W: np.ndarray | None = None) -> shapes.DisplayCloud:
        """Send a capture's cloud once: downsampled to ≤ max_display_points, float16 where precision
        allows, plane inliers tinted, the handle cluster drawn on top in a highlight colour.

        ``cluster_points_W`` (K, 3), when given, is the detector's own cluster (deprojected from the
        estimate's ``cluster_uv``) and is drawn as is; otherwise the cluster is approximated by the
        candidate rule around ``p_WH`` (``shapes.cloud_labels``) or taken from ``cluster_mask``."""
        cfg = self.config
        cloud = shapes.downsample_for_display(points_W, colors, cfg.max_display_points,
                                              cfg.float16_tolerance_m, cfg.seed)
        pts_W = cloud.points_local.astype(np.float64) + cloud.origin_W
        colors_out = cloud.colors
        if plane_W is not None or p_WH is not None or cluster_mask is not None:
            inlier, cluster = shapes.cloud_labels(pts_W, plane_W, cfg.plane_tint_tol_m, p_WH, cfg.cluster_radius_m)
            if cluster_mask is not None:
                cluster = np.asarray(cluster_mask, dtype=bool).reshape(-1)[cloud.kept]
            tinted = colors_out.astype(np.float64)
            tinted[inlier] = 0.45 * tinted[inlier] + 0.55 * PLANE_TINT
            colors_out = tinted.astype(np.uint8)
        else:
            cluster = np.zeros(pts_W.shape[0], dtype=bool)
        exact = None if cluster_points_W is None else np.asarray(cluster_points_W, dtype=np.float64).reshape(-1, 3)
        with self._lock:
            self.server.scene.add_point_cloud("/capture/cloud", cloud.points_local, colors_out,
                                              point_size=cfg.point_size_m, precision=cloud.precision,
                                              position=cloud.origin_W, point_shape="square",
                                              point_shading="flat")
            if exact is not None and len(exact):
                local = (exact - cloud.origin_W).astype(cloud.points_local.dtype)
                self.server.scene.add_point_cloud("/capture/cluster", local, CLUSTER_COLOR,
                                                  point_size=cfg.point_size_m * 1.8, precision=cloud.precision,
                                                  position=cloud.origin_W, point_shading="flat")
            elif cluster.any():
                local = cloud.points_local[cluster]
                self.server.scene.add_point_cloud("/capture/cluster", local, CLUSTER_COLOR,
                                                  point_size=cfg.point_size_m * 1.8, precision=cloud.precision,
                                                  position=cloud.origin_W, point_shading="flat")
            else:
                self._remove("/capture/cluster")
            self.counters["cloud_sends"] += 1
            self.last_cloud_precision = cloud.precision
            self._last_capture = {"id": capture_id, "points_W": np.asarray(points_W), "colors": colors}
        return cloud

    def show_estimate(self, estimate: dict, prior_X_WH: np.ndarray | None = None, capture_id: Any = None,
                      retint: bool = True, cluster_points_W: np.ndarray | None = None) -> None:
        """Estimated handle frame (red dot, σ sphere) next to the a-priori one (blue), joined by a line;
        without a prior (a detection made without a door) the estimate alone.

        With ``retint`` and the estimate's capture being the one on display, its cloud is sent again
        with the plane inliers tinted and the handle cluster highlighted (once per detection; the
        live path passes ``retint=False`` so frames never resend the capture cloud)."""
        with self._lock:
            if estimate.get("found") and estimate.get("X_WH") is not None:
                X = np.asarray(estimate["X_WH"], dtype=np.float64)
                wxyz, pos = wxyz_pos(X)
                self.server.scene.add_frame("/estimate/handle", axes_length=0.12, axes_radius=0.006,
                                            wxyz=wxyz, position=pos)
                self.server.scene.add_icosphere("/estimate/handle/dot", radius=0.012, color=ESTIMATE_COLOR)
                sigma = estimate.get("sigma_p_m")
                if sigma:
                    self.server.scene.add_icosphere("/estimate/handle/sigma", radius=float(sigma),
                                                    color=ESTIMATE_COLOR, opacity=0.25)
            else:
                self._remove("/estimate/handle")
            if prior_X_WH is not None:
                Xp = np.asarray(prior_X_WH, dtype=np.float64)
                wxyz, pos = wxyz_pos(Xp)
                self.server.scene.add_frame("/estimate/prior", axes_length=0.12, axes_radius=0.004,
                                            wxyz=wxyz, position=pos)
                self.server.scene.add_icosphere("/estimate/prior/dot", radius=0.010, color=PRIOR_COLOR)
            else:  # a detection without a door (no map) has no prior: drop the last one's
                self._remove("/estimate/prior")
            if prior_X_WH is not None and estimate.get("found") and estimate.get("X_WH") is not None:
                seg = np.array([[Xp[:3, 3], np.asarray(estimate["X_WH"])[:3, 3]]])
                self.server.scene.add_line_segments("/estimate/offset", seg, colors=(0, 0, 0), thickness=0.003)
            else:
                self._remove("/estimate/offset")
            # re-tint the last cloud with the estimate's plane and grasp point
            last = getattr(self, "_last_capture", None)
        same_capture = last is not None and (capture_id is None or str(capture_id) == str(last["id"]))
        if retint and same_capture and estimate.get("found"):
            cluster_mask = estimate.get("_cluster_mask")
            self.show_capture(last["id"], last["points_W"], last["colors"], plane_W=estimate.get("plane_W"),
                              p_WH=estimate.get("p_WH"), cluster_mask=cluster_mask,
                              cluster_points_W=cluster_points_W)

    def update_live_cloud(self, points_W: np.ndarray, colors: np.ndarray | None) -> None:
        """Replace the live cloud's points (the ≥ 10 Hz path): same node, new arrays."""
        cfg = self.config
        cloud = shapes.downsample_for_display(points_W, colors, cfg.max_display_points,
                                              cfg.float16_tolerance_m, cfg.seed)
        with self._lock:
            handle = self.server.scene.get_handle_by_name("/live/cloud")
            if handle is None or getattr(handle, "precision", None) != cloud.precision:
                self.server.scene.add_point_cloud("/live/cloud", cloud.points_local, cloud.colors,
                                                  point_size=cfg.point_size_m, precision=cloud.precision,
                                                  position=cloud.origin_W, point_shading="flat")
            else:
                with self.server.atomic():
                    handle.points = cloud.points_local
                    handle.colors = cloud.colors
                    handle.position = cloud.origin_W
            self.counters["live_updates"] += 1
