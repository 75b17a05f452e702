"""The door plane widened to the leaf (door_plane.widen_to_leaf): without a map, the normal from
the whole leaf seen is far steadier than the ring around the handle box's, under both sensor
models."""

import numpy as np
import pytest

from pipeline.perception.config import DetectConfig

from pipeline.perception.detect import detect_handle
from pipeline.perception.detectors.base import Detection
from pipeline.sim import SimConfig, simulate


class _BoxDetector:
    """The true handle box as the detector's (the plane stage after it is what is tested)."""

    name = "fixed"

    def __init__(self, box):
        self.box = np.asarray(box, float)

    def detect(self, color):
        return [Detection(box_xyxy=self.box, score=0.8, class_name="handle")]


def _normal_errors_deg(sensor: str, leaf_plane: bool) -> np.ndarray:
    out = []
    for seed in range(12):
        sample = simulate(seed, SimConfig(image_width=640, image_height=360, sensor=sensor))
        est = detect_handle(sample.capture, None, _BoxDetector(sample.truth.box_xyxy[0]),
                            DetectConfig(leaf_plane=leaf_plane))
        assert est.found, est.reason
        out.append(np.degrees(np.arccos(min(1.0, float(est.n_W @ sample.truth.n_W)))))
        # X_WH's z is the plane's normal
        np.testing.assert_allclose(est.X_WH[:3, 2], est.n_W, atol=1e-9)
    return np.array(out)


@pytest.mark.parametrize("sensor", ["d435i-iid", "d435i-realistic"])
def test_the_leaf_plane_gives_the_normal_within_half_a_degree_without_a_map(sensor):
    wide = _normal_errors_deg(sensor, True)
    ring = _normal_errors_deg(sensor, False)
    assert wide.max() < 0.5 and np.mean(wide) < 0.15, wide
    assert ring.max() > 1.0 and np.mean(wide) < 0.5 * np.mean(ring), ring  # the ring alone tilts on some doors


def test_bad_leaf_settings_are_refused():
    for bad in (dict(leaf_stride_px=0), dict(leaf_band_min_m=0.0), dict(leaf_max_turn_rad=2.0)):
        with pytest.raises(ValueError, match="leaf_"):
            DetectConfig(**bad)
