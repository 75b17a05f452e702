"""EfficientNet-Lite0 backbone: feature strides, the ImageNet weight loader, frozen early layers."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pipeline.perception.detectors.backbones import (EfficientNetLite0, efficientnet_lite0_weights_path,
                                                     load_efficientnet_lite0_imagenet)
from pipeline.perception.detectors.model import DetectorConfig, HandleNet, LossConfig, detection_loss
from pipeline.perception.detectors.torch_detector import _fuse_conv_bn


def test_features_come_at_strides_8_16_32_with_the_lite0_widths():
    net = EfficientNetLite0().eval()
    with torch.no_grad():
        c3, c4, c5 = net(torch.rand(1, 3, 96, 128, generator=torch.Generator().manual_seed(0)))
    assert c3.shape == (1, 40, 12, 16)
    assert c4.shape == (1, 112, 6, 8)
    assert c5.shape == (1, 320, 3, 4)
    # Published Lite0: 4.65 M parameters, of which the 1x1 head (320 -> 1280) and the classifier
    # (1280 -> 1000) are 1.69 M; neither is part of the feature extractor.
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(4.65e6 - 1.69e6, rel=0.01)


def _imagenet_probabilities(backbone: EfficientNetLite0, source: dict, images: torch.Tensor) -> torch.Tensor:
    """The ported checkpoint's own classifier head on our backbone's C5."""
    _, _, c5 = backbone(images)
    h = F.conv2d(c5, source["_conv_head.weight"])
    h = F.batch_norm(h, source["_bn1.running_mean"], source["_bn1.running_var"], source["_bn1.weight"],
                     source["_bn1.bias"], False, 0.0, 1e-3).clamp(0.0, 6.0)
    return F.linear(h.mean((2, 3)), source["_fc.weight"], source["_fc.bias"]).softmax(-1)


def test_imagenet_weights_load_completely_and_classify_consistently():
    path = efficientnet_lite0_weights_path()
    net = EfficientNetLite0().eval()
    random_conv = net.stem[0].weight.clone()
    assert load_efficientnet_lite0_imagenet(net) == path
    source = torch.load(path, map_location="cpu", weights_only=True)
    torch.testing.assert_close(net.stem[0].weight, source["_conv_stem.weight"])
    assert not torch.equal(random_conv, net.stem[0].weight)
    # A photo-like image (smooth colour blobs) and its mirror image: a correctly wired pretrained
    # network is confident-ish and mirror-consistent; a mis-mapped one is neither.
    rng = np.random.default_rng(0)
    coarse = rng.uniform(0, 1, (1, 3, 7, 7)).astype(np.float32)
    image = F.interpolate(torch.from_numpy(coarse), size=(224, 224), mode="bicubic", align_corners=False).clamp(0, 1)
    with torch.no_grad():
        p = _imagenet_probabilities(net, source, image)[0]
        p_flip = _imagenet_probabilities(net, source, image.flip(-1))[0]
    assert p.argmax() == p_flip.argmax()
    entropy = float(-(p * p.clamp_min(1e-12).log()).sum())
    assert entropy < 0.8 * np.log(1000)


def test_a_checkpoint_with_other_shapes_is_refused(tmp_path):
    source = torch.load(efficientnet_lite0_weights_path(), map_location="cpu", weights_only=True)
    source["_blocks.3._depthwise_conv.weight"] = torch.zeros(144, 1, 3, 3)  # 5x5 in Lite0
    bad = tmp_path / "bad.pth"
    torch.save(source, bad)
    with pytest.raises(ValueError, match="_blocks.3._depthwise_conv.weight"):
        load_efficientnet_lite0_imagenet(EfficientNetLite0(), bad)
    del source["_blocks.3._depthwise_conv.weight"]
    torch.save(source, bad)
    with pytest.raises(ValueError, match="has no tensor"):
        load_efficientnet_lite0_imagenet(EfficientNetLite0(), bad)
    with pytest.raises(ValueError, match="no file"):
        load_efficientnet_lite0_imagenet(EfficientNetLite0(), tmp_path / "missing.pth")


def test_frozen_early_layers_keep_weights_and_batch_norm_statistics_while_the_rest_trains():
    torch.manual_seed(0)
    net = HandleNet(DetectorConfig(input_size=64, backbone="efficientnet_lite0"))
    net.backbone.freeze_early(3)
    net.train()
    frozen_before = {k: v.clone() for k, v in net.backbone.blocks[2].state_dict().items()}
    trained_before = net.backbone.blocks[3].depthwise[0].weight.clone()
    optimiser = torch.optim.SGD([p for p in net.parameters() if p.requires_grad], lr=0.1)
    images = torch.rand(2, 3, 64, 64)
    targets = [torch.tensor([[1.0, 10.0, 10.0, 20.0, 24.0]]), torch.tensor([[0.0, 4.0, 2.0, 40.0, 60.0]])]
    loss, _ = detection_loss(net, net(images), targets, LossConfig())
    loss.backward()
    optimiser.step()
    assert net.backbone.stem.training is False and net.backbone.blocks[2].training is False
    assert net.backbone.blocks[3].training is True
    for k, v in net.backbone.blocks[2].state_dict().items():
        torch.testing.assert_close(v, frozen_before[k])
    assert not torch.equal(trained_before, net.backbone.blocks[3].depthwise[0].weight)
    with pytest.raises(ValueError, match="n_blocks"):
        net.backbone.freeze_early(99)


def test_bn_folding_keeps_the_lite0_detector_predictions():
    torch.manual_seed(0)
    net = HandleNet(DetectorConfig(input_size=64, backbone="efficientnet_lite0"))
    load_efficientnet_lite0_imagenet(net.backbone)
    net.eval()
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        boxes, scores = net.predict(x)
        fused_boxes, fused_scores = _fuse_conv_bn(net).predict(x)
    torch.testing.assert_close(fused_scores, scores, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(fused_boxes, boxes, atol=1e-3, rtol=1e-4)


def test_an_unknown_backbone_is_refused():
    with pytest.raises(ValueError, match="backbone"):
        DetectorConfig(backbone="vgg16")


# ImageNet-1k classes a photo of a kitchen or cabinet front should evoke (index: name, from the
# ILSVRC-2012 class list).
HOUSEHOLD_CLASSES = {453: "bookcase", 492: "chest", 493: "chiffonier", 495: "china cabinet", 534: "dishwasher",
                     553: "file cabinet", 648: "medicine chest", 651: "microwave", 760: "refrigerator",
                     799: "sliding door", 827: "stove", 859: "toaster", 886: "vending machine", 894: "wardrobe",
                     897: "washer"}


def _centre_crops(data_dir, class_id: int, n: int) -> torch.Tensor:
    """The first ``n`` DoorDetect photos (sorted ids) holding a box of ``class_id``: centre square, 224 px."""
    import cv2

    from pipeline.perception.detectors.dataset import image_path, list_ids, read_labels

    crops = []
    for image_id in list_ids(data_dir):
        labels = read_labels(data_dir / "labels" / f"{image_id}.txt")
        if not (labels[:, 0] == class_id).any():
            continue
        rgb = cv2.cvtColor(cv2.imread(str(image_path(data_dir, image_id))), cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        side = min(h, w)
        square = rgb[(h - side) // 2:(h - side) // 2 + side, (w - side) // 2:(w - side) // 2 + side]
        crops.append(cv2.resize(square, (224, 224), interpolation=cv2.INTER_AREA))
        if len(crops) == n:
            break
    return torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2).float() / 255.0


def test_the_imagenet_weights_name_household_classes_on_real_refrigerator_photos(doordetect):
    """Really pretrained: on DoorDetect photos with a refrigerator door the checkpoint's own classifier
    puts a household class (refrigerator, stove, cabinet, ...) in its top 5 for most photos and gives
    those 15 of 1000 classes a large share of its belief; the same network from random weights
    does neither (measured 2026-12-22: 11 of 12 photos, mean mass 0.43; random weights 0 of 12, 0.015)."""
    images = _centre_crops(doordetect, class_id=3, n=12)
    source = torch.load(efficientnet_lite0_weights_path(), map_location="cpu", weights_only=True)
    household = torch.tensor(sorted(HOUSEHOLD_CLASSES))

    def top5_hits_and_mass(net):
        with torch.no_grad():
            p = _imagenet_probabilities(net.eval(), source, images)
        hits = torch.isin(p.topk(5, dim=1).indices, household).any(dim=1)
        return float(hits.float().mean()), float(p[:, household].sum(dim=1).mean())

    pretrained = EfficientNetLite0()
    load_efficientnet_lite0_imagenet(pretrained)
    hit_rate, mass = top5_hits_and_mass(pretrained)
    torch.manual_seed(0)
    random_hit_rate, random_mass = top5_hits_and_mass(EfficientNetLite0())
    assert hit_rate >= 0.75, f"household class in the top 5 of only {hit_rate:.0%} of the photos"
    assert mass >= 0.2 and mass > 5 * random_mass
    assert random_hit_rate < hit_rate
