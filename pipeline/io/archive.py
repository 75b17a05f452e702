"""Zip archives read with every size bounded before it is spent: a member's declared (header) size is checked
before it is opened, and the bytes it actually inflates to are counted while they are read, in chunks, so a
member that lies about its size is cut at the limit instead of filling memory or disk.

Also ``quote``: how error messages show a client's value (never more than a few hundred characters of it).
"""

from __future__ import annotations

import io
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

__all__ = ["ArchiveLimits", "quote", "shorten", "checked_members", "open_member", "read_member", "extract_zip"]

CHUNK_BYTES = 1 << 20  # what one read inflates at most [bytes]
MAX_QUOTE_CHARS = 200


def quote(value, max_chars: int = MAX_QUOTE_CHARS) -> str:
    """``repr(value)`` cut to ``max_chars`` characters (with how much was left out): an error message never
    echoes a client's megabytes back. Containers are cut before their repr is built whole where numpy can."""
    try:
        import numpy as np

        if isinstance(value, np.ndarray) and value.size > 64:
            return f"<array shape {value.shape} dtype {value.dtype}>"
    except ImportError:  # pragma: no cover - numpy is a dependency
        pass
    text = _bounded_repr(value, max_chars + 1)
    if len(text) <= max_chars:
        return text
    return text[:max_chars] + f"… (cut at {max_chars} characters)"


def shorten(message: str, max_chars: int = 2 * MAX_QUOTE_CHARS + 100) -> str:
    """An error message cut to ``max_chars`` (the last guard where a message may carry a library's echo of
    the input, e.g. numpy's "could not convert string to float: '…'")."""
    return message if len(message) <= max_chars else message[:max_chars] + f"… (cut at {max_chars} characters)"


def _bounded_repr(value, budget: int, depth: int = 0) -> str:
    """repr of nested lists/tuples/dicts built only until ``budget`` characters (a YAML alias chain nests a
    list 9 levels deep with 10**9 leaves: its full repr is gigabytes)."""
    if depth > 20:
        return "…"
    if isinstance(value, (list, tuple)):
        open_, close = ("[", "]") if isinstance(value, list) else ("(", ")")
        parts, used = [], 1
        for item in value:
            if used >= budget:
                parts.append("…")
                break
            part = _bounded_repr(item, budget - used, depth + 1)
            parts.append(part)
            used += len(part) + 2
        return open_ + ", ".join(parts) + close
    if isinstance(value, dict):
        parts, used = [], 1
        for key, item in value.items():
            if used >= budget:
                parts.append("…")
                break
            part = f"{_bounded_repr(key, budget - used, depth + 1)}: {_bounded_repr(item, budget - used, depth + 1)}"
            parts.append(part)
            used += len(part) + 2
        return "{" + ", ".join(parts) + "}"
    if isinstance(value, (str, bytes)) and len(value) > budget:
        return repr(value[:budget])
    return repr(value)


@dataclass(frozen=True)
class ArchiveLimits:
    """Bounds on one zip archive. max_members: entries; max_member_bytes: one member, uncompressed [bytes];
    max_total_bytes: all members together, uncompressed [bytes]."""

    max_members: int = 10_000
    max_member_bytes: int = 256 * 2**20
    max_total_bytes: int = 256 * 2**20

    def __post_init__(self) -> None:
        for name in ("max_members", "max_member_bytes", "max_total_bytes"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)!r}")


def _mb(n_bytes: int) -> str:
    return f"{n_bytes / 2**20:.4g} MB"


def checked_members(zf: zipfile.ZipFile, limits: ArchiveLimits, what: str = "file") -> list[zipfile.ZipInfo]:
    """The archive's members after checking their declared sizes against ``limits`` (nothing inflated yet)."""
    members = zf.infolist()
    if len(members) > limits.max_members:
        raise ValueError(f"{what}: the archive holds {len(members)} members, more than the limit of "
                         f"{limits.max_members}")
    total = 0
    for info in members:
        if info.file_size > limits.max_member_bytes:
            raise ValueError(f"{what}: member {quote(info.filename, 80)} declares {_mb(info.file_size)} "
                             f"uncompressed, more than the limit of {_mb(limits.max_member_bytes)} per member")
        total += info.file_size
        if total > limits.max_total_bytes:
            raise ValueError(f"{what}: the archive's members declare more than {_mb(limits.max_total_bytes)} "
                             f"uncompressed together (the limit)")
    return members


class _CountingReader(io.RawIOBase):
    """A member's stream that refuses to give more than ``max_bytes`` (what its header declared, or less)."""

    def __init__(self, stream: BinaryIO, max_bytes: int, on_over) -> None:
        self._stream, self._left, self._on_over = stream, max_bytes, on_over
        self.n_read = 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        want = min(len(buffer), CHUNK_BYTES)
        data = self._stream.read(want if self._left >= want else self._left + 1)
        if len(data) > self._left:
            self._on_over(self.n_read + len(data))
        buffer[: len(data)] = data
        self._left -= len(data)
        self.n_read += len(data)
        return len(data)


def open_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, max_bytes: int, what: str = "file") -> _CountingReader:
    """A reader of one member that raises ValueError as soon as it inflates past ``max_bytes`` or past its own
    declared size (zipfile stops at the declared size too; this does not rely on it)."""
    limit = min(max_bytes, info.file_size)

    def over(n: int) -> None:
        raise ValueError(f"{what}: member {quote(info.filename, 80)} inflates past "
                         f"{'its declared size' if limit == info.file_size else 'the limit'} of {limit} bytes")

    return _CountingReader(zf.open(info), limit, over)


def read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, max_bytes: int, what: str = "file") -> bytes:
    """One member's bytes, read in chunks and cut at ``max_bytes`` (ValueError past it)."""
    if info.file_size > max_bytes:
        raise ValueError(f"{what}: member {quote(info.filename, 80)} declares {_mb(info.file_size)} uncompressed, "
                         f"more than the limit of {_mb(max_bytes)}")
    reader = open_member(zf, info, max_bytes, what)
    out = bytearray()
    while chunk := reader.read(CHUNK_BYTES):
        out += chunk
    return bytes(out)


def extract_zip(data: bytes, root: Path, limits: ArchiveLimits, what: str = "file") -> int:
    """Unpack a zip held in memory under ``root``, never writing more than ``limits.max_total_bytes`` to disk:
    declared sizes are checked first, the bytes written are counted while each member is copied in chunks.
    Members must stay under ``root`` (no absolute paths, no ``..``). Returns the bytes written."""
    root = Path(root)
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ValueError(f"{what}: not a readable zip archive ({exc})") from None
    written = 0
    with zf:
        members = checked_members(zf, limits, what)
        for info in members:
            parts = PurePosixPath(info.filename.replace("\\", "/")).parts
            if info.filename.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
                raise ValueError(f"{what}: zip member {quote(info.filename, 80)} escapes the archive")
            target = root.joinpath(*parts) if parts else root
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            budget = min(limits.max_member_bytes, limits.max_total_bytes - written)
            try:
                reader = open_member(zf, info, budget, what)
                with open(target, "wb") as out:
                    while chunk := reader.read(CHUNK_BYTES):
                        out.write(chunk)
                written += reader.n_read
            except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError) as exc:
                raise ValueError(f"{what}: zip member {quote(info.filename, 80)} is damaged ({exc})") from None
    return written
