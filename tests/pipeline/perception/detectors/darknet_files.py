"""Writes a tiny Darknet YOLOv3-style model (cfg + binary weights) and a numpy reference of it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ANCHORS = np.array([[4.0, 6.0], [9.0, 7.0], [14.0, 20.0]])
INPUT = 32
CLASSES = 4
HIDDEN = 8

CFG = f"""[net]
batch=1
subdivisions=1
width={INPUT}
height={INPUT}
channels=3

[convolutional]
batch_normalize=1
filters={HIDDEN}
size=3
stride=2
pad=1
activation=leaky

[convolutional]
size=1
stride=1
pad=1
filters={3 * (5 + CLASSES)}
activation=linear

[yolo]
mask=0,1,2
anchors={', '.join(f'{int(w)},{int(h)}' for w, h in ANCHORS)}
classes={CLASSES}
num=3
jitter=.3
ignore_thresh=.7
truth_thresh=1
random=0
"""


def make_params(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out_ch = 3 * (5 + CLASSES)
    return {
        "w1": rng.normal(0, 0.4, (HIDDEN, 3, 3, 3)).astype(np.float32),
        "bn_beta": rng.normal(0, 0.1, HIDDEN).astype(np.float32),
        "bn_gamma": rng.uniform(0.5, 1.5, HIDDEN).astype(np.float32),
        "bn_mean": rng.normal(0, 0.1, HIDDEN).astype(np.float32),
        "bn_var": rng.uniform(0.5, 1.5, HIDDEN).astype(np.float32),
        "w2": rng.normal(0, 0.5, (out_ch, HIDDEN, 1, 1)).astype(np.float32),
        "b2": rng.normal(0, 0.5, out_ch).astype(np.float32),
    }


def write_model(directory: Path, seed: int = 0) -> tuple[Path, Path, dict[str, np.ndarray]]:
    """Darknet weights format: int32 major, minor, revision; uint64 'seen' (version >= 0.2); then
    per conv layer: [bn: beta, gamma, mean, var | bias], then weights (out, in, k, k), float32."""
    params = make_params(seed)
    cfg = directory / "tiny.cfg"
    weights = directory / "tiny.weights"
    cfg.write_text(CFG)
    with open(weights, "wb") as fh:
        np.array([0, 2, 0], dtype=np.int32).tofile(fh)
        np.array([0], dtype=np.uint64).tofile(fh)
        for key in ("bn_beta", "bn_gamma", "bn_mean", "bn_var", "w1", "b2", "w2"):
            params[key].astype(np.float32).tofile(fh)
    return cfg, weights, params


def _conv(x: np.ndarray, w: np.ndarray, stride: int, pad: int) -> np.ndarray:
    """x (C, H, W), w (O, C, k, k) -> (O, H', W')."""
    _, h, wd = x.shape
    k = w.shape[2]
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    out_h = (h + 2 * pad - k) // stride + 1
    out_w = (wd + 2 * pad - k) // stride + 1
    return _conv_simple(xp, w, stride, out_h, out_w)


def _conv_simple(xp: np.ndarray, w: np.ndarray, stride: int, out_h: int, out_w: int) -> np.ndarray:
    k = w.shape[2]
    out = np.zeros((w.shape[0], out_h, out_w), dtype=np.float64)
    for i in range(k):  # loop over the k*k kernel taps, each a whole-image matrix product
        for j in range(k):
            patch = xp[:, i:i + stride * out_h:stride, j:j + stride * out_w:stride]  # (C, oh, ow)
            out += np.einsum("oc,chw->ohw", w[:, :, i, j], patch)
    return out


def reference_output(image_rgb: np.ndarray, params: dict[str, np.ndarray]) -> np.ndarray:
    """The tiny model's YOLO rows (N, 5 + C) the way Darknet/OpenCV define them, for an image
    already of size INPUT x INPUT: cx, cy, w, h normalised; objectness; objectness x class prob."""
    x = image_rgb.astype(np.float64).transpose(2, 0, 1) / 255.0
    y = _conv(x, params["w1"].astype(np.float64), 2, 1)
    y = (y - params["bn_mean"][:, None, None]) / np.sqrt(params["bn_var"][:, None, None] + 1e-6)
    y = y * params["bn_gamma"][:, None, None] + params["bn_beta"][:, None, None]
    y = np.where(y > 0, y, 0.1 * y)
    z = _conv(y, params["w2"].astype(np.float64), 1, 0) + params["b2"][:, None, None]
    grid = z.shape[1]
    z = z.reshape(3, 5 + CLASSES, grid, grid)  # anchor-major channels, as Darknet lays them out
    sig = 1 / (1 + np.exp(-z))
    cols, rows = np.meshgrid(np.arange(grid), np.arange(grid))
    cx = (cols[None] + sig[:, 0]) / grid
    cy = (rows[None] + sig[:, 1]) / grid
    w = np.exp(z[:, 2]) * ANCHORS[:, 0, None, None] / INPUT
    h = np.exp(z[:, 3]) * ANCHORS[:, 1, None, None] / INPUT
    obj = sig[:, 4]
    cls = sig[:, 5:] * obj[:, None]
    rows_out = np.concatenate([np.stack([cx, cy, w, h, obj], axis=1), cls], axis=1)  # (3, 5+C, g, g)
    # OpenCV orders rows by cell (row-major), then anchor.
    return rows_out.transpose(2, 3, 0, 1).reshape(-1, 5 + CLASSES)
