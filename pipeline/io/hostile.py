"""Hostile files built cheaply, to check the bounds of pipeline.io's readers: files that declare huge sizes in a
few bytes, or inflate far past their own size. The regression tests use small versions (the limits turned
down, or only a header that lies); ``python -m app.attack`` sends full-size ones to a live server.

Everything here is pure bytes; nothing is read or sent.
"""

from __future__ import annotations

import io
import struct
import zipfile
import zlib

import numpy as np

__all__ = ["zip_declaring", "declare_size", "zip_of_zeros", "npy_header", "npz_member_of_zeros", "png_declaring", "png_of_zeros",
           "billion_laughs_yaml", "nested_yaml", "map_yaml"]

_CD_SIGNATURE = b"PK\x01\x02"
_LOCAL_SIGNATURE = b"PK\x03\x04"


def zip_declaring(members: dict[str, bytes], declared: dict[str, int]) -> bytes:
    """A deflated zip of ``members`` whose headers declare ``declared[name]`` uncompressed bytes instead of
    the truth (a 4 GB claim in a few bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    data = buf.getvalue()
    for name, size in declared.items():
        data = declare_size(data, name, size)
    return data


def declare_size(zip_bytes: bytes, name: str, size: int) -> bytes:
    """``zip_bytes`` with member ``name``'s uncompressed size (< 4 GiB) rewritten to ``size`` in its central
    directory entry (what zipfile reads) and its local header."""
    if not 0 <= size < 0xFFFFFFFF:
        raise ValueError(f"size: must fit the 32-bit size field (< 4 GiB), got {size}")
    raw = bytearray(zip_bytes)
    encoded = name.encode()
    for signature, size_offset, name_offset in ((_CD_SIGNATURE, 24, 46), (_LOCAL_SIGNATURE, 22, 30)):
        at = raw.find(signature)
        while at >= 0 and raw[at + name_offset: at + name_offset + len(encoded)] != encoded:
            at = raw.find(signature, at + 4)
        if at < 0:
            raise ValueError(f"name: no member {name!r} in the archive")
        raw[at + size_offset: at + size_offset + 4] = struct.pack("<I", size)
    return bytes(raw)


def zip_of_zeros(name: str, n_bytes: int, chunk: int = 1 << 24, prefix: bytes = b"") -> bytes:
    """A deflated zip member of ``prefix`` + ``n_bytes`` zeros, streamed (about 1 kB per MB; zip64 above
    4 GiB). The archive is honest: its headers declare the true size."""
    buf = io.BytesIO()
    zero = bytes(min(chunk, max(n_bytes, 1)))
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        with zf.open(name, "w", force_zip64=n_bytes > 0xFFFF0000) as f:
            f.write(prefix)
            left = n_bytes
            while left > 0:
                f.write(zero[: min(left, len(zero))])
                left -= len(zero)
    return buf.getvalue()


def npy_header(shape: tuple[int, ...], dtype: str = "|u1") -> bytes:
    """The .npy header of an array of ``shape`` (the data not included)."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": dtype, "fortran_order": False, "shape": tuple(shape)})
    return out.getvalue()


def npz_member_of_zeros(name: str, shape: tuple[int, ...], dtype: str = "|u1") -> bytes:
    """An .npz holding one member ``name``.npy of zeros with ``shape``: honest headers, a few kB per GB."""
    n_bytes = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    return zip_of_zeros(f"{name}.npy", n_bytes, prefix=npy_header(shape, dtype))


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_declaring(width: int, height: int, bit_depth: int = 8, color_type: int = 0, rows: int = 1) -> bytes:
    """A PNG whose header declares width x height but whose data holds only ``rows`` rows: a header that
    lies, for checks that must refuse before decoding. color_type 0 = grey, 2 = RGB."""
    channels = {0: 1, 2: 3}[color_type]
    row = b"\x00" + bytes(width * channels * bit_depth // 8)
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(row * rows, 9))
            + _chunk(b"IEND", b""))


def png_of_zeros(width: int, height: int, bit_depth: int = 8, color_type: int = 0) -> bytes:
    """A complete, valid PNG of width x height zeros, compressed in streamed rows (12000 x 12000 grey: 144 MB
    of pixels in about 140 kB)."""
    channels = {0: 1, 2: 3}[color_type]
    row = b"\x00" + bytes(width * channels * bit_depth // 8)
    comp = zlib.compressobj(9)
    block = row * max(1, (1 << 22) // len(row))
    rows_per_block = len(block) // len(row)
    parts, left = [], height
    while left > 0:
        n = min(left, rows_per_block)
        parts.append(comp.compress(block[: n * len(row)]))
        left -= n
    parts.append(comp.flush())
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", b"".join(parts)) + _chunk(b"IEND", b"")


def map_yaml(image: str = "map.pgm", **extra) -> str:
    """A valid map_server YAML naming ``image``; ``extra`` lines replace or add fields (raw YAML values)."""
    fields = {"image": image, "resolution": "0.05", "origin": "[0.0, 0.0, 0.0]", "negate": "0",
              "occupied_thresh": "0.65", "free_thresh": "0.196", **extra}
    return "".join(f"{k}: {v}\n" for k, v in fields.items())


def billion_laughs_yaml(levels: int = 9, fan_out: int = 10, field: str = "origin") -> str:
    """The classic alias chain: ``levels`` anchors each a list of ``fan_out`` aliases of the one before, so the
    last stands for fan_out**levels leaves in a few hundred bytes; ``field`` refers to it."""
    lines = ['a0: &a0 ["lol"]']
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * fan_out) + "]")
    lines += ["image: map.pgm", "resolution: 0.05", f"{field}: *a{levels}"]
    return "\n".join(lines) + "\n"


def nested_yaml(depth: int) -> str:
    """``origin`` as a flow list nested ``depth`` deep (a stack-depth probe for the YAML composer)."""
    return "image: map.pgm\nresolution: 0.05\norigin: " + "[" * depth + "]" * depth + "\n"
