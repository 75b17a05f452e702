"""ROS map_server import/export around pipeline.io.ros_map, and map images for the console."""

from __future__ import annotations

import io
import json
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

from app.services.pipeline_bridge import require

_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


def image_format_of(data: bytes) -> str:
    """'pgm' or 'png' from the magic bytes; ValueError otherwise."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:2] in (b"P5", b"P2"):
        return "pgm"
    raise ValueError("image: not a PGM (P5/P2) or PNG file")


def load_uploaded_map(yaml_bytes: bytes, image_bytes: bytes, limits=None):
    """Parse a map_server YAML + its image, both as sent, with pipeline.io.ros_map.ros_map_from_bytes ->
    (OccupancyMap, image format). Nothing touches the server's files: the YAML's ``image`` must be a plain file
    name (the uploaded image), and ``limits`` (a MapLimits; default its defaults) bound the YAML and the image's
    dimensions before decoding."""
    ros_map_from_bytes = require("pipeline.io.ros_map", "ros_map_from_bytes")
    if limits is not None and len(yaml_bytes) > limits.max_yaml_bytes:
        raise ValueError(f"yaml: larger than the limit of {limits.max_yaml_bytes} bytes")
    try:
        yaml_text = yaml_bytes.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("yaml: not UTF-8 text") from None
    fmt = image_format_of(image_bytes)
    try:
        occupancy_map = ros_map_from_bytes(yaml_text, image_bytes, limits)
    except (KeyError, TypeError, OSError) as exc:
        raise ValueError(f"yaml: not a valid map_server map ({type(exc).__name__})") from None
    return occupancy_map, fmt


def map_from_blob(image_bytes: bytes, image_format: str, meta: dict):
    """Rebuild the OccupancyMap of a stored map from its image blob and DB metadata (checked at upload: no
    limits, so lowering one later keeps the maps already stored readable)."""
    yaml_text = yaml_for(meta, f"map.{image_format}")
    ros_map_from_bytes = require("pipeline.io.ros_map", "ros_map_from_bytes")
    MapLimits = require("pipeline.io.ros_map", "MapLimits")
    return ros_map_from_bytes(yaml_text, image_bytes, MapLimits(max_image_pixels=2**40))


def yaml_for(meta: dict, image_name: str) -> str:
    ox, oy, oyaw = meta["origin_xyyaw"]
    return (f"image: {image_name}\nmode: {meta['mode']}\nresolution: {meta['resolution_m']!r}\n"
            f"origin: [{ox!r}, {oy!r}, {oyaw!r}]\nnegate: {1 if meta['negate'] else 0}\n"
            f"occupied_thresh: {meta['occupied_thresh']!r}\nfree_thresh: {meta['free_thresh']!r}\n")


def export_zip(image_bytes: bytes, image_format: str, meta: dict, walls: list, stem: str, out_format: str) -> bytes:
    """Zip of <stem>.yaml + <stem>.<pgm|png> (+ walls.json), written by pipeline.io.ros_map.save_ros_map."""
    save_ros_map = require("pipeline.io.ros_map", "save_ros_map")
    occupancy_map = map_from_blob(image_bytes, image_format, meta)
    stem = _SAFE_NAME.sub("_", stem) or "map"
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="doorkit-export-") as tmp:
        yaml_path = Path(tmp) / f"{stem}.yaml"
        save_ros_map(occupancy_map, yaml_path, image_format=out_format)
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(Path(tmp).iterdir()):
                zf.write(path, path.name)
            if walls:
                zf.writestr("walls.json", json.dumps({"walls": walls}, indent=2))
    return buf.getvalue()


def parse_walls(data) -> list[dict]:
    """Named wall polylines validated by pipeline.io.ros_map.parse_walls -> JSON-ready dicts."""
    parse = require("pipeline.io.ros_map", "parse_walls")
    to_dict = require("pipeline.io.ros_map", "walls_to_dict")
    if isinstance(data, list):
        data = {"walls": data}
    return to_dict(parse(data))["walls"]


def raw_png(image_bytes: bytes) -> bytes:
    """The map image as uploaded (row 0 = the top edge, +y of W), re-encoded as 8-bit grey PNG."""
    try:
        img = Image.open(io.BytesIO(image_bytes))
        img.load()
    except Exception as exc:  # PIL raises many kinds on corrupt files
        raise ValueError(f"image: cannot be decoded ({exc})") from None
    if img.mode not in ("L", "RGB", "RGBA", "LA"):
        arr = np.asarray(img, dtype=np.float64)
        arr = (255 * arr / max(arr.max(), 1)).astype(np.uint8)
        img = Image.fromarray(arr)
    out = io.BytesIO()
    img.save(out, format="PNG")
    return out.getvalue()


def classified_png(occupancy_map) -> bytes:
    """map_server's look: free 254, occupied 0, unknown 205, from OccupancyMap.occupancy (image rows)."""
    occ = np.asarray(occupancy_map.occupancy, dtype=float)
    grey = np.full(occ.shape, 205, np.uint8)
    known = occ >= 0
    grey[known & (occ <= occupancy_map.free_thresh)] = 254
    grey[known & (occ >= occupancy_map.occupied_thresh)] = 0
    out = io.BytesIO()
    Image.fromarray(grey).save(out, format="PNG")
    return out.getvalue()
