"""DoorDetect layout reading, the seeded split and the augmentations' box bookkeeping."""

import cv2
import numpy as np
import pytest

from pipeline.perception.detectors.boxes import letterbox
from pipeline.perception.detectors.dataset import (Sample, augment, letterbox_sample, list_ids, load_samples, mosaic,
                                                   read_labels, resolve_data_dir, split_ids)


def write_doordetect(root, n=6, seed=0):
    """A small DoorDetect-layout folder: each image has a white rectangle exactly where its label says."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    truth = {}
    for i in range(n):
        h, w = int(rng.integers(200, 400)), int(rng.integers(200, 500))
        image = np.full((h, w, 3), 40, np.uint8)
        x0, y0 = int(rng.integers(0, w // 2)), int(rng.integers(0, h // 2))
        x1, y1 = x0 + int(rng.integers(20, w // 2)), y0 + int(rng.integers(20, h // 2))
        image[y0:y1, x0:x1] = 255
        cv2.imwrite(str(root / "images" / f"im{i:02d}.jpg"), image)
        cx, cy, bw, bh = (x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h
        (root / "labels" / f"im{i:02d}.txt").write_text(f"1 {cx} {cy} {bw} {bh}\n" if i else "")
        truth[f"im{i:02d}"] = np.array([x0, y0, x1, y1], float)
    return truth


def test_split_is_seeded_disjoint_and_complete():
    ids = [f"{i:04d}" for i in range(986)]
    train, val = split_ids(ids, 0.15, seed=0)
    assert (train, val) == split_ids(list(reversed(ids)), 0.15, seed=0)
    assert len(val) == 148 and len(train) == 838
    assert not set(train) & set(val) and set(train) | set(val) == set(ids)
    assert split_ids(ids, 0.15, seed=1)[1] != val
    with pytest.raises(ValueError, match="val_fraction"):
        split_ids(ids, 1.0)


def test_load_samples_reads_boxes_in_pixels(tmp_path):
    truth = write_doordetect(tmp_path)
    ids = list_ids(tmp_path)
    assert ids == sorted(truth)
    samples = load_samples(tmp_path, ids)
    assert len(samples[0].boxes) == 0  # empty label file
    for s in samples[1:]:
        np.testing.assert_allclose(s.boxes[0], truth[s.image_id], atol=1e-6)
        assert s.class_ids.tolist() == [1]
    shrunk = load_samples(tmp_path, ids[1:2], max_side=100)[0]
    scale = 100 / max(samples[1].image.shape[:2])
    np.testing.assert_allclose(shrunk.boxes[0], truth[ids[1]] * scale, atol=1e-6)


def test_bad_labels_name_the_problem(tmp_path):
    bad = tmp_path / "x.txt"
    bad.write_text("1 0.5 0.5 0.2\n")
    with pytest.raises(ValueError, match="labels"):
        read_labels(bad)
    bad.write_text("7 0.5 0.5 0.2 0.2\n")
    with pytest.raises(ValueError, match="class"):
        read_labels(bad)
    with pytest.raises(ValueError, match="images"):
        list_ids(tmp_path)


def test_data_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv("DOORKIT_DATA", str(tmp_path))
    assert resolve_data_dir(None) == tmp_path
    assert resolve_data_dir("elsewhere").name == "elsewhere"
    monkeypatch.delenv("DOORKIT_DATA")
    assert resolve_data_dir(None).parts[-3:] == ("shared", "data", "doordetect")


def _white_box(image):
    ys, xs = np.nonzero(image.min(axis=2) > 200)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)


def test_augmentations_move_boxes_with_the_pixels():
    rng = np.random.default_rng(3)
    image = np.full((300, 400, 3), 30, np.uint8)
    image[100:160, 150:230] = 255
    sample = Sample(image=image, boxes=np.array([[150.0, 100.0, 230.0, 160.0]]), class_ids=np.array([1]))
    lb_image, lb_boxes, _ = letterbox_sample(sample, 320)
    _, mapping = letterbox(image, 320)
    np.testing.assert_allclose(lb_boxes[0], mapping.to_input(sample.boxes)[0], atol=1e-6)
    np.testing.assert_allclose(_white_box(lb_image), lb_boxes[0], atol=1.5)
    for _ in range(10):
        aug_image, aug_boxes, ids = augment(sample, 320, rng, scale_range=(0.8, 1.2))
        assert aug_image.shape == (320, 320, 3)
        if len(aug_boxes) and (aug_boxes[0, 2] - aug_boxes[0, 0]) > 30 and aug_boxes[0].min() > 1 and aug_boxes[0].max() < 319:
            # Colour jitter scales brightness; the box is still the brightest region.
            gray = aug_image.astype(float).mean(axis=2)
            x0, y0, x1, y1 = aug_boxes[0].round().astype(int)
            assert gray[y0 + 2:y1 - 2, x0 + 2:x1 - 2].mean() > gray.mean() + 20
    others = [Sample(image=np.full((200, 200, 3), 30, np.uint8), boxes=np.zeros((0, 4)), class_ids=np.zeros(0, int))] * 3
    for _ in range(10):
        m_image, m_boxes, m_ids = mosaic([sample] + others, 320, rng)
        assert m_image.shape == (320, 320, 3)
        assert len(m_boxes) == len(m_ids) <= 1
        if len(m_boxes):
            assert (m_boxes >= 0).all() and (m_boxes <= 320).all()
            assert (m_boxes[:, 2] - m_boxes[:, 0] >= 2).all()
