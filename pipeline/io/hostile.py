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

__all__ = ["zip_declaring", "declare_size", "zip_of_zeros", "zip_of_zero_members", "npy_header",
           "npz_member_of_zeros", "npz_of_zeros", "png_declaring", "png_of_zeros", "billion_laughs_yaml",
           "nested_yaml", "map_yaml"]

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


def _deflated_zeros(prefix: bytes, n_bytes: int, block: int) -> tuple[bytes, int]:
    """Raw deflate of ``prefix`` + ``n_bytes`` zeros and its CRC-32. The stream is flushed to a byte boundary
    with its dictionary reset after each ``block`` of zeros, so one block is compressed once and repeated."""
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    parts = [comp.compress(prefix) + comp.flush(zlib.Z_FULL_FLUSH)]
    zeros = bytes(min(block, n_bytes))
    crc = zlib.crc32(prefix)
    full, rest = divmod(n_bytes, len(zeros)) if zeros else (0, 0)
    if full:
        one = comp.compress(zeros) + comp.flush(zlib.Z_FULL_FLUSH)  # the same bytes for every full block
        parts.append(one * full)
        for _ in range(full):
            crc = zlib.crc32(zeros, crc)
    if rest:
        parts.append(comp.compress(zeros[:rest]) + comp.flush(zlib.Z_FULL_FLUSH))
        crc = zlib.crc32(zeros[:rest], crc)
    parts.append(comp.flush())
    return b"".join(parts), crc


def zip_of_zeros(name: str, n_bytes: int, prefix: bytes = b"", block: int = 1 << 24) -> bytes:
    """A zip holding one deflated member ``name`` of ``prefix`` + ``n_bytes`` zeros (under 4 GiB), with honest
    headers and CRC: about 1 kB per MB (4 GB in a few seconds, most of them the CRC)."""
    return zip_of_zero_members([(name, n_bytes, prefix)], block)


def zip_of_zero_members(members: list[tuple[str, int, bytes]], block: int = 1 << 24) -> bytes:
    """A zip of deflated members (name, n_bytes of zeros, prefix), each under 4 GiB, honest headers and CRCs."""
    local_parts, central_parts, offset = [], [], 0
    for name, n_bytes, prefix in members:
        total = len(prefix) + n_bytes
        if not 0 <= total < 0xFFFFFFFF:
            raise ValueError(f"n_bytes: a member must stay under 4 GiB (no zip64 here), got {total}")
        data, crc = _deflated_zeros(prefix, n_bytes, block)
        encoded = name.encode()
        local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, zipfile.ZIP_DEFLATED, 0, 0x21, crc, len(data), total,
                            len(encoded), 0) + encoded
        central_parts.append(struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, zipfile.ZIP_DEFLATED, 0,
                                         0x21, crc, len(data), total, len(encoded), 0, 0, 0, 0, 0o644 << 16, offset)
                             + encoded)
        local_parts += [local, data]
        offset += len(local) + len(data)
    central = b"".join(central_parts)
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), len(central), offset, 0)
    return b"".join(local_parts) + central + end


def npy_header(shape: tuple[int, ...], dtype: str = "|u1") -> bytes:
    """The .npy header of an array of ``shape`` (the data not included)."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": dtype, "fortran_order": False, "shape": tuple(shape)})
    return out.getvalue()


def npz_member_of_zeros(name: str, shape: tuple[int, ...], dtype: str = "|u1") -> bytes:
    """An .npz holding one member ``name``.npy of zeros with ``shape``: honest headers, a few kB per GB."""
    return npz_of_zeros({name: (shape, dtype)})


def npz_of_zeros(arrays: dict[str, tuple[tuple[int, ...], str]], **small: np.ndarray) -> bytes:
    """An .npz of zero arrays ``{name: (shape, dtype)}`` (a few kB per GB) plus ``small`` arrays as given."""
    members = []
    for name, (shape, dtype) in arrays.items():
        n_bytes = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        members.append((f"{name}.npy", n_bytes, npy_header(shape, dtype)))
    for name, value in small.items():
        out = io.BytesIO()
        np.lib.format.write_array(out, np.asarray(value), allow_pickle=False)
        members.append((f"{name}.npy", 0, out.getvalue()))
    return zip_of_zero_members(members)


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
