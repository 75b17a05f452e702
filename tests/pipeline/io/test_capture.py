"""Capture bundle: round trips and every bad capture raising ValueError that names its field."""

import numpy as np
import pytest

from pipeline.io.capture import capture_from_arrays, capture_to_bytes, load_capture, save_capture

L, H, W = 2, 24, 32


def _good(**over):
    rng = np.random.default_rng(0)
    arrays = {
        "color": rng.integers(0, 255, (L, H, W, 3), dtype=np.uint8),
        "depth": rng.integers(1, 4000, (L, H, W)).astype(np.uint16),
        "depth_scale": np.float64(0.001),
        "K": np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]]),
        "X_WC": np.stack([np.eye(4)] * L),
        "M": np.stack([np.eye(4)] * L),
        "a": np.zeros((L, 7)),
        "timestamp": np.arange(L, dtype=float),
    }
    arrays.update(over)
    return {k: v for k, v in arrays.items() if v is not None}


def test_round_trip_file_and_bytes(tmp_path):
    cap = capture_from_arrays(_good())
    save_capture(tmp_path / "c.npz", cap)
    for loaded in (load_capture(tmp_path / "c.npz"), load_capture(capture_to_bytes(cap, compressed=False))):
        for name in ("color", "depth", "K", "X_WC", "M", "a", "timestamp"):
            np.testing.assert_array_equal(getattr(loaded, name), getattr(cap, name))
        assert loaded.depth_scale == cap.depth_scale
    assert cap.n_frames == L and (cap.height, cap.width) == (H, W)
    np.testing.assert_allclose(cap.depth_m(1), cap.depth[1] * 0.001)
    assert cap.frame(1).n_frames == 1 and cap.select([1, 0]).n_frames == 2


def test_single_frame_drops_leading_axis_and_pose_defaults_to_identity():
    g = _good()
    cap = capture_from_arrays({"color": g["color"][0], "depth": g["depth"][0], "K": g["K"]})
    assert cap.color.shape == (1, H, W, 3) and cap.depth.shape == (1, H, W)
    assert cap.X_WC is None and np.array_equal(cap.camera_pose(0), np.eye(4))
    assert cap.depth_scale == 0.001


def _nan_pose():
    X = np.stack([np.eye(4)] * L)
    X[1, 0, 3] = np.nan
    return X


def _bad_rotation():
    X = np.stack([np.eye(4)] * L)
    X[0, :3, :3] = np.diag([1.0, 1.0, -1.0])
    return X


BAD = [
    ("missing color", {"color": None}, "color"),
    ("missing depth", {"depth": None}, "depth"),
    ("missing K", {"K": None}, "K"),
    ("color dtype", {"color": np.zeros((L, H, W, 3), np.float32)}, "color"),
    ("color shape", {"color": np.zeros((L, H, W, 4), np.uint8)}, "color"),
    ("color empty", {"color": np.zeros((0, H, W, 3), np.uint8), "depth": np.zeros((0, H, W), np.uint16)}, "color"),
    ("depth dtype", {"depth": np.ones((L, H, W), np.float32)}, "depth"),
    ("depth shape", {"depth": np.ones((L, H, W, 1), np.uint16)}, "depth"),
    ("depth size", {"depth": np.ones((L, H, W + 1), np.uint16)}, "depth"),
    ("depth all zero", {"depth": np.zeros((L, H, W), np.uint16)}, "depth"),
    ("mismatched l depth", {"depth": np.ones((L + 1, H, W), np.uint16)}, "depth"),
    ("depth_scale zero", {"depth_scale": np.float64(0.0)}, "depth_scale"),
    ("depth_scale nan", {"depth_scale": np.float64(np.nan)}, "depth_scale"),
    ("depth_scale vector", {"depth_scale": np.array([0.001, 0.001])}, "depth_scale"),
    ("K singular", {"K": np.zeros((3, 3))}, "K"),
    ("K shape", {"K": np.eye(4)}, "K"),
    ("K inf", {"K": np.array([[np.inf, 0, 1], [0, 1, 1], [0, 0, 1]])}, "K"),
    ("X_WC frames", {"X_WC": np.stack([np.eye(4)] * (L + 1))}, "X_WC"),
    ("X_WC shape", {"X_WC": np.zeros((L, 3, 4))}, "X_WC"),
    ("X_WC nan", {"X_WC": _nan_pose()}, "X_WC"),
    ("X_WC not rigid", {"X_WC": _bad_rotation()}, "X_WC"),
    ("M frames", {"M": np.stack([np.eye(4)] * (L + 1))}, "M"),
    ("M not rigid", {"M": _bad_rotation()}, "M"),
    ("a frames", {"a": np.zeros((L + 1, 7))}, "a"),
    ("a nan", {"a": np.full((L, 7), np.nan)}, "a"),
    ("a shape", {"a": np.zeros((L, 7, 2))}, "a"),
    ("timestamp frames", {"timestamp": np.arange(L + 1.0)}, "timestamp"),
    ("timestamp inf", {"timestamp": np.array([0.0, np.inf])}, "timestamp"),
]


@pytest.mark.parametrize("label,over,field", BAD, ids=[b[0] for b in BAD])
def test_bad_capture_names_the_field(label, over, field):
    with pytest.raises(ValueError) as info:
        capture_from_arrays(_good(**over))
    assert str(info.value).startswith(field), (label, str(info.value))


def test_unreadable_file_is_a_value_error(tmp_path):
    path = tmp_path / "bad.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="capture"):
        load_capture(path)
    with pytest.raises(ValueError, match="capture"):
        load_capture(b"\x00\x01")


def test_depth_at_half_resolution_is_taken_to_colours_by_nearest_pixel():
    """Depth aligned to colour but streamed at half resolution: each colour pixel gets the depth pixel
    it lies in (no value blended), the same view as full-resolution depth made blocky."""
    rng = np.random.default_rng(3)
    half = rng.integers(1, 4000, (L, H // 2, W // 2)).astype(np.uint16)
    cap = capture_from_arrays(_good(depth=half))
    assert cap.depth.shape == (L, H, W)
    np.testing.assert_array_equal(cap.depth, np.repeat(np.repeat(half, 2, axis=1), 2, axis=2))
    assert set(np.unique(cap.depth)) <= set(np.unique(half))  # nothing new: no flying pixels made


def test_depth_at_another_resolution_with_a_non_integer_ratio():
    # colour 24×32, depth 18×24 (×0.75): the pixel centres map to the depth pixel they fall in
    depth = (np.arange(18 * 24, dtype=np.uint16).reshape(1, 18, 24) + 1).repeat(L, axis=0)
    cap = capture_from_arrays(_good(depth=depth))
    v, u = 13, 29  # colour pixel centre (29.5, 13.5) -> depth pixel (22.125, 10.125) -> (22, 10)
    assert cap.depth[0, v, u] == depth[0, 10, 22]


@pytest.mark.parametrize("shape, match", [((L, 24, 24), "align depth to colour"), ((L + 1, H, W), "frames")])
def test_depth_of_another_view_or_frame_count_is_refused(shape, match):
    with pytest.raises(ValueError, match=match):
        capture_from_arrays(_good(depth=np.ones(shape, np.uint16)))
