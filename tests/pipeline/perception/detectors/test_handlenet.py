"""HandleNet: target assignment, box decoding, BN folding, and that training reduces the loss."""

import numpy as np
import torch

from handlenet_files import write_random_handlenet
from pipeline.perception.detectors.model import DetectorConfig, HandleNet, LossConfig, assign_targets, detection_loss
from pipeline.perception.detectors.torch_detector import _fuse_conv_bn, load_handlenet


def _grid(net, size):
    outputs = net(torch.zeros(1, 3, size, size))
    return net.flatten(outputs)


def test_tiny_box_gets_a_stride_8_positive_and_door_a_stride_32_one():
    net = HandleNet(DetectorConfig(input_size=320)).eval()
    _, _, centres, strides = _grid(net, 320)
    assert len(centres) == 40 * 40 + 20 * 20 + 10 * 10
    handle = torch.tensor([[101.0, 97.0, 106.0, 103.0]])  # 5 x 6 px, between cell centres
    positive, index = assign_targets(handle, centres, strides, LossConfig(), 320)
    assert positive.any()
    assert set(strides[positive].tolist()) == {8.0}
    door = torch.tensor([[40.0, 10.0, 200.0, 310.0]])
    positive, _ = assign_targets(door, centres, strides, LossConfig(), 320)
    assert set(strides[positive].tolist()) == {32.0}
    # Overlapping boxes: a cell inside both goes to the smaller one.
    both = torch.cat([door, torch.tensor([[100.0, 100.0, 140.0, 140.0]])])
    positive, index = assign_targets(both, centres, strides, LossConfig(), 320)
    inside_small = (centres[:, 0] > 100) & (centres[:, 0] < 140) & (centres[:, 1] > 100) & (centres[:, 1] < 140)
    assert (index[positive & inside_small & (strides == 8)] == 1).all()


def test_zero_raw_output_decodes_to_stride_sized_boxes_at_cell_centres():
    centres = torch.tensor([[4.0, 4.0], [24.0, 8.0]])
    strides = torch.tensor([8.0, 16.0])
    boxes = HandleNet.decode_boxes(torch.zeros(1, 2, 4), centres, strides)[0]
    torch.testing.assert_close(boxes, torch.tensor([[0.0, 0.0, 8.0, 8.0], [16.0, 0.0, 32.0, 16.0]]))


def test_bn_folding_keeps_predictions(tmp_path):
    path = write_random_handlenet(tmp_path / "w.pt", seed=1, input_size=64)
    net, _ = load_handlenet(path)
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        boxes, scores = net.predict(x)
        fused_boxes, fused_scores = _fuse_conv_bn(load_handlenet(path)[0]).predict(x)
    torch.testing.assert_close(fused_scores, scores, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(fused_boxes, boxes, atol=1e-3, rtol=1e-4)


def test_a_few_steps_reduce_the_loss_on_one_image():
    torch.manual_seed(0)
    net = HandleNet(DetectorConfig(input_size=64, widths=(8, 16, 16, 32, 32), neck_channels=16))
    rng = np.random.default_rng(0)
    image = torch.from_numpy(rng.uniform(0, 0.2, (1, 3, 64, 64)).astype(np.float32))
    image[..., 20:44, 10:30] = 0.9  # a bright "door"
    targets = [torch.tensor([[0.0, 10.0, 20.0, 30.0, 44.0]])]
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss, parts = detection_loss(net, net(image), targets)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
        assert parts["n_pos"] > 0
    assert losses[-1] < 0.7 * losses[0]
