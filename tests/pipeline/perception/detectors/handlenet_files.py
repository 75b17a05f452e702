"""A seeded, untrained HandleNet weights file for loader tests (real network, random weights)."""

from __future__ import annotations

from pathlib import Path

import torch

from pipeline.perception.detectors.model import DetectorConfig, HandleNet
from pipeline.perception.detectors.train_cmd import save_weights


def write_random_handlenet(path: Path, seed: int = 0, input_size: int = 320) -> Path:
    """Random weights with the class bias raised so many cells score in (0.2, 0.8)."""
    torch.manual_seed(seed)
    config = DetectorConfig(input_size=input_size)
    net = HandleNet(config)
    with torch.no_grad():
        for head in net.heads:
            head.cls_out.bias.fill_(-0.5)
            head.cls_out.weight.normal_(0, 0.3)
            head.box_out.weight.normal_(0, 0.05)
        # Non-trivial BN statistics, so BN folding is really exercised.
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.data.uniform_(0.8, 1.2)
    save_weights(path, net.eval(), config, {"note": "random test weights"})
    return path
