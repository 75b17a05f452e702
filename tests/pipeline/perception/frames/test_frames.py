"""Frame selection: blurry, stale and duplicate frames are dropped with a reason; never all."""

import cv2
import numpy as np

from pipeline.io.capture import capture_from_arrays
from pipeline.perception.frames.frames import FrameSelectConfig, laplacian_variance, select_frames


def _textured(seed: int, h: int = 120, w: int = 160) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, size=(h // 4, w // 4, 3), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_NEAREST)
    return img


def _capture(colors, depths=None, X_WC=None, timestamp=None):
    colors = np.stack(colors)
    l, h, w = colors.shape[:3]
    if depths is None:
        depths = np.full((l, h, w), 1000, np.uint16)
    arrays = {"color": colors, "depth": depths, "K": np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])}
    if X_WC is not None:
        arrays["X_WC"] = X_WC
    if timestamp is not None:
        arrays["timestamp"] = timestamp
    return capture_from_arrays(arrays)


def test_blur_lowers_laplacian_variance():
    img = cv2.cvtColor(_textured(0), cv2.COLOR_RGB2GRAY)
    assert laplacian_variance(cv2.GaussianBlur(img, (9, 9), 3)) < 0.2 * laplacian_variance(img)


def test_blurry_frame_is_dropped():
    sharp = _textured(1)
    blurry = cv2.GaussianBlur(sharp, (15, 15), 5)
    sel = select_frames(_capture([sharp, blurry, _textured(2)]))
    assert sel.kept == (0, 2)
    assert sel.reasons[1].startswith("blurry")


def test_stale_frame_is_dropped():
    sel = select_frames(_capture([_textured(i) for i in range(3)], timestamp=np.array([0.0, 9.0, 10.0])),
                        FrameSelectConfig(max_age_s=2.0))
    assert sel.kept == (1, 2)
    assert sel.reasons[0].startswith("stale")


def test_duplicate_keeps_newest_copy_unless_camera_moved():
    img = _textured(3)
    X = np.stack([np.eye(4)] * 3)
    sel = select_frames(_capture([img, img.copy(), _textured(4)], X_WC=X, timestamp=np.array([0.0, 0.1, 0.2])))
    assert sel.kept == (1, 2)
    assert sel.reasons[0] == "duplicate of frame 1"
    X_moved = X.copy()
    X_moved[1, 0, 3] = 0.05  # same picture, but the camera moved 5 cm: a new view
    sel = select_frames(_capture([img, img.copy(), _textured(4)], X_WC=X_moved, timestamp=np.array([0.0, 0.1, 0.2])))
    assert sel.kept == (0, 1, 2)


def test_duplicate_needs_same_depth():
    img = _textured(5)
    depths = np.full((2, 120, 160), 1000, np.uint16)
    depths[1] += 20  # 2 cm further: the scene changed
    sel = select_frames(_capture([img, img.copy()], depths=depths))
    assert sel.kept == (0, 1)


def test_never_drops_every_frame():
    flat = np.full((120, 160, 3), 128, np.uint8)
    sel = select_frames(_capture([flat, flat.copy()]), FrameSelectConfig(blur_absolute_min=1e6))
    assert len(sel.kept) == 1
