"""``load_default_detector``: the shipped handle detector, from its ONNX sidecars when they match
the weights (``runtime.py``: onnxruntime, no torch) else the torch model (``torch_detector.py``).

It sits above both so neither imports the other back: the torch detector reads the sidecar keys
and sessions from ``runtime.py``, and torch is imported only when the sidecars do not match.
"""

from __future__ import annotations

from .runtime import load_runtime_detector, shipped_network_files

__all__ = ["load_default_detector"]


def load_default_detector(score_threshold: float = 0.3, network: str | None = None):
    """The shipped detector ``network`` ("lite0" or "residual", default ``runtime.DEFAULT_NETWORK``):
    from its ONNX sidecars without torch when they match the weights, else ``TorchHandleDetector``
    (which imports torch). Same boxes either way. ValueError names an unknown network."""
    weights, refiner = shipped_network_files(network)
    fast = load_runtime_detector(weights, refiner, score_threshold=score_threshold)
    if fast is not None:
        return fast
    from .torch_detector import load_default_detector as load_torch

    return load_torch(score_threshold, network)
