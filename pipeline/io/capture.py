"""Capture bundle: l RGB-D frames with intrinsics and camera poses, stored as one ``.npz``.

Fields (the contract, see docs/conventions.md):
  color       uint8   (l, H, W, 3) RGB
  depth       uint16  (l, H, W)    z-depth in units of depth_scale, registered to color, 0 = no data
  depth_scale float64 scalar       metres per depth unit (RealSense default 0.001)
  K           float64 (3, 3)       colour intrinsics
  X_WC        float64 (l, 4, 4)    camera pose per frame (optional if M and a are given)
  M           float64 (l, 4, 4)    base pose per frame (optional)
  a           float64 (l, 7)       arm joints per frame [rad] (optional)
  timestamp   float64 (l,)         seconds (optional)
A single frame may drop the leading l axis.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.se3 import validate_transform

__all__ = ["Capture", "load_capture", "save_capture", "capture_from_arrays", "capture_to_bytes"]


@dataclass(frozen=True)
class Capture:
    """Validated capture. Arrays always carry the leading frame axis l.

    color (l, H, W, 3) uint8; depth (l, H, W) uint16; K (3, 3); X_WC (l, 4, 4) or None;
    M (l, 4, 4) or None; a (l, n_joints) or None; timestamp (l,) or None.
    """

    color: np.ndarray
    depth: np.ndarray
    depth_scale: float
    K: np.ndarray
    X_WC: np.ndarray | None = None
    M: np.ndarray | None = None
    a: np.ndarray | None = None
    timestamp: np.ndarray | None = None
    extras: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.color.shape[0])

    @property
    def height(self) -> int:
        return int(self.color.shape[1])

    @property
    def width(self) -> int:
        return int(self.color.shape[2])

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics.from_K(self.K, self.width, self.height)

    def depth_m(self, i: int) -> np.ndarray:
        """Frame i depth in metres (H, W) float64, 0 = no data."""
        return self.depth[i].astype(np.float64) * self.depth_scale

    def camera_pose(self, i: int) -> np.ndarray:
        """X_WC of frame i; identity (W = C) when the capture has no pose."""
        return np.eye(4) if self.X_WC is None else self.X_WC[i]

    def frame(self, i: int) -> "Capture":
        """Capture holding frame i only."""
        sl = slice(i, i + 1)
        pick = lambda a: None if a is None else a[sl]  # noqa: E731
        return Capture(self.color[sl], self.depth[sl], self.depth_scale, self.K, pick(self.X_WC), pick(self.M),
                       pick(self.a), pick(self.timestamp))

    def select(self, indices: np.ndarray) -> "Capture":
        """Capture holding the given frames."""
        idx = np.asarray(indices, dtype=int)
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return Capture(self.color[idx], self.depth[idx], self.depth_scale, self.K, pick(self.X_WC), pick(self.M),
                       pick(self.a), pick(self.timestamp))

    def to_arrays(self) -> dict[str, np.ndarray]:
        out = {"color": self.color, "depth": self.depth, "depth_scale": np.float64(self.depth_scale), "K": self.K}
        for name in ("X_WC", "M", "a", "timestamp"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        return out


def _finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or inf")


def depth_at_color_resolution(depth: np.ndarray, H: int, W: int, aspect_tol: float = 0.01) -> np.ndarray:
    """Depth aligned to the colour camera but at another resolution (a RealSense streaming depth at
    640×360 beside 1280×720 colour, aligned with rs2.align), resampled to colour's (H, W) by nearest
    neighbour on pixel centres: each colour pixel takes the depth pixel it lies in, so no depth is
    blended across an edge (no flying pixels made). ``depth`` (l, h, w) uint16; returns (l, H, W).
    ValueError when the two are not one view (aspect ratios differ by more than ``aspect_tol``): depth in
    its own camera's frame must be aligned to colour first."""
    l, h, w = depth.shape
    if h == 0 or w == 0:
        raise ValueError(f"depth: empty frame, shape {depth.shape}")
    if abs((h / w) / (H / W) - 1.0) > aspect_tol:
        raise ValueError(f"depth: shape {depth.shape} is neither color's (l, {H}, {W}) nor the same view at another "
                         f"resolution (aspect {w}:{h} against {W}:{H}); align depth to colour first (rs2.align)")
    rows = np.minimum(((np.arange(H) + 0.5) * (h / H)).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(W) + 0.5) * (w / W)).astype(np.int64), w - 1)
    return depth[:, rows[:, None], cols[None, :]]


def capture_from_arrays(arrays: dict) -> Capture:
    """Validate raw arrays (a dict or an ``np.load`` result) into a :class:`Capture`.

    Raises ValueError naming the offending field.
    """
    keys = set(arrays.keys()) if hasattr(arrays, "keys") else set()
    for required in ("color", "depth", "K"):
        if required not in keys:
            raise ValueError(f"{required}: missing from capture (have {sorted(keys)})")
    color = np.asarray(arrays["color"])
    depth = np.asarray(arrays["depth"])
    if color.dtype != np.uint8:
        raise ValueError(f"color: expected dtype uint8, got {color.dtype}")
    if color.ndim == 3:
        color = color[None]
    if color.ndim != 4 or color.shape[-1] != 3:
        raise ValueError(f"color: expected shape (l, H, W, 3) or (H, W, 3), got {np.asarray(arrays['color']).shape}")
    if depth.dtype != np.uint16:
        raise ValueError(f"depth: expected dtype uint16, got {depth.dtype}")
    if depth.ndim == 2:
        depth = depth[None]
    if depth.ndim != 3:
        raise ValueError(f"depth: expected shape (l, H, W) or (H, W), got {np.asarray(arrays['depth']).shape}")
    l, H, W = color.shape[:3]
    if l == 0 or H == 0 or W == 0:
        raise ValueError(f"color: empty capture, shape {color.shape}")
    if depth.shape[0] != l:
        raise ValueError(f"depth: has {depth.shape[0]} frames but color has {l}")
    if depth.shape[1:] != (H, W):
        depth = depth_at_color_resolution(depth, H, W)
    if not np.any(depth):
        raise ValueError("depth: all zero (no depth data in any frame)")
    depth_scale = 0.001
    if "depth_scale" in keys:
        ds = np.asarray(arrays["depth_scale"], dtype=float)
        if ds.size != 1 or not np.isfinite(ds).all() or float(ds.reshape(-1)[0]) <= 0:
            raise ValueError(f"depth_scale: expected a positive finite scalar, got {ds!r}")
        depth_scale = float(ds.reshape(-1)[0])
    K = np.asarray(arrays["K"], dtype=float)
    CameraIntrinsics.from_K(K, W, H)  # raises on bad K

    def optional(name: str, tail: tuple[int, ...] | None, ndim_single: int) -> np.ndarray | None:
        if name not in keys:
            return None
        try:
            arr = np.asarray(arrays[name], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: not numeric") from None
        if arr.ndim == ndim_single:
            arr = arr[None]
        if arr.shape[0] != l:
            raise ValueError(f"{name}: has {arr.shape[0]} frames but color has {l}")
        if tail is not None and arr.shape[1:] != tail:
            raise ValueError(f"{name}: expected shape (l, {', '.join(map(str, tail))}), got {arr.shape}")
        _finite(name, arr)
        return arr

    X_WC = optional("X_WC", (4, 4), 2)
    if X_WC is not None:
        for i in range(l):
            validate_transform(X_WC[i], f"X_WC[{i}]")
    M = optional("M", (4, 4), 2)
    if M is not None:
        for i in range(l):
            validate_transform(M[i], f"M[{i}]")
    a = optional("a", None, 1)
    if a is not None and a.ndim != 2:
        raise ValueError(f"a: expected shape (l, n_joints), got {a.shape}")
    timestamp = None
    if "timestamp" in keys:
        timestamp = np.asarray(arrays["timestamp"], dtype=float).reshape(-1)
        if timestamp.shape != (l,):
            raise ValueError(f"timestamp: expected shape ({l},), got {timestamp.shape}")
        _finite("timestamp", timestamp)
    return Capture(color, depth, depth_scale, K, X_WC, M, a, timestamp)


def load_capture(source: str | Path | bytes) -> Capture:
    """Load and validate a capture ``.npz`` from a path or raw bytes."""
    try:
        if isinstance(source, (bytes, bytearray)):
            data = np.load(io.BytesIO(source), allow_pickle=False)
        else:
            data = np.load(Path(source), allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"capture: not a readable .npz file ({exc})") from None
    with data:
        return capture_from_arrays({k: data[k] for k in data.files})


def capture_to_bytes(capture: Capture, compressed: bool = True) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **capture.to_arrays())
    return buf.getvalue()


def save_capture(path: str | Path, capture: Capture, compressed: bool = True) -> None:
    Path(path).write_bytes(capture_to_bytes(capture, compressed))
