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
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.se3 import validate_transform
from pipeline.io.archive import ArchiveLimits, checked_members, open_member, quote

__all__ = ["Capture", "CaptureLimits", "DEPTH_SCALE_RANGE_M", "load_capture", "read_npz_bounded", "save_capture",
           "capture_from_arrays", "capture_to_bytes"]

# Metres per depth unit a real depth sensor can be set to: the RealSense SDK's depth-units option spans
# 1e-6..0.01 (D435i default 0.001), TUM RGB-D's 1/5000 and the L515's 0.00025 lie inside; 0.1 leaves room for
# coarse long-range sensors. Outside this a value is a unit mistake (a scale of 1 = "metres" stored as uint16).
DEPTH_SCALE_RANGE_M = (1e-6, 0.1)


@dataclass(frozen=True)
class CaptureLimits:
    """Bounds on one uploaded capture, checked before anything is allocated.

    max_frames: frames l; max_pixels: H * W of one frame [pixels]; max_decompressed_bytes: all arrays of the
    .npz together once inflated [bytes] (also the bound on one member); max_members: arrays in the .npz.
    """

    max_frames: int = 300
    max_pixels: int = 3840 * 2160
    max_decompressed_bytes: int = 256 * 2**20
    max_members: int = 64

    def __post_init__(self) -> None:
        for name in ("max_frames", "max_pixels", "max_decompressed_bytes", "max_members"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")

    def check_image(self, field_name: str, n_frames: int, height: int, width: int) -> None:
        """ValueError naming ``field_name`` when a frame count or a frame's pixel count is over the limits."""
        if n_frames > self.max_frames:
            raise ValueError(f"{field_name}: {n_frames} frames, more than the limit of {self.max_frames}")
        if height * width > self.max_pixels:
            raise ValueError(f"{field_name}: {width}x{height} pixels per frame, more than the limit of "
                             f"{self.max_pixels} pixels")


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


def capture_from_arrays(arrays: dict, limits: CaptureLimits | None = None) -> Capture:
    """Validate raw arrays (a dict or an ``np.load`` result) into a :class:`Capture`; with ``limits``, also the
    frame and pixel counts (before depth is resampled to colour's resolution).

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
    if limits is not None:
        limits.check_image("color", l, H, W)
        limits.check_image("depth", *depth.shape)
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
            raise ValueError(f"depth_scale: expected a positive finite scalar, got {quote(ds)}")
        depth_scale = float(ds.reshape(-1)[0])
        lo, hi = DEPTH_SCALE_RANGE_M
        if not lo <= depth_scale <= hi:
            raise ValueError(f"depth_scale: {depth_scale:g} m per depth unit is no depth sensor's (expected "
                             f"{lo:g}..{hi:g}; a RealSense D435i uses 0.001)")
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


_FRAME_AXIS_NDIM = {"X_WC": 3, "M": 3, "a": 2, "timestamp": 1}  # ndim of the per-frame fields with the l axis
_NPY_DTYPE_KINDS = "biuf"  # bool, integers, floats: what a capture holds (never objects: nothing is unpickled)


def _check_member_shape(name: str, shape: tuple[int, ...], limits: CaptureLimits) -> None:
    """Frame count and pixel count of color / depth from the .npy header, before their data is read."""
    if name == "color" and len(shape) in (3, 4):
        lead = shape if len(shape) == 4 else (1, *shape)
        limits.check_image("color", lead[0], lead[1], lead[2])
    elif name == "depth" and len(shape) in (2, 3):
        lead = shape if len(shape) == 3 else (1, *shape)
        limits.check_image("depth", lead[0], lead[1], lead[2])
    elif len(shape) == _FRAME_AXIS_NDIM.get(name) and shape[0] > limits.max_frames:
        raise ValueError(f"{name}: {shape[0]} frames, more than the limit of {limits.max_frames}")


def read_npz_bounded(source: str | Path | bytes, limits: CaptureLimits) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` with every size checked before it is spent: each member's declared size and
    the archive's total against ``limits.max_decompressed_bytes`` (before inflating anything), each array's
    header (dtype: numbers only, never pickled objects; shape: frames and pixels of color / depth) before its
    data, and the bytes actually inflated counted chunk by chunk into an array allocated from the checked
    header. ValueError names the field or the limit."""
    archive = ArchiveLimits(max_members=limits.max_members, max_member_bytes=limits.max_decompressed_bytes,
                            max_total_bytes=limits.max_decompressed_bytes)
    try:
        zf = zipfile.ZipFile(io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else Path(source))
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"capture: not a readable .npz file ({exc})") from None
    arrays: dict[str, np.ndarray] = {}
    with zf:
        for info in checked_members(zf, archive, "capture"):
            if info.is_dir() or not info.filename.endswith(".npy"):
                continue  # np.savez writes only .npy members; anything else is not an array of the contract
            name = info.filename[: -len(".npy")]
            try:
                arrays[name] = _read_npy_member(zf, info, name, limits)
            except (zipfile.BadZipFile, zlib.error, EOFError, OSError, RuntimeError, NotImplementedError) as exc:
                raise ValueError(f"{name}: array member is damaged ({type(exc).__name__}: {quote(str(exc))})") from None
    return arrays


def _read_npy_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, limits: CaptureLimits) -> np.ndarray:
    reader = open_member(zf, info, limits.max_decompressed_bytes, "capture")
    fmt = np.lib.format
    try:
        version = fmt.read_magic(reader)
        if version == (1, 0):
            shape, fortran_order, dtype = fmt.read_array_header_1_0(reader)
        elif version in ((2, 0), (3, 0)):
            shape, fortran_order, dtype = fmt.read_array_header_2_0(reader)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except ValueError as exc:
        raise ValueError(f"{name}: not a .npy array ({quote(str(exc))})") from None
    if dtype.hasobject or dtype.kind not in _NPY_DTYPE_KINDS or dtype.fields is not None:
        raise ValueError(f"{name}: dtype {quote(str(dtype), 60)} is not a number type (object arrays are never "
                         f"unpickled)")
    _check_member_shape(name, tuple(shape), limits)
    count = math.prod(shape)
    n_bytes = count * dtype.itemsize
    left = info.file_size - reader.n_read
    if n_bytes != left:
        raise ValueError(f"{name}: the .npy header declares {n_bytes} bytes of data, the member holds {left}")
    flat = np.empty(count, dtype=dtype)
    view = memoryview(flat.view(np.uint8).reshape(-1)) if count else memoryview(b"")
    got = 0
    while got < n_bytes:
        n = reader.readinto(view[got:])
        if n == 0:
            raise ValueError(f"{name}: array data ends after {got} of {n_bytes} bytes")
        got += n
    if reader.read(1):
        raise ValueError(f"{name}: bytes after the array data")
    return flat.reshape(shape[::-1]).transpose() if fortran_order else flat.reshape(shape)


def load_capture(source: str | Path | bytes, limits: CaptureLimits | None = None) -> Capture:
    """Load and validate a capture ``.npz`` from a path or raw bytes. With ``limits`` (anything a client
    sent), :func:`read_npz_bounded` reads it; without, ``np.load`` (a trusted local file)."""
    if limits is not None:
        return capture_from_arrays(read_npz_bounded(source, limits), limits)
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
