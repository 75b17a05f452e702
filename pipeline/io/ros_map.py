"""ROS map_server occupancy maps (YAML + PGM/PNG) and wall polylines.

The YAML holds ``image`` (path relative to the YAML file), ``resolution`` [m/cell], ``origin``
[x, y, yaw] (pose in W of the lower-left cell's corner, yaw in rad), ``occupied_thresh``,
``free_thresh``, ``negate`` (0/1) and ``mode`` (trinary | scale | raw, default trinary).

Pixel semantics follow map_server: a pixel's value v (mean of its colour channels) gives the
occupancy probability ``p = (255 - v) / 255`` (``p = v / 255`` when ``negate``);
trinary: p > occupied_thresh is occupied, p < free_thresh free, anything else unknown;
scale: like trinary, but in-between pixels keep their graded p, unless fully transparent
(alpha == 0), which is unknown; raw: the value is the occupancy in percent (0..100), any
other value unknown.

``OccupancyMap.occupancy`` (H, W) is kept in image orientation: row 0 is the top of the image,
i.e. the largest y of the (unrotated) map frame; column 0 is the smallest x. Cells hold p in
[0, 1], or -1 where unknown.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np
import yaml
from matplotlib.path import Path as MplPath
from PIL import Image

from pipeline.io.archive import quote

__all__ = [
    "MAP_MODES",
    "IMAGE_FORMATS",
    "MapLimits",
    "header_size",
    "OccupancyMap",
    "make_occupancy_map",
    "load_ros_map",
    "parse_map_yaml",
    "ros_map_from_bytes",
    "save_ros_map",
    "Wall",
    "parse_walls",
    "load_walls",
    "save_walls",
    "walls_to_dict",
    "rasterise_walls",
]

MAP_MODES = ("trinary", "scale", "raw")
IMAGE_FORMATS = ("pgm", "png")
UNKNOWN = -1.0
_RAW_UNKNOWN_VALUE = 255  # map_server convention for "no information" in raw maps


@dataclass(frozen=True)
class MapLimits:
    """Bounds on one map read from a client. max_yaml_bytes: the YAML text [bytes]; max_yaml_depth: nesting
    of its collections; max_image_pixels: width * height of the image, checked from its header before a pixel
    is decoded (a 161 kB PNG can declare 12000 x 12000)."""

    max_yaml_bytes: int = 16 * 1024
    max_yaml_depth: int = 8
    max_image_pixels: int = 4096 * 4096

    def __post_init__(self) -> None:
        for name in ("max_yaml_bytes", "max_yaml_depth", "max_image_pixels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")


class _MapYamlLoader(yaml.SafeLoader):
    """SafeLoader that refuses aliases (a map_server YAML never needs one; a chain of them is a billion-laughs
    bomb) and collections nested deeper than ``max_depth``."""

    max_depth = 8

    def __init__(self, stream) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise ValueError(f"yaml: aliases (*{quote(event.anchor, 40)[1:-1]}) are not allowed in a map YAML "
                             f"(line {event.start_mark.line + 1})")
        self._depth += 1
        try:
            if self._depth > self.max_depth:
                raise ValueError(f"yaml: collections nested deeper than {self.max_depth} levels (the limit)")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A 2D occupancy grid in the map frame W.

    occupancy: (H, W) float, p in [0, 1] or -1 unknown; row 0 = top of the image (max y).
    resolution_m: cell size [m]. origin_xyyaw: (3,) pose in W of the lower-left cell's outer
    corner [m, m, rad]. occupied_thresh / free_thresh: probabilities in [0, 1].
    negate: map_server's image negation flag. mode: trinary | scale | raw.
    image_path: the image the map was loaded from (None when built in memory).
    """

    occupancy: np.ndarray
    resolution_m: float
    origin_xyyaw: np.ndarray
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    negate: bool = False
    mode: str = "trinary"
    image_path: str | None = None
    _R_WG: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        occupancy = np.asarray(self.occupancy, dtype=float)
        if occupancy.ndim != 2 or occupancy.shape[0] < 1 or occupancy.shape[1] < 1:
            raise ValueError(f"occupancy: expected a non-empty (H, W) array, got shape {occupancy.shape}")
        known = occupancy[occupancy != UNKNOWN]
        if not np.all(np.isfinite(known)) or known.size and (known.min() < 0.0 or known.max() > 1.0):
            raise ValueError("occupancy: cells must be in [0, 1] or -1 (unknown)")
        resolution = _positive(self.resolution_m, "resolution_m")
        origin = np.asarray(self.origin_xyyaw, dtype=float).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin_xyyaw: expected 3 finite numbers [x, y, yaw], got {quote(self.origin_xyyaw)}")
        occ_th = _probability(self.occupied_thresh, "occupied_thresh")
        free_th = _probability(self.free_thresh, "free_thresh")
        if free_th > occ_th:
            raise ValueError(f"free_thresh: {free_th} must not exceed occupied_thresh {occ_th}")
        if self.mode not in MAP_MODES:
            raise ValueError(f"mode: must be one of {MAP_MODES}, got {quote(self.mode)}")
        occupancy.setflags(write=False)
        origin.setflags(write=False)
        c, s = math.cos(origin[2]), math.sin(origin[2])
        R_WG = np.array([[c, -s], [s, c]])
        R_WG.setflags(write=False)
        object.__setattr__(self, "occupancy", occupancy)
        object.__setattr__(self, "resolution_m", resolution)
        object.__setattr__(self, "origin_xyyaw", origin)
        object.__setattr__(self, "occupied_thresh", occ_th)
        object.__setattr__(self, "free_thresh", free_th)
        object.__setattr__(self, "negate", bool(self.negate))
        object.__setattr__(self, "_R_WG", R_WG)

    # -- shape -----------------------------------------------------------------------------
    @property
    def height_cells(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def width_cells(self) -> int:
        return int(self.occupancy.shape[1])

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the map [m]."""
        return self.width_cells * self.resolution_m, self.height_cells * self.resolution_m

    # -- classification --------------------------------------------------------------------
    def occupied_mask(self) -> np.ndarray:
        """(H, W) bool: cells with p > occupied_thresh (map_server's 'occupied')."""
        return self.occupancy > self.occupied_thresh

    def free_mask(self) -> np.ndarray:
        """(H, W) bool: known cells with p < free_thresh."""
        return (self.occupancy >= 0.0) & (self.occupancy < self.free_thresh)

    def unknown_mask(self) -> np.ndarray:
        """(H, W) bool: cells with no information."""
        return self.occupancy == UNKNOWN

    # -- coordinates -----------------------------------------------------------------------
    def world_to_grid(self, p_W: np.ndarray) -> np.ndarray:
        """Points p_W (N, 2) [m] -> (N, 2) int (row, col) of the containing cells.

        Rows count from the image top. Points outside the map give out-of-range indices;
        check them with :meth:`in_bounds`.
        """
        p_W = _points2(p_W, "p_W")
        p_G = (p_W - self.origin_xyyaw[:2]) @ self._R_WG  # R_WG^T applied to row vectors
        col = np.floor(p_G[:, 0] / self.resolution_m).astype(np.int64)
        row_from_bottom = np.floor(p_G[:, 1] / self.resolution_m).astype(np.int64)
        return np.column_stack([self.height_cells - 1 - row_from_bottom, col])

    def grid_to_world(self, rc: np.ndarray) -> np.ndarray:
        """(N, 2) (row, col) cell indices -> (N, 2) cell-centre positions in W [m]."""
        rc = np.asarray(rc, dtype=float)
        if rc.ndim == 1:
            rc = rc.reshape(1, -1)
        if rc.ndim != 2 or rc.shape[1] != 2:
            raise ValueError(f"rc: expected shape (N, 2) of (row, col), got {rc.shape}")
        x_G = (rc[:, 1] + 0.5) * self.resolution_m
        y_G = (self.height_cells - 1 - rc[:, 0] + 0.5) * self.resolution_m
        return np.column_stack([x_G, y_G]) @ self._R_WG.T + self.origin_xyyaw[:2]

    def in_bounds(self, rc: np.ndarray) -> np.ndarray:
        """(N,) bool: which (row, col) pairs lie inside the grid."""
        rc = np.asarray(rc)
        return (rc[:, 0] >= 0) & (rc[:, 0] < self.height_cells) & (rc[:, 1] >= 0) & (rc[:, 1] < self.width_cells)

    def occupied_points_W(self) -> np.ndarray:
        """(N, 2) centres in W [m] of the occupied cells."""
        return self.grid_to_world(np.argwhere(self.occupied_mask()))

    def is_occupied_W(self, p_W: np.ndarray, outside: bool = True) -> np.ndarray:
        """(N,) bool: is the cell under each point p_W (N, 2) occupied; ``outside`` for points off the map."""
        rc = self.world_to_grid(p_W)
        inside = self.in_bounds(rc)
        result = np.full(len(rc), bool(outside))
        mask = self.occupied_mask()
        result[inside] = mask[rc[inside, 0], rc[inside, 1]]
        return result


def make_occupancy_map(occupancy: np.ndarray, resolution_m: float, origin_xyyaw: Any = (0.0, 0.0, 0.0),
                       **kwargs: Any) -> OccupancyMap:
    """Convenience constructor with map_server's default thresholds."""
    return OccupancyMap(occupancy=occupancy, resolution_m=resolution_m, origin_xyyaw=np.asarray(origin_xyyaw),
                        **kwargs)


# ---------------------------------------------------------------------------------------------
# map_server YAML + image
# ---------------------------------------------------------------------------------------------

def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name}: expected a positive number, got {quote(value)}")
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}: expected a positive finite number, got {value}")
    return value


def _probability(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name}: expected a number in [0, 1], got {quote(value)}")
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: expected a number in [0, 1], got {value}")
    return value


def _points2(p: Any, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2), got {p.shape}")
    return p


def _pixels_to_occupancy(values: np.ndarray, alpha: np.ndarray | None, mode: str, negate: bool,
                         occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """map_server's per-pixel rule, vectorised. values (H, W) float in [0, 255]."""
    if negate:
        values = 255.0 - values
    if mode == "raw":
        occupancy = np.full(values.shape, UNKNOWN)
        rounded = np.rint(values)
        valid = rounded <= 100
        occupancy[valid] = rounded[valid] / 100.0
        return occupancy
    p = (255.0 - values) / 255.0
    between = (p <= occupied_thresh) & (p >= free_thresh)
    occupancy = p.copy()
    if mode == "trinary":
        occupancy[between] = UNKNOWN
    elif alpha is not None:  # scale: transparent in-between pixels carry no information
        occupancy[between & (alpha == 0)] = UNKNOWN
    return occupancy


def _occupancy_to_pixels(m: OccupancyMap) -> tuple[np.ndarray, np.ndarray | None]:
    """Inverse of :func:`_pixels_to_occupancy` up to 8-bit quantisation: (values uint8, alpha or None)."""
    occupancy = m.occupancy
    unknown = occupancy == UNKNOWN
    alpha = None
    if m.mode == "raw":
        values = np.where(unknown, _RAW_UNKNOWN_VALUE, np.rint(np.clip(occupancy, 0, 1) * 100.0))
    else:
        # Unknown cells get a grey between the thresholds (trinary reads it back as unknown);
        # scale mode also needs them transparent.
        p = np.where(unknown, 0.5 * (m.free_thresh + m.occupied_thresh), np.clip(occupancy, 0.0, 1.0))
        if m.mode == "scale" and unknown.any():
            alpha = np.where(unknown, 0, 255).astype(np.uint8)
        values = np.rint(255.0 * (1.0 - p))
        # Keep quantisation from pushing a cell across a threshold (the class must survive a round trip).
        p_back = (255.0 - values) / 255.0
        was_occ, was_free = p > m.occupied_thresh, (p < m.free_thresh) & ~unknown
        values = np.where(was_occ & (p_back <= m.occupied_thresh), np.floor(255.0 * (1.0 - p)), values)
        values = np.where(was_free & (p_back >= m.free_thresh), np.ceil(255.0 * (1.0 - p)), values)
        was_between = ~was_occ & ~was_free
        p_back = (255.0 - values) / 255.0
        bad_between = was_between & ((p_back > m.occupied_thresh) | (p_back < m.free_thresh))
        if bad_between.any():
            mid = np.rint(255.0 * (1.0 - 0.5 * (m.free_thresh + m.occupied_thresh)))
            values = np.where(bad_between, mid, values)
    values = np.clip(values, 0, 255)
    if m.negate:
        values = 255 - values
    return values.astype(np.uint8), alpha


def _write_pgm(path: Path, values: np.ndarray) -> None:
    """Binary PGM (P5), 8-bit, as map_saver writes it."""
    header = f"P5\n# doorkit map, {values.shape[1]}x{values.shape[0]}\n{values.shape[1]} {values.shape[0]}\n255\n"
    path.write_bytes(header.encode("ascii") + np.ascontiguousarray(values, dtype=np.uint8).tobytes())


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) declared by a PNG's IHDR or a PGM/PPM header, read from the first bytes (nothing
    decoded, and before PIL's own decompression-bomb guard answers with its own message); None otherwise."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:1] == b"P" and data[1:2] in b"123456" and len(data) > 2:
        tokens: list[bytes] = []
        for line in data[2:1024].splitlines():
            tokens += line.split(b"#", 1)[0].split()
            if len(tokens) >= 2:
                break
        if len(tokens) >= 2 and tokens[0].isdigit() and tokens[1].isdigit():
            return int(tokens[0]), int(tokens[1])
    return None


def _read_image(source: Path | bytes, limits: MapLimits | None = None,
                name: str | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Image (a path or bytes) -> (values (H, W) float mean of the colour channels, alpha (H, W) uint8 or
    None). With ``limits``, the header's width x height is checked before any pixel is decoded."""
    label = name or (source.name if isinstance(source, Path) else "image")
    declared = header_size(source) if isinstance(source, (bytes, bytearray)) else None
    if limits is not None and declared is not None and declared[0] * declared[1] > limits.max_image_pixels:
        raise ValueError(f"image: {declared[0]}x{declared[1]} pixels, more than the limit of "
                         f"{limits.max_image_pixels} pixels")
    try:
        with Image.open(io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source) as img:
            if limits is not None:  # PIL has read only the header so far
                width, height = img.size
                if width * height > limits.max_image_pixels:
                    raise ValueError(f"image: {width}x{height} pixels, more than the limit of "
                                     f"{limits.max_image_pixels} pixels")
            img.load()
            bands = img.getbands()
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                raise ValueError(f"image: {label} is a 16-bit image; map_server maps are 8-bit")
            if img.mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
                bands = img.getbands()
            arr = np.asarray(img)
    except FileNotFoundError:
        raise ValueError(f"image: file not found: {source}") from None
    except Image.DecompressionBombError as exc:  # past PIL's own guard (2 x 89 Mpx), before our limit could look
        raise ValueError(f"image: more than {2 * Image.MAX_IMAGE_PIXELS} pixels, more than the limit of "
                         f"{limits.max_image_pixels if limits else 2 * Image.MAX_IMAGE_PIXELS} pixels") from None
    except (OSError, SyntaxError) as exc:  # PIL raises SyntaxError for some malformed headers
        raise ValueError(f"image: cannot read {label} ({quote(str(exc))})") from None
    if arr.ndim == 2:
        return arr.astype(float), None
    has_alpha = "A" in bands
    colour = arr[..., :-1] if has_alpha else arr
    return colour.astype(float).mean(axis=-1), (arr[..., -1] if has_alpha else None)


def parse_map_yaml(text: str, limits: MapLimits | None = None, source: str = "map YAML") -> dict:
    """A map_server YAML's fields, checked: {image, resolution, origin, occupied_thresh, free_thresh, negate,
    mode}. No aliases, bounded size and nesting; error messages quote at most a few hundred characters."""
    limits = limits or MapLimits()
    if len(text.encode("utf-8", "replace")) > limits.max_yaml_bytes:
        raise ValueError(f"yaml: {source} is larger than the limit of {limits.max_yaml_bytes} bytes")
    loader = None
    try:
        loader = _MapYamlLoader(text)  # its reader already refuses non-printable characters here
        loader.max_depth = limits.max_yaml_depth
        data = loader.get_single_data()
    except yaml.YAMLError as exc:
        raise ValueError(f"yaml: {source} is not valid YAML ({quote(str(exc), 300)})") from None
    finally:
        if loader is not None:
            loader.dispose()
    if not isinstance(data, dict):
        raise ValueError(f"yaml: {source} must hold a mapping of map fields")
    for key in ("image", "resolution", "origin"):
        if key not in data:
            raise ValueError(f"yaml.{key}: missing from {source}")
    image = data["image"]
    if not isinstance(image, str) or not image.strip():
        raise ValueError("yaml.image: expected a file name")
    resolution = _positive(data["resolution"], "resolution")
    origin = data["origin"]
    if (not isinstance(origin, (list, tuple)) or len(origin) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin)):
        raise ValueError(f"origin: expected [x, y, yaw], got {quote(origin)}")
    occupied_thresh = _probability(data.get("occupied_thresh", 0.65), "occupied_thresh")
    free_thresh = _probability(data.get("free_thresh", 0.196), "free_thresh")
    negate = data.get("negate", 0)
    if isinstance(negate, (list, dict)) or negate not in (0, 1, True, False):
        raise ValueError(f"negate: expected 0 or 1, got {quote(negate)}")
    mode = data.get("mode", "trinary")
    if not isinstance(mode, str) or mode not in MAP_MODES:
        raise ValueError(f"mode: must be one of {MAP_MODES}, got {quote(mode)}")
    if free_thresh > occupied_thresh:
        raise ValueError(f"free_thresh: {free_thresh} must not exceed occupied_thresh {occupied_thresh}")
    return {"image": image.strip(), "resolution": resolution, "origin": [float(v) for v in origin],
            "occupied_thresh": occupied_thresh, "free_thresh": free_thresh, "negate": bool(negate), "mode": mode}


def _map_from_fields(fields: dict, values: np.ndarray, alpha: np.ndarray | None, image_path: str) -> OccupancyMap:
    occupancy = _pixels_to_occupancy(values, alpha, fields["mode"], fields["negate"], fields["occupied_thresh"],
                                     fields["free_thresh"])
    return OccupancyMap(occupancy=occupancy, resolution_m=fields["resolution"],
                        origin_xyyaw=np.asarray(fields["origin"], dtype=float),
                        occupied_thresh=fields["occupied_thresh"], free_thresh=fields["free_thresh"],
                        negate=fields["negate"], mode=fields["mode"], image_path=image_path)


def load_ros_map(yaml_path: str | Path, limits: MapLimits | None = None) -> OccupancyMap:
    """Read a map_server YAML and its image from disk (a trusted local map: the image may be any path, as
    map_server allows); ValueError names the bad field. ``limits`` bounds the YAML and the image."""
    yaml_path = Path(yaml_path)
    try:
        text = yaml_path.read_text()
    except FileNotFoundError:
        raise ValueError(f"yaml_path: file not found: {yaml_path}") from None
    fields = parse_map_yaml(text, limits or MapLimits(max_yaml_bytes=2**30, max_yaml_depth=64,
                                                      max_image_pixels=2**40), yaml_path.name)
    image = Path(fields["image"])
    image_path = image if image.is_absolute() else yaml_path.parent / image
    values, alpha = _read_image(image_path, limits)
    return _map_from_fields(fields, values, alpha, str(image_path))


def _plain_file_name(image: str) -> bool:
    return (PurePosixPath(image).name == image and PureWindowsPath(image).name == image
            and image not in (".", "..") and "\x00" not in image)


def ros_map_from_bytes(yaml_text: str, image_bytes: bytes, limits: MapLimits | None = None) -> OccupancyMap:
    """A map sent by a client: its YAML text and the image it names, both in memory. The YAML's ``image`` must
    be a plain file name (the uploaded image); a directory part, ``..`` or an absolute path is refused before
    any file is looked at, with the same message whatever the server holds there (no existence oracle)."""
    limits = limits or MapLimits()
    fields = parse_map_yaml(yaml_text, limits)
    if not _plain_file_name(fields["image"]):
        raise ValueError(f"yaml.image: must be the plain file name of the uploaded image (no directory, no "
                         f"absolute path), got {quote(fields['image'], 120)}")
    values, alpha = _read_image(bytes(image_bytes), limits, name=fields["image"])
    return _map_from_fields(fields, values, alpha, fields["image"])


def save_ros_map(occupancy_map: OccupancyMap, yaml_path: str | Path, image_format: str = "pgm") -> Path:
    """Write ``yaml_path`` and its image beside it (same stem); returns the image path.

    Scale-mode maps with unknown cells need an alpha channel, so only PNG can hold them.
    """
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image_format: must be one of {IMAGE_FORMATS}, got {image_format!r}")
    if not isinstance(occupancy_map, OccupancyMap):
        raise ValueError(f"map: expected an OccupancyMap, got {type(occupancy_map).__name__}")
    yaml_path = Path(yaml_path)
    values, alpha = _occupancy_to_pixels(occupancy_map)
    if alpha is not None and image_format == "pgm":
        raise ValueError("image_format: a scale-mode map with unknown cells needs an alpha channel; use 'png'")
    image_path = yaml_path.with_suffix("." + image_format)
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    if image_format == "pgm":
        _write_pgm(image_path, values)
    elif alpha is None:
        Image.fromarray(values, mode="L").save(image_path)
    else:
        Image.fromarray(np.stack([values, alpha], axis=-1), mode="LA").save(image_path)
    m = occupancy_map
    lines = [
        f"image: {image_path.name}",
        f"mode: {m.mode}",
        f"resolution: {m.resolution_m!r}",
        f"origin: [{float(m.origin_xyyaw[0])!r}, {float(m.origin_xyyaw[1])!r}, {float(m.origin_xyyaw[2])!r}]",
        f"negate: {int(m.negate)}",
        f"occupied_thresh: {m.occupied_thresh!r}",
        f"free_thresh: {m.free_thresh!r}",
    ]
    yaml_path.write_text("\n".join(lines) + "\n")
    return image_path


# ---------------------------------------------------------------------------------------------
# Walls as named polylines
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Wall:
    """A wall: polyline points_W (K, 2) [m] in W, ``thickness_m`` [m]; ``closed`` joins last to first;
    ``filled`` (closed only) also occupies the polygon's interior (a cabinet, a pillar)."""

    name: str
    points_W: np.ndarray
    thickness_m: float = 0.1
    closed: bool = False
    filled: bool = False

    def segments_W(self) -> np.ndarray:
        """(S, 2, 2) segment end points in W [m]."""
        p = np.asarray(self.points_W, dtype=float)
        if self.closed:
            p = np.vstack([p, p[:1]])
        return np.stack([p[:-1], p[1:]], axis=1)


def parse_walls(data: Any) -> tuple[Wall, ...]:
    """Validate ``{"walls": [{"name", "points", "thickness", "closed"}]}`` (or the bare list)."""
    if isinstance(data, dict):
        if "walls" not in data:
            raise ValueError("walls: missing")
        data = data["walls"]
    if not isinstance(data, list):
        raise ValueError("walls: expected a list of walls")
    walls = []
    names = set()
    for i, w in enumerate(data):
        where = f"walls[{i}]"
        if not isinstance(w, dict):
            raise ValueError(f"{where}: expected an object")
        name = w.get("name")
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"{where}.name: expected a non-empty string")
        if name in names:
            raise ValueError(f"{where}.name: duplicate wall name {quote(name, 80)}")
        names.add(name)
        try:
            points = np.asarray(w.get("points"), dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}.points: expected a list of [x, y] pairs in metres") from None
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise ValueError(f"{where}.points: expected at least two [x, y] pairs, got shape {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError(f"{where}.points: must be finite")
        thickness = _positive(w.get("thickness", 0.1), f"{where}.thickness")
        closed = w.get("closed", False)
        if not isinstance(closed, bool):
            raise ValueError(f"{where}.closed: expected true or false")
        filled = w.get("filled", False)
        if not isinstance(filled, bool):
            raise ValueError(f"{where}.filled: expected true or false")
        if filled and not (closed and len(points) >= 3):
            raise ValueError(f"{where}.filled: only a closed polyline of at least 3 points can be filled")
        walls.append(Wall(name=name, points_W=points, thickness_m=thickness, closed=closed, filled=filled))
    return tuple(walls)


def walls_to_dict(walls: tuple[Wall, ...] | list[Wall]) -> dict:
    return {"frame": "W", "units": "m", "walls": [
        {"name": w.name, "points": np.asarray(w.points_W, dtype=float).round(6).tolist(),
         "thickness": w.thickness_m, "closed": w.closed, "filled": w.filled} for w in walls]}


def load_walls(path: str | Path) -> tuple[Wall, ...]:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"walls: file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"walls: {path} is not valid JSON ({exc})") from None
    return parse_walls(data)


def save_walls(walls: tuple[Wall, ...] | list[Wall], path: str | Path) -> None:
    """Write walls JSON, one wall per line so diffs stay readable."""
    data = walls_to_dict(walls)
    rows = ",\n".join("  " + json.dumps(w) for w in data["walls"])
    Path(path).write_text(f'{{"frame": "W", "units": "m", "walls": [\n{rows}\n]}}\n')


def rasterise_walls(walls: tuple[Wall, ...] | list[Wall], resolution_m: float, origin_xyyaw: Any,
                    size_m: tuple[float, float]) -> OccupancyMap:
    """Occupancy grid of ``size_m`` = (width, height) [m] at ``resolution_m`` whose cells are
    occupied (p = 1) where their centre lies within thickness/2 of a wall segment (so wall ends
    and joints are rounded) or inside a filled wall, free (p = 0) elsewhere.
    origin_xyyaw: (3,) pose of the lower-left corner in W.
    """
    resolution_m = _positive(resolution_m, "resolution_m")
    try:
        width_m, height_m = (float(v) for v in size_m)
    except (TypeError, ValueError):
        raise ValueError(f"size_m: expected (width, height) in metres, got {quote(size_m)}") from None
    _positive(width_m, "size_m[0]")
    _positive(height_m, "size_m[1]")
    n_cols = int(math.ceil(width_m / resolution_m - 1e-9))
    n_rows = int(math.ceil(height_m / resolution_m - 1e-9))
    template = OccupancyMap(occupancy=np.zeros((n_rows, n_cols)), resolution_m=resolution_m,
                            origin_xyyaw=np.asarray(origin_xyyaw, dtype=float))
    rows, cols = np.mgrid[0:n_rows, 0:n_cols]
    centres_W = template.grid_to_world(np.column_stack([rows.ravel(), cols.ravel()]))
    occupied = np.zeros(len(centres_W), dtype=bool)
    for wall in walls:  # loops over segments; every segment is tested against all cells at once
        if not isinstance(wall, Wall):
            raise ValueError(f"walls: expected Wall objects, got {type(wall).__name__}")
        half = wall.thickness_m / 2.0
        for a, b in wall.segments_W():
            ab = b - a
            length_sq = float(ab @ ab)
            t = np.zeros(len(centres_W)) if length_sq == 0.0 else np.clip((centres_W - a) @ ab / length_sq, 0.0, 1.0)
            closest = a + t[:, None] * ab
            occupied |= np.sum((centres_W - closest) ** 2, axis=1) <= half * half
        if wall.filled:
            occupied |= MplPath(np.asarray(wall.points_W, dtype=float)).contains_points(centres_W)
    return OccupancyMap(occupancy=occupied.reshape(n_rows, n_cols).astype(float), resolution_m=resolution_m,
                        origin_xyyaw=template.origin_xyyaw, mode="trinary")
