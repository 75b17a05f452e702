"""More scales and native tiles for frames without a map (multiscale.py): the tiles cover the door
boxes inside the image, boxes from tiles land in frame pixels, one handle seen by several passes is
one box; and on a seeded close-up a handle the 416-px pass misses is found."""

import numpy as np
import pytest

from pipeline.perception.detectors.base import Detection
from pipeline.perception.detectors.multiscale import MultiScaleConfig, door_tiles, handles_at_scales


@pytest.mark.parametrize("box", [(100.0, 50.0, 900.0, 700.0), (1000.0, 600.0, 1300.0, 760.0), (500.0, 300.0, 560.0, 340.0)])
def test_tiles_cover_the_door_box_inside_the_image(box):
    config = MultiScaleConfig(max_tiles=20)
    tiles = door_tiles(np.array([box]), 1280, 720, 416, config)
    assert len(tiles) >= 1
    assert (tiles[:, 0] >= 0).all() and (tiles[:, 1] >= 0).all() and (tiles[:, 2] <= 1280).all() and (tiles[:, 3] <= 720).all()
    assert ((tiles[:, 2] - tiles[:, 0]) == 416).all() and ((tiles[:, 3] - tiles[:, 1]) == 416).all()
    covered = np.zeros((720, 1280), bool)
    for x0, y0, x1, y1 in tiles:
        covered[y0:y1, x0:x1] = True
    bx0, by0, bx1, by1 = int(box[0]), int(box[1]), min(1280, int(box[2])), min(720, int(box[3]))
    assert covered[by0:by1, bx0:bx1].all()
    assert len(door_tiles(np.array([box]), 1280, 720, 416, MultiScaleConfig(max_tiles=2))) <= 2
    with pytest.raises(ValueError, match="tile_overlap_px"):
        door_tiles(np.array([box]), 1280, 720, 64, MultiScaleConfig())


class _ScaleDetector:
    """Boxes a handle at frame px [600, 300, 660, 330] when run at 256 px, or on a native tile that
    holds it (in the tile's own pixels); a weaker copy of it at 640."""

    class_names = ("door", "handle")
    input_size = 416
    any_input_size = True

    def __init__(self):
        self.calls = []

    def predict(self, color, input_size=None):
        self.calls.append((color.shape, input_size))
        handle = np.array([[600.0, 300.0, 660.0, 330.0]])
        if color.shape[:2] == (720, 1280):  # the whole frame
            if input_size == 256:
                return handle, np.array([0.6]), np.array([1])
            if input_size == 640:
                return handle + 2.0, np.array([0.4]), np.array([1])
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)


def test_one_handle_from_several_passes_is_one_box_in_frame_pixels():
    detector = _ScaleDetector()
    first = [Detection(np.array([500.0, 100.0, 800.0, 700.0]), 0.8, "door")]
    out = handles_at_scales(detector, np.zeros((720, 1280, 3), np.uint8), first)
    assert len(out) == 1 and out[0].class_name == "handle" and out[0].score == 0.6
    np.testing.assert_allclose(out[0].box_xyxy, [600, 300, 660, 330])
    sizes = [size for shape, size in detector.calls]
    assert sizes[:3] == [320, 256, 640] and len(sizes) > 3  # then the tiles, at the network's own size
    assert all(size is None and shape[:2] == (416, 416) for shape, size in detector.calls[3:])


def test_a_network_of_one_fixed_size_gets_only_the_tiles():
    detector = _ScaleDetector()
    detector.any_input_size = False
    first = [Detection(np.array([500.0, 100.0, 800.0, 700.0]), 0.8, "door")]
    assert handles_at_scales(detector, np.zeros((720, 1280, 3), np.uint8), first) == []
    assert detector.calls and all(size is None for _, size in detector.calls)


def test_a_tile_box_is_offset_into_the_frame():
    class TileOnly(_ScaleDetector):
        def predict(self, color, input_size=None):
            if color.shape[:2] == (416, 416):
                return np.array([[10.0, 20.0, 40.0, 35.0]]), np.array([0.5]), np.array([1])
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)

    first = [Detection(np.array([700.0, 200.0, 800.0, 500.0]), 0.9, "door")]
    tiles = door_tiles(np.array([first[0].box_xyxy]), 1280, 720, 416, MultiScaleConfig())
    out = handles_at_scales(TileOnly(), np.zeros((720, 1280, 3), np.uint8), first)
    x0, y0 = tiles[0][:2]
    np.testing.assert_allclose(out[0].box_xyxy, [x0 + 10, y0 + 20, x0 + 40, y0 + 35])


def test_a_close_up_handle_missed_at_416_px_is_found_without_a_map():
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle
    from pipeline.perception.detectors.shipped import load_default_detector
    from pipeline.sim.config import SimConfig
    from pipeline.sim.sample import door_seed, simulate

    sim = SimConfig(render_color="full", raycast_threads=1, sensor="d435i-realistic", camera_distance_m=(0.25, 0.35),
                    handle_types=("lever", "knob", "pull_bar", "push_bar", "flush"))
    sample = simulate(door_seed(7100, 18), sim)  # a flush pull at 0.27 m: no handle box at 416 px
    detector = load_default_detector()
    assert not any(d.class_name == "handle" for d in detector.detect(sample.capture.color[0]))
    one_pass = detect_handle(sample.capture, None, detector, DetectConfig(multiscale=False, rgbd_proposals=False))
    assert not one_pass.found
    est = detect_handle(sample.capture, None, detector, DetectConfig())
    # the boxes of every source are ranked together (boxes/rank.py): whichever wins is not the first pass
    assert est.found and est.box_source in ("scale:320", "scale:256", "scale:640", "tile", "depth-proposal")
    assert f"box from {est.box_source}" in est.reason
    from pipeline.eval.sweep import grasp_point_in_box

    assert grasp_point_in_box(sample, est.p_WH, est.frame_index)
