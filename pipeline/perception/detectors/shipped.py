"""``load_default_detector``: the shipped handle detector, from its ONNX sidecars when they match
the weights (``runtime.py``: onnxruntime, no torch) else the torch model (``torch_detector.py``).

It sits above both so neither imports the other back: the torch detector reads the sidecar keys
and sessions from ``runtime.py``, and torch is imported only when the sidecars do not match.
"""

from __future__ import annotations

from .runtime import load_runtime_detector

__all__ = ["load_default_detector"]


def load_default_detector(score_threshold: float = 0.3):
    """The shipped detector: from its ONNX sidecars without torch when they match the weights,
    else ``TorchHandleDetector`` (which imports torch). Same boxes either way."""
    fast = load_runtime_detector(score_threshold=score_threshold)
    if fast is not None:
        return fast
    from .torch_detector import load_default_detector as load_torch

    return load_torch(score_threshold)
