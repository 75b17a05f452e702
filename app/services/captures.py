"""Capture ingestion (contract .npz, PNG colour + 16-bit PNG depth + intrinsics JSON, ROS bags, MCAP recordings
in Foxglove's schemas) and the derived views the console shows (frame images, display point cloud)."""

from __future__ import annotations

import io
import json
import tempfile
import threading
import zipfile
import zlib
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from app.core.errors import StoredDataUnreadable
from pipeline.geometry.camera import deproject_depth
from pipeline.geometry.se3 import transform_points
from pipeline.io.archive import ArchiveLimits, extract_zip, quote
from pipeline.io.capture import Capture, CaptureLimits, capture_from_arrays, capture_to_bytes, load_capture
from pipeline.io.ros_map import header_size
from pipeline.recording.reader import (TRANSFORM_SCHEMAS, TransformBuffer, is_mcap, iter_decoded, mcap_profile,
                                       recording_topics, stamp_ns)

__all__ = ["load_capture_bytes", "capture_from_pngs", "parse_intrinsics", "display_cloud", "cloud_to_bytes", "color_png", "depth_png",
           "CaptureCache", "bag_topics", "capture_from_bag"]


DEFAULT_CAPTURE_LIMITS = CaptureLimits()
DEFAULT_RECORDING_LIMITS = ArchiveLimits(max_members=10_000, max_member_bytes=100 * 2**20,
                                         max_total_bytes=100 * 2**20)


def load_capture_bytes(data: bytes, limits: CaptureLimits = DEFAULT_CAPTURE_LIMITS) -> Capture:
    """pipeline.io.capture.load_capture bounded by ``limits`` (sizes checked before anything is inflated), with
    every way a corrupt upload can fail turned into ValueError."""
    try:
        return load_capture(data, limits)
    except (zipfile.BadZipFile, zlib.error, KeyError, IndexError, TypeError, OverflowError, MemoryError) as exc:
        raise ValueError(f"capture: not a readable .npz file ({type(exc).__name__}: {quote(str(exc))})") from None


# ---------------------------------------------------------------- PNG + intrinsics
def parse_intrinsics(data) -> dict:
    """``{"K": 3x3}`` or ``{"fx", "fy", "cx"|"ppx", "cy"|"ppy"}``, optional ``depth_scale``, ``X_WC``,
    ``width``/``height`` (checked against the images). Returns {"K", "depth_scale", "X_WC"?}."""
    if not isinstance(data, dict):
        raise ValueError("intrinsics: expected a JSON object")
    if "K" in data:
        K = data["K"]
    else:
        try:
            fx, fy = data["fx"], data["fy"]
            cx = data["cx"] if "cx" in data else data["ppx"]
            cy = data["cy"] if "cy" in data else data["ppy"]
        except KeyError as exc:
            raise ValueError(f"intrinsics.{exc.args[0]}: missing (give K, or fx, fy, cx, cy)") from None
        K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    try:
        K = np.asarray(K, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("intrinsics.K: not numeric") from None
    out = {"K": K, "depth_scale": data.get("depth_scale", 0.001)}
    for key in ("width", "height"):
        if key in data:
            out[key] = data[key]
    if "X_WC" in data:
        out["X_WC"] = data["X_WC"]
    return out


def image_size(data: bytes, field: str) -> tuple[int, int]:
    """(width, height) from an encoded image's header, nothing decoded (PIL reads headers lazily)."""
    from PIL import Image

    declared = header_size(data)  # PNG / PGM: before PIL's own bomb guard answers without the dimensions
    if declared is not None:
        return declared
    try:
        with Image.open(io.BytesIO(data)) as img:
            return img.size
    except Image.DecompressionBombError:  # PIL's own guard: far past any limit of ours
        raise ValueError(f"{field}: more than {2 * Image.MAX_IMAGE_PIXELS} pixels") from None
    except Exception:  # PIL raises many kinds on a header it cannot read
        raise ValueError(f"{field}: not a decodable image") from None


def _decode(data: bytes, field: str, flags: int, limits: CaptureLimits = DEFAULT_CAPTURE_LIMITS) -> np.ndarray:
    """cv2.imdecode after the header's dimensions are checked against ``limits.max_pixels``."""
    if not data:
        raise ValueError(f"{field}: empty file")
    width, height = image_size(data, field)
    limits.check_image(field, 1, height, width)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise ValueError(f"{field}: not a decodable image")
    return img


def capture_from_pngs(color_bytes: bytes, depth_bytes: bytes, intrinsics: dict,
                      limits: CaptureLimits = DEFAULT_CAPTURE_LIMITS) -> Capture:
    """One frame from an 8-bit colour PNG/JPEG and a 16-bit depth PNG registered to it; both images'
    dimensions checked against ``limits`` from their headers before either is decoded."""
    bgr = _decode(color_bytes, "color", cv2.IMREAD_COLOR, limits)
    if bgr.dtype != np.uint8:
        raise ValueError(f"color: expected 8-bit channels, got {bgr.dtype}")
    depth = _decode(depth_bytes, "depth", cv2.IMREAD_UNCHANGED, limits)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise ValueError(f"depth: expected a single-channel 16-bit PNG, got {depth.dtype} with shape {depth.shape}")
    H, W = depth.shape
    for key, value in (("width", W), ("height", H)):
        if key in intrinsics and intrinsics[key] != value:
            raise ValueError(f"intrinsics.{key}: {intrinsics[key]} does not match the images ({value})")
    arrays = {"color": cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), "depth": depth, "K": intrinsics["K"],
              "depth_scale": np.asarray(intrinsics["depth_scale"], dtype=float)}
    if "X_WC" in intrinsics:
        arrays["X_WC"] = intrinsics["X_WC"]
    try:
        return capture_from_arrays(arrays, limits)
    except (TypeError, ValueError) as exc:
        raise ValueError(str(exc) if ":" in str(exc) else f"intrinsics: {quote(str(exc))}") from None


# ---------------------------------------------------------------- ROS bags and Foxglove MCAP recordings
_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "foxglove.RawImage",
                "foxglove.CompressedImage")
_INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration")
_JOINT_TYPES = ("sensor_msgs/msg/JointState", "sensor_msgs/JointState")
# doorkit's recordings name the map and the base by REP-105 (pipeline.recording.messages.FRAMES)
_WORLD_FRAME, _BASE_FRAME = "map", "base_footprint"


class _RosbagSource:
    """rosbag1 .bag, rosbag2 .db3/.mcap file, or a zipped rosbag2 folder, read by rosbags."""

    def __init__(self, data: bytes, limits: ArchiveLimits = DEFAULT_RECORDING_LIMITS):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self._tmp = tempfile.TemporaryDirectory(prefix="doorkit-bag-")
        try:
            path = self._materialise(data, Path(self._tmp.name), limits)
            self.reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self.reader.open()
        except ValueError:
            self._tmp.cleanup()
            raise
        except Exception as exc:  # rosbags raises its own error types for corrupt files
            self._tmp.cleanup()
            raise ValueError(f"file: cannot read the recording ({quote(str(exc))})") from None

    @staticmethod
    def _materialise(data: bytes, root: Path, limits: ArchiveLimits) -> Path:
        """The recording as files under ``root``, never more than ``limits.max_total_bytes`` of them: a zipped
        folder's members by declared size before extracting and by actual size while extracting."""
        if data[:4] == b"PK\x03\x04":
            extract_zip(data, root / "bag", limits, "file")
            metas = list((root / "bag").rglob("metadata.yaml"))
            if not metas:
                raise ValueError("file: the zip holds no rosbag2 folder (no metadata.yaml)")
            return metas[0].parent
        if data[:13] == b"#ROSBAG V2.0\n":
            suffix = ".bag"
        elif is_mcap(data):
            suffix = ".mcap"
        elif data[:16] == b"SQLite format 3\x00":
            suffix = ".db3"
        else:
            raise ValueError("file: not a rosbag1 (.bag), rosbag2 (.db3/.mcap or zipped folder) or MCAP file")
        if len(data) > limits.max_total_bytes:
            raise ValueError(f"file: {len(data)} bytes, more than the limit of {limits.max_total_bytes} bytes a "
                             f"recording may take on disk")
        path = root / f"recording{suffix}"
        path.write_bytes(data)
        return path

    def topics(self) -> list[dict]:
        return [{"topic": c.topic, "msgtype": c.msgtype, "count": int(c.msgcount)} for c in self.reader.connections]

    def messages(self, topics: list[str]):
        """(topic, msgtype, log time [ns], message) in time order."""
        conns = [c for c in self.reader.connections if c.topic in topics]
        for connection, t_ns, raw in self.reader.messages(connections=conns):
            yield connection.topic, connection.msgtype, t_ns, self.reader.deserialize(raw, connection.msgtype)

    def close(self) -> None:
        try:
            self.reader.close()
        finally:
            self._tmp.cleanup()


class _FoxgloveSource:
    """An MCAP file in Foxglove's schemas (doorkit's recordings among them), read by the mcap library;
    besides images it knows the transform tree and the joint states."""

    def __init__(self, data: bytes):
        self.data = data
        self._topics = recording_topics(data)

    def topics(self) -> list[dict]:
        return [{k: t[k] for k in ("topic", "msgtype", "count")} for t in self._topics]

    def metadata(self, topic: str) -> dict:
        return next((t["metadata"] for t in self._topics if t["topic"] == topic), {})

    def messages(self, topics: list[str]):
        yield from iter_decoded(self.data, topics)

    def close(self) -> None:
        pass


@contextmanager
def _open_recording(data: bytes, limits: ArchiveLimits = DEFAULT_RECORDING_LIMITS):
    """The source for an upload: MCAP files without the ros2 profile are Foxglove recordings."""
    source = (_FoxgloveSource(data) if is_mcap(data) and mcap_profile(data) != "ros2"
              else _RosbagSource(data, limits))
    try:
        yield source
    finally:
        source.close()


def bag_topics(data: bytes, filename: str, limits: ArchiveLimits = DEFAULT_RECORDING_LIMITS) -> dict:
    with _open_recording(data, limits) as source:
        topics = source.topics()
    images = [t["topic"] for t in topics if t["msgtype"] in _IMAGE_TYPES]
    depth_guess = next((t for t in images if "depth" in t.lower()), None)
    color_guess = next((t for t in images if t != depth_guess and ("color" in t.lower() or "rgb" in t.lower())),
                       next((t for t in images if t != depth_guess), None))
    info_guess = next((t["topic"] for t in topics if t["msgtype"] in _INFO_TYPES
                       and (color_guess is None or t["topic"].rsplit("/", 1)[0] == color_guess.rsplit("/", 1)[0]
                            or t["topic"].rsplit("/", 1)[0] == color_guess.rsplit("/", 2)[0])),
                      next((t["topic"] for t in topics if t["msgtype"] in _INFO_TYPES), None))
    return {"topics": topics, "suggested": {"color_topic": color_guess, "depth_topic": depth_guess,
                                            "info_topic": info_guess}}


def _stamp_ns(msg, fallback: int) -> int:
    if isinstance(msg, dict) or not hasattr(msg, "header"):  # Foxglove messages, JSON ones
        return stamp_ns(msg, fallback)
    stamp = getattr(msg.header, "stamp", None)
    if stamp is None:
        return fallback
    sec = getattr(stamp, "sec", None)
    if sec is None:  # rosbag1 Time
        sec, nsec = getattr(stamp, "secs", 0), getattr(stamp, "nsecs", 0)
    else:
        nsec = stamp.nanosec
    total = int(sec) * 1_000_000_000 + int(nsec)
    return total if total > 0 else fallback


def _frame_id(msg) -> str:
    header = getattr(msg, "header", None)
    return str(getattr(header, "frame_id", "") if header is not None else getattr(msg, "frame_id", ""))


def _image_array(msg, msgtype: str, field: str, limits: CaptureLimits) -> np.ndarray:
    if msgtype.endswith("CompressedImage"):
        return _decode(bytes(msg.data), field, cv2.IMREAD_UNCHANGED, limits)
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    limits.check_image(field, 1, h, w)
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8) if isinstance(msg.data, bytes) else np.asarray(msg.data,
                                                                                                        dtype=np.uint8)
    dtypes = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
              "mono8": (np.uint8, 1), "8uc3": (np.uint8, 3), "16uc1": (np.uint16, 1), "mono16": (np.uint16, 1),
              "32fc1": (np.float32, 1)}
    if enc not in dtypes:
        raise ValueError(f"{field}: unsupported image encoding {quote(msg.encoding, 60)}")
    dtype, channels = dtypes[enc]
    itemsize = np.dtype(dtype).itemsize
    if raw.size < h * step or step < w * channels * itemsize:
        raise ValueError(f"{field}: image data shorter than height x step")
    rows = raw[: h * step].reshape(h, step)[:, : w * channels * itemsize]
    big_endian = bool(getattr(msg, "is_bigendian", False))  # Foxglove's RawImage is little-endian
    arr = rows.copy().view(np.dtype(dtype).newbyteorder(">" if big_endian else "<")).astype(dtype)
    arr = arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)
    if enc.startswith("bgr"):
        arr = arr[..., [2, 1, 0]]
    elif enc.startswith("rgba"):
        arr = arr[..., :3]
    elif enc == "mono8":
        arr = np.repeat(arr[..., None], 3, axis=2)
    return arr


def _color_rgb(msg, msgtype: str, limits: CaptureLimits) -> np.ndarray:
    arr = _image_array(msg, msgtype, "color_topic", limits)
    if msgtype.endswith("CompressedImage"):  # cv2 decodes to BGR
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB) if arr.ndim == 3 else np.repeat(arr[..., None], 3, axis=2)
    if arr.dtype != np.uint8 or arr.ndim != 3:
        raise ValueError("color_topic: expected an 8-bit colour image")
    return arr


def _depth_units(msg, msgtype: str, depth_scale: float, limits: CaptureLimits) -> np.ndarray:
    arr = _image_array(msg, msgtype, "depth_topic", limits)
    if arr.dtype == np.float32:  # 32FC1 is metres (REP-118); NaN = no data
        metres = np.nan_to_num(arr, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(np.round(metres / depth_scale), 0, 65535).astype(np.uint16)
    if arr.dtype != np.uint16 or arr.ndim != 2:
        raise ValueError("depth_topic: expected a 16UC1 or 32FC1 depth image")
    return arr


def _stated_depth_scale(source, depth_topic: str) -> float | None:
    """The depth channel's own ``depth_scale`` metadata (doorkit's recordings state it), if any."""
    value = source.metadata(depth_topic).get("depth_scale") if hasattr(source, "metadata") else None
    if value is None:
        return None
    try:
        scale = float(value)
    except ValueError:
        raise ValueError(f"depth_topic: channel metadata depth_scale {quote(value, 60)} is not a number") from None
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"depth_topic: channel metadata depth_scale {quote(value, 60)} is not positive")
    return scale


def _joint_table(messages: list[tuple[int, dict]]) -> tuple[np.ndarray, list[str], np.ndarray] | None:
    """(stamps [ns], names, positions (n, k)) of JointState messages, in the first message's joint order."""
    if not messages:
        return None
    names = list(messages[0][1].get("name") or [])
    rows, stamps = [], []
    for t, m in messages:
        by_name = dict(zip(m.get("name") or [], m.get("position") or []))
        if all(n in by_name for n in names) and names:
            rows.append([float(by_name[n]) for n in names])
            stamps.append(t)
    return (np.asarray(stamps, dtype=np.int64), names, np.asarray(rows, dtype=float)) if rows else None


def capture_from_bag(data: bytes, filename: str, *, color_topic: str, depth_topic: str, info_topic: str,
                     max_frames: int = 30, stride: int = 1, max_skew_s: float = 0.05,
                     depth_scale: float = 0.001, limits: ArchiveLimits = DEFAULT_RECORDING_LIMITS,
                     capture_limits: CaptureLimits = DEFAULT_CAPTURE_LIMITS) -> Capture:
    """Pair colour and depth messages by stamp (|dt| <= max_skew_s), K from the first CameraInfo or
    CameraCalibration. A Foxglove recording also gives each frame's camera pose X_WC (its transform tree from
    map to the colour image's frame), base pose M (map to base_footprint) and arm joints a (/joint_states),
    where it has them for every frame, and its depth channel's stated depth_scale. ``limits`` bound what the
    recording may unpack to disk; ``capture_limits`` each image's pixels (from its header, before decoding) and
    the bytes of decoded images held for pairing (at most max_decompressed_bytes)."""
    if max_frames < 1 or stride < 1:
        raise ValueError("max_frames: and stride must be >= 1")
    if max_frames > capture_limits.max_frames:
        raise ValueError(f"max_frames: {max_frames} is more than the limit of {capture_limits.max_frames}")
    held_bytes = 0  # decoded images kept for pairing: reading stops (in time order) where they reach the limit

    with _open_recording(data, limits) as source:
        by_topic = {t["topic"]: t for t in source.topics()}
        for field, topic, types in (("color_topic", color_topic, _IMAGE_TYPES), ("depth_topic", depth_topic, _IMAGE_TYPES),
                                    ("info_topic", info_topic, _INFO_TYPES)):
            if topic not in by_topic:
                raise ValueError(f"{field}: topic {quote(topic, 120)} is not in the recording (have {quote(sorted(by_topic))})")
            if by_topic[topic]["msgtype"] not in types:
                raise ValueError(f"{field}: topic {quote(topic, 120)} carries {by_topic[topic]['msgtype']}, expected one of {types}")
        depth_scale = _stated_depth_scale(source, depth_topic) or depth_scale
        extra = []
        if isinstance(source, _FoxgloveSource):
            extra = [t for t, info in by_topic.items() if info["msgtype"] in TRANSFORM_SCHEMAS + _JOINT_TYPES]
        K = None
        colors: list[tuple[int, np.ndarray]] = []
        depths: list[tuple[int, np.ndarray]] = []
        joints: list[tuple[int, dict]] = []
        transforms = TransformBuffer()
        color_frame, n_color = "", 0
        for topic, msgtype, t_ns, msg in source.messages([color_topic, depth_topic, info_topic, *extra]):
            if topic == info_topic and K is None:
                k = getattr(msg, "k", None)
                k = getattr(msg, "K", None) if k is None else k
                K = np.asarray(k, dtype=float).reshape(3, 3)
            elif topic == color_topic:
                if n_color % stride == 0 and len(colors) < max_frames * 4:
                    rgb = _color_rgb(msg, msgtype, capture_limits)
                    held_bytes += rgb.nbytes
                    if held_bytes > capture_limits.max_decompressed_bytes:
                        break
                    colors.append((_stamp_ns(msg, t_ns), rgb))
                    color_frame = color_frame or _frame_id(msg)
                n_color += 1
            elif topic == depth_topic and len(depths) < max_frames * stride * 8:
                units = _depth_units(msg, msgtype, depth_scale, capture_limits)
                held_bytes += units.nbytes
                if held_bytes > capture_limits.max_decompressed_bytes:
                    break
                depths.append((_stamp_ns(msg, t_ns), units))
            elif msgtype in _JOINT_TYPES:
                joints.append((_stamp_ns(msg, t_ns), msg))
            elif msgtype in TRANSFORM_SCHEMAS:
                transforms.add_message(topic, msgtype, t_ns, msg)
    if K is None:
        raise ValueError(f"info_topic: no CameraInfo message on {quote(info_topic, 120)}")
    if not colors or not depths:
        raise ValueError("color_topic: no colour/depth messages to pair")
    depth_t = np.array([t for t, _ in depths], dtype=np.int64)
    frames_c, frames_d, stamps = [], [], []
    for t, rgb in colors:
        j = int(np.argmin(np.abs(depth_t - t)))
        if abs(int(depth_t[j]) - t) <= max_skew_s * 1e9 and depths[j][1].shape == rgb.shape[:2]:
            frames_c.append(rgb)
            frames_d.append(depths[j][1])
            stamps.append(t)
        if len(frames_c) >= max_frames:
            break
    if not frames_c:
        raise ValueError(f"depth_topic: no depth image within {max_skew_s} s and of the colour image's size")
    arrays = {"color": np.stack(frames_c), "depth": np.stack(frames_d), "K": K, "depth_scale": depth_scale,
              "timestamp": np.asarray(stamps, dtype=np.float64) * 1e-9}
    skew_ns = int(max_skew_s * 1e9)
    for name, frame in (("X_WC", color_frame), ("M", _BASE_FRAME)):
        poses = [transforms.lookup(_WORLD_FRAME, frame, t, skew_ns) for t in stamps] if frame else [None]
        if all(X is not None for X in poses):
            arrays[name] = np.stack(poses)
    table = _joint_table(joints)
    if table is not None:
        joint_t, _, positions = table
        nearest = np.abs(joint_t[None, :] - np.asarray(stamps)[:, None]).argmin(axis=1)
        if np.all(np.abs(joint_t[nearest] - np.asarray(stamps)) <= skew_ns):
            arrays["a"] = positions[nearest]
    return capture_from_arrays(arrays, capture_limits)


# ---------------------------------------------------------------- derived views
def display_cloud(capture: Capture, frame_index: int, max_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """points_W (N, 3) float32 and colours (N, 3) uint8 of one frame, N <= max_points.

    Rows/columns are strided first (cheap), then a seeded random subset trims the rest.
    """
    H, W = capture.height, capture.width
    n_valid = int(np.count_nonzero(capture.depth[frame_index]))
    stride = max(1, int(np.floor(np.sqrt(n_valid / max(max_points, 1)))))
    points_C, flat = deproject_depth(capture.depth_m(frame_index), capture.intrinsics, stride=stride)
    if len(points_C) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(points_C), max_points, replace=False))
        points_C, flat = points_C[keep], flat[keep]
    points_W = transform_points(capture.camera_pose(frame_index), points_C)
    colors = capture.color[frame_index].reshape(H * W, 3)[flat]
    return points_W.astype(np.float32), colors.astype(np.uint8)


def cloud_to_bytes(points_W: np.ndarray, colors: np.ndarray, frame_index: int) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, points_W=points_W, colors=colors, frame_index=np.int64(frame_index))
    return buf.getvalue()


def cloud_from_bytes(data: bytes) -> tuple[np.ndarray, np.ndarray, int]:
    """points_W, colors and the frame index of a stored display cloud."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return z["points_W"], z["colors"], int(z["frame_index"]) if "frame_index" in z.files else -1


def color_png(capture: Capture, i: int) -> bytes:
    ok, png = cv2.imencode(".png", cv2.cvtColor(capture.color[i], cv2.COLOR_RGB2BGR))
    return png.tobytes()


def depth_png(capture: Capture, i: int, min_m: float | None, max_m: float | None, raw: bool) -> bytes:
    """Depth as a turbo colour map (near blue, far red; no data black) over [min_m, max_m] (default: the
    1st-99th percentile), or the raw 16-bit PNG. LookupError for a frame without depth (nothing to colour)."""
    depth = capture.depth[i]
    if not raw and not depth.any():
        raise LookupError(f"frame_index: frame {i} has no depth data (every pixel 0); raw=true gives its 16-bit "
                          f"image")
    if raw:
        return cv2.imencode(".png", depth)[1].tobytes()
    metres = depth.astype(np.float32) * capture.depth_scale
    valid = depth > 0
    lo = float(np.percentile(metres[valid], 1)) if min_m is None else float(min_m)
    hi = float(np.percentile(metres[valid], 99)) if max_m is None else float(max_m)
    hi = max(hi, lo + 1e-3)
    scaled = np.clip((metres - lo) / (hi - lo), 0.0, 1.0)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[~valid] = 0
    return cv2.imencode(".png", bgr)[1].tobytes()


class CaptureCache:
    """Decoded captures by sha256, least recently used dropped first (detect reads the same capture often)."""

    def __init__(self, blobs, max_items: int = 6):
        self.blobs, self.max_items = blobs, max_items
        self._items: OrderedDict[str, Capture] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, sha256: str) -> Capture:
        with self._lock:
            if sha256 in self._items:
                self._items.move_to_end(sha256)
                return self._items[sha256]
        try:
            capture = load_capture(self.blobs.read(sha256, "npz"))
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:  # checked at upload: the file changed
            raise StoredDataUnreadable(f"the stored capture {sha256[:12]}… cannot be read back: {exc}") from None
        with self._lock:
            self._items[sha256] = capture
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)
        return capture


def normalised_bundle(capture: Capture) -> bytes:
    return capture_to_bytes(capture, compressed=True)


def dumps_json(obj) -> str:
    return json.dumps(obj, separators=(",", ":"))
