"""Frames fused in W (fuse/fuse.py): the normals weighed by their own sigma_n_rad."""

import numpy as np
import pytest

from pipeline.perception.fuse.fuse import FrameEstimate, fuse_estimates


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _frame(n_W, sigma_n, i, source="leaf"):
    return FrameEstimate(p_W=np.zeros(3), x_W=np.array([1.0, 0, 0]), n_W=np.asarray(n_W, float) / np.linalg.norm(n_W),
                         plane_W=np.array([0, 1.0, 0, 0]), sigma_m=0.001, frame_index=i, box_xyxy=np.zeros(4),
                         n_points=100, sigma_n_rad=sigma_n, normal_source=source)


def test_fusion_weighs_normals_by_their_sigma():
    good = _frame([0.0, 1.0, 0.0], np.radians(0.2), 0)
    bad = _frame([np.sin(np.radians(6.0)), np.cos(np.radians(6.0)), 0.0], np.radians(3.0), 1, "local")
    fused = fuse_estimates([good, bad])
    assert _angle_deg(fused.n_W, [0, 1, 0]) < 0.1  # 6° x (0.2/3)^2 / (1 + (0.2/3)^2) ~ 0.03°
    assert fused.normal_source == "leaf+local"
    assert np.radians(0.2) * 0.7 < fused.sigma_n_rad < np.radians(6.0)
    equal = fuse_estimates([good, _frame(bad.n_W, np.radians(0.2), 1)])
    assert _angle_deg(equal.n_W, [0, 1, 0]) == pytest.approx(3.0, abs=0.05)
    unknown = fuse_estimates([_frame([0, 1.0, 0], None, 0)])
    assert unknown.sigma_n_rad is None
