"""The handle-box refiner: window geometry, crop content, the network learning to move boxes onto
bars it has never seen, inference backends, score fusion and NMS, and the detector integration."""

import numpy as np
import pytest
import torch

from pipeline.perception.detectors.boxes import box_iou
from pipeline.perception.detectors.refiner import (BoxRefiner, HandleRefinerNet, RefinerConfig, candidate_windows,
                                                   denormalise_boxes, extract_crops, load_refiner, normalise_boxes,
                                                   refiner_loss, save_refiner)
from pipeline.perception.detectors.train_refiner_cmd import jitter_boxes


def test_windows_are_square_centred_and_at_least_the_minimum():
    boxes = np.array([[100.0, 50.0, 140.0, 60.0], [10.0, 10.0, 12.0, 13.0]])
    windows = candidate_windows(boxes, context=2.0, min_window_px=16.0)
    assert windows[0].tolist() == [80.0, 15.0, 80.0]  # side 2 x 40, centre (120, 55)
    assert windows[1, 2] == 16.0  # a 3-px box still gets a 16-px window
    norm = normalise_boxes(boxes, windows)
    np.testing.assert_allclose(norm[0], [0.25, 35 / 80, 0.75, 45 / 80])
    np.testing.assert_allclose(denormalise_boxes(norm, windows), boxes, atol=1e-9)


def test_crops_show_the_window_content_and_pad_outside_the_image():
    image = np.zeros((100, 200, 3), np.uint8)
    image[40:60, 90:130] = 255  # a 40 x 20 white bar
    windows = candidate_windows(np.array([[90.0, 40.0, 130.0, 60.0], [-20.0, -20.0, 20.0, 20.0]]), 2.0, 16.0)
    crops = extract_crops(image, windows, 64)
    assert crops.shape == (2, 64, 64, 3)
    # The bar fills the middle half horizontally and a quarter vertically: [16, 48) x [24, 40).
    bright = crops[0, :, :, 0] > 127
    rows, cols = np.nonzero(bright)
    assert abs(cols.min() - 16) <= 1 and abs(cols.max() - 47) <= 1
    assert abs(rows.min() - 24) <= 1 and abs(rows.max() - 39) <= 1
    # The second window is centred on the image corner: its top-left quarter is padding.
    assert (crops[1, :30, :30] == 114).all() and (crops[1, 34:, 34:] == 0).all()
    with pytest.raises(ValueError, match="image"):
        extract_crops(np.zeros((10, 10)), windows, 64)


@pytest.mark.parametrize("scale", [1, 3, 7])  # windows 80, 240 and 560 px: pyramid levels 0, 1 and 3
def test_large_windows_read_from_the_pyramid_keep_their_geometry(scale):
    image = np.zeros((720, 1280, 3), np.uint8)
    box = np.array([600.0, 300.0, 600.0 + 40 * scale, 300.0 + 20 * scale])
    image[int(box[1]):int(box[3]), int(box[0]):int(box[2])] = 255
    window = candidate_windows(box[None], 2.0, 16.0)
    crop = extract_crops(image, window, 64)[0, :, :, 0].astype(np.float64) / 255
    # The bright area's extent and centroid in crop pixels match the box's normalised position.
    expected = normalise_boxes(box[None], window)[0] * 64
    assert crop.sum() == pytest.approx((expected[2] - expected[0]) * (expected[3] - expected[1]), rel=0.05)
    ys, xs = np.mgrid[0:64, 0:64] + 0.5
    assert (crop * xs).sum() / crop.sum() == pytest.approx((expected[0] + expected[2]) / 2, abs=0.3)
    assert (crop * ys).sum() / crop.sum() == pytest.approx((expected[1] + expected[3]) / 2, abs=0.3)


def test_untrained_refiner_returns_the_candidate():
    torch.manual_seed(0)
    net = HandleRefinerNet(RefinerConfig(crop_size=48)).eval()
    candidate = torch.tensor([[0.25, 0.4, 0.75, 0.6], [0.3, 0.3, 0.7, 0.7]])
    refined, logit = net(torch.rand(2, 3, 48, 48), candidate)
    torch.testing.assert_close(refined, candidate)
    assert logit.shape == (2,)


def _bar_images(n, rng, size=160):
    """Images with one dark bar (a lever handle seen head-on) on a textured light background."""
    images, boxes = [], []
    for _ in range(n):
        image = (rng.uniform(150, 230, (size, size, 3)) + rng.normal(0, 8, (size, size, 3))).clip(0, 255)
        w, h = rng.uniform(20, 60), rng.uniform(6, 18)
        if rng.random() < 0.5:
            w, h = h, w
        x0, y0 = rng.uniform(30, size - 30 - w), rng.uniform(30, size - 30 - h)
        xs, ys = np.arange(size)[None, :] + 0.5, np.arange(size)[:, None] + 0.5
        inside = (xs > x0) & (xs < x0 + w) & (ys > y0) & (ys < y0 + h)
        image[inside] = rng.uniform(20, 60)
        images.append(image.astype(np.uint8))
        boxes.append([x0, y0, x0 + w, y0 + h])
    return images, np.array(boxes)


def test_refiner_learns_to_move_boxes_onto_unseen_bars():
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    config = RefinerConfig(crop_size=48, widths=(8, 16, 32, 32), hidden=64)
    net = HandleRefinerNet(config)
    optimiser = torch.optim.AdamW(net.parameters(), lr=3e-3)
    images, truth = _bar_images(60, rng)

    def batch(images, truth, rng):
        cands = jitter_boxes(truth, 4, rng, shift=0.15, log_scale=0.2)
        targets = np.repeat(truth, 4, axis=0)
        windows = candidate_windows(cands, config.context, config.min_window_px)
        crops = np.concatenate([extract_crops(images[i // 4], windows[i:i + 1], config.crop_size)
                                for i in range(len(cands))])
        x = torch.from_numpy(crops.transpose(0, 3, 1, 2).copy()).float() / 255
        return x, normalise_boxes(cands, windows), normalise_boxes(targets, windows), cands, targets, windows

    for _ in range(150):
        x, cand, target, *_ = batch(images, truth, rng)
        refined, logit = net(x, torch.from_numpy(cand).float())
        loss, _ = refiner_loss(refined, logit, torch.from_numpy(target).float(), torch.ones(len(x), dtype=torch.bool))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    net.eval()
    test_images, test_truth = _bar_images(20, np.random.default_rng(1))
    x, cand, _, cands_px, targets_px, windows = batch(test_images, test_truth, np.random.default_rng(2))
    with torch.no_grad():
        refined, logit = net(x, torch.from_numpy(cand).float())
    refined_px = denormalise_boxes(refined.numpy(), windows)
    before = np.diag(box_iou(cands_px, targets_px))
    after = np.diag(box_iou(refined_px, targets_px))
    assert after.mean() > before.mean() + 0.1, (before.mean(), after.mean())
    # The predicted IoU ranks the refined boxes: better boxes get higher scores on average.
    assert np.corrcoef(torch.sigmoid(logit).numpy(), after)[0, 1] > 0.0


def _random_refiner(seed=0, **overrides):
    torch.manual_seed(seed)
    net = HandleRefinerNet(RefinerConfig(crop_size=48, widths=(8, 16, 16, 16), hidden=32, **overrides))
    with torch.no_grad():
        net.box_out.weight.normal_(0, 0.5)  # untrained nets would return the candidate unchanged
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
    return net.eval()


def test_onnx_and_torch_backends_agree_and_the_file_round_trips(tmp_path):
    net = _random_refiner()
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (120, 200, 3), dtype=np.uint8)
    boxes = np.array([[20.0, 30.0, 60.0, 45.0], [150.0, 80.0, 170.0, 118.0], [0.0, 0.0, 5.0, 4.0]])
    torch_out = BoxRefiner(net, backend="torch").run(image, boxes)
    onnx_out = BoxRefiner(net, backend="onnxruntime").run(image, boxes)
    np.testing.assert_allclose(onnx_out[0], torch_out[0], atol=1e-3)
    np.testing.assert_allclose(onnx_out[1], torch_out[1], atol=1e-4)
    assert not np.allclose(torch_out[0], boxes)
    path = tmp_path / "r.pt"
    save_refiner(path, net, {"detector_sha256": "abc"})
    loaded = load_refiner(path, backend="torch", score_weight=0.25)
    assert loaded.config.score_weight == 0.25 and loaded.metadata["detector_sha256"] == "abc"
    np.testing.assert_allclose(loaded.run(image, boxes)[0], torch_out[0], atol=1e-5)
    torch.save({"format": "other"}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a doorkit-handle-refiner-v1"):
        load_refiner(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"refiner: no file at .*missing\.pt"):
        load_refiner(tmp_path / "missing.pt")


def test_refine_filters_fuses_scores_and_merges_duplicates():
    net = HandleRefinerNet(RefinerConfig(crop_size=48, widths=(8, 16, 16, 16), hidden=32, max_candidates=3,
                                         candidate_threshold=0.1, score_weight=0.5)).eval()
    refiner = BoxRefiner(net, backend="torch")  # untrained: boxes unchanged, predicted IoU = sigmoid(bias)
    image = np.full((100, 100, 3), 128, np.uint8)
    boxes = np.array([[10.0, 10.0, 30.0, 20.0], [10.5, 10.0, 30.5, 20.0], [60, 60, 80, 70], [0, 50, 10, 60],
                      [40, 0, 50, 5]])
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.05])
    out_boxes, out_scores = refiner.refine(image, boxes, scores)
    _, quality = refiner.run(image, boxes[:3])
    # Top 3 above 0.1 refined; the near-duplicate second box is suppressed by the first.
    np.testing.assert_allclose(out_boxes, boxes[[0, 2]], atol=1e-4)
    np.testing.assert_allclose(out_scores, np.sqrt(scores[[0, 2]] * quality[[0, 2]]))
    assert refiner.refine(image, boxes, scores, score_threshold=1.0)[0].shape == (0, 4)
    with pytest.raises(ValueError, match="scores"):
        refiner.refine(image, boxes, scores[:2])


def test_detector_sends_only_handle_boxes_through_the_refiner(tmp_path):
    from handlenet_files import write_random_handlenet

    from pipeline.perception.detectors.torch_detector import TorchHandleDetector

    weights = write_random_handlenet(tmp_path / "w.pt", seed=1, input_size=128)
    rng = np.random.default_rng(4)
    image = rng.integers(0, 255, (180, 320, 3), dtype=np.uint8)
    plain = TorchHandleDetector(weights, refiner=None, num_threads=1, max_detections=2000)
    refined = TorchHandleDetector(weights, refiner=BoxRefiner(_random_refiner(), backend="torch"), num_threads=1,
                                  max_detections=2000)
    # A refiner trained for other stage-1 weights is not picked up by default.
    assert TorchHandleDetector(weights, num_threads=1).refiner is None
    # Random weights score every cell alike per class (door .37, handle .42, cabinet .45, fridge .41):
    # 0.415 keeps the handle and cabinet-door boxes, well under the candidate caps.
    b0, _, c0 = plain.predict(image, score_threshold=0.415)
    b1, s1, c1 = refined.predict(image, score_threshold=0.415)
    handle = plain.class_names.index("handle")
    assert (c0 == handle).any()
    keep0 = {tuple(np.round(b, 3)) for b in b0[c0 != handle]}
    keep1 = {tuple(np.round(b, 3)) for b in b1[c1 != handle]}
    assert keep0 == keep1  # other classes untouched
    assert (c1 == handle).any() and (s1 >= 0.415).all() and np.all(np.diff(s1) <= 1e-12)
    handle_plain = {tuple(np.round(b, 3)) for b in b0[c0 == handle]}
    assert not handle_plain & {tuple(np.round(b, 3)) for b in b1[c1 == handle]}
    with pytest.raises(ValueError, match="refiner"):
        TorchHandleDetector(weights, refiner=3, num_threads=1)


def test_candidates_that_cannot_reach_the_threshold_are_not_refined():
    net = _random_refiner(seed=5, candidate_threshold=0.0, score_weight=0.5, max_candidates=50)
    refiner = BoxRefiner(net, backend="torch")
    assert refiner.min_candidate_score(0.3) == pytest.approx(0.09)  # sqrt(0.09 x 1) = 0.3
    rng = np.random.default_rng(6)
    image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    xy = rng.uniform(0, 120, (40, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(5, 30, (40, 2))], axis=1)
    scores = rng.uniform(0, 1, 40)
    pruned = refiner.refine(image, boxes, scores, score_threshold=0.3)
    _, quality = refiner.run(image, boxes)
    fused = np.sqrt(scores * quality)
    # Pruning changes nothing: every box scoring >= 0.3 after fusion had a stage-1 score >= 0.09.
    assert (scores[fused >= 0.3] >= 0.09).all()
    full = refiner.refine(image, boxes, scores, score_threshold=0.0)
    np.testing.assert_allclose(pruned[1], full[1][full[1] >= 0.3])


def test_a_crop_does_not_depend_on_the_other_windows_of_its_batch():
    # one pyramid is shared by all windows of an image: a window's crop must not change with them
    rng = np.random.default_rng(7)
    image = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    boxes = np.array([[600.0, 300.0, 640.0, 320.0], [10.0, 10.0, 400.0, 300.0], [1200.0, 650.0, 1290.0, 730.0]])
    windows = candidate_windows(boxes, 2.0, 16.0)  # pyramid levels 0, 3 and 1; the last leaves the image
    together = extract_crops(image, windows, 64)
    for k in range(len(windows)):
        np.testing.assert_array_equal(extract_crops(image, windows[k:k + 1], 64)[0], together[k])
