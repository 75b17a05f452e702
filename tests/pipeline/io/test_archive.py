"""Zip members bounded by declared and actual size; error messages quote values short."""

from __future__ import annotations

import io
import zipfile

import pytest

from pipeline.io.hostile import declare_size, zip_declaring, zip_of_zeros
from pipeline.io.archive import ArchiveLimits, extract_zip, open_member, quote, read_member, shorten


def test_quote_cuts_long_values_and_deep_alias_structures():
    assert quote("x" * 10_000).startswith("'xxx") and len(quote("x" * 10_000)) < 260
    leaf = ["lol"]
    for _ in range(9):  # the structure a YAML alias chain builds: 10**9 leaves, shared by reference
        leaf = [leaf] * 10
    text = quote(leaf)
    assert len(text) < 260 and "cut at 200 characters" in text
    assert quote([1.0, 2.0]) == "[1.0, 2.0]"
    assert shorten("x: " + "y" * 10_000).endswith("(cut at 500 characters)") and shorten("x: short") == "x: short"


def test_a_member_declaring_more_than_the_limit_is_refused_before_it_is_opened(tmp_path):
    data = zip_declaring({"bag/metadata.yaml": b"x" * 100}, {"bag/metadata.yaml": 2 * 2**30})  # claims 2 GiB
    with pytest.raises(ValueError, match=r"declares 2048 MB uncompressed, more than the limit of 100 MB"):
        extract_zip(data, tmp_path / "out", ArchiveLimits(max_member_bytes=100 * 2**20, max_total_bytes=100 * 2**20))
    assert not (tmp_path / "out").exists()  # nothing written


def test_members_together_over_the_total_are_refused_by_their_headers(tmp_path):
    data = zip_declaring({"a": b"1", "b": b"2"}, {"a": 60 * 2**20, "b": 60 * 2**20})
    with pytest.raises(ValueError, match="declare more than 100 MB uncompressed together"):
        extract_zip(data, tmp_path, ArchiveLimits(max_member_bytes=100 * 2**20, max_total_bytes=100 * 2**20))
    too_many = io.BytesIO()
    with zipfile.ZipFile(too_many, "w") as zf:
        for i in range(11):
            zf.writestr(f"m{i}", b"")
    with pytest.raises(ValueError, match="11 members, more than the limit of 10"):
        extract_zip(too_many.getvalue(), tmp_path, ArchiveLimits(max_members=10))


def test_a_member_that_inflates_past_its_declared_size_is_cut_there(tmp_path):
    """8 MB of zeros (8 kB deflated) whose headers claim 64 kB: the reader never hands out more than the claim."""
    honest = zip_of_zeros("bag/data.db3", 8 * 2**20)
    lying = declare_size(honest, "bag/data.db3", 64 * 1024)
    with zipfile.ZipFile(io.BytesIO(lying)) as zf:
        info = zf.getinfo("bag/data.db3")
        reader = open_member(zf, info, 10 * 2**20)
        with pytest.raises((ValueError, zipfile.BadZipFile)):
            while reader.read(1 << 16):
                pass
        assert reader.n_read <= 64 * 1024
    with pytest.raises(ValueError, match="damaged|inflates past"):
        extract_zip(lying, tmp_path / "out", ArchiveLimits())
    written = sum(p.stat().st_size for p in (tmp_path / "out").rglob("*") if p.is_file())
    assert written <= 64 * 1024


def test_extract_zip_writes_honest_members_and_refuses_escapes(tmp_path):
    data = zip_of_zeros("bag/data.db3", 3 * 2**20)
    assert extract_zip(data, tmp_path / "ok", ArchiveLimits()) == 3 * 2**20
    assert (tmp_path / "ok" / "bag" / "data.db3").stat().st_size == 3 * 2**20
    with pytest.raises(ValueError, match=r"declares 3 MB uncompressed, more than the limit of 2 MB"):
        extract_zip(data, tmp_path / "small", ArchiveLimits(max_member_bytes=2 * 2**20, max_total_bytes=2 * 2**20))
    for name in ("../evil", "/abs/evil", "a/../../evil"):
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            zf.writestr(name, b"x")
        with pytest.raises(ValueError, match="escapes the archive"):
            extract_zip(buf.getvalue(), tmp_path / "esc", ArchiveLimits())
    assert not (tmp_path / "evil").exists()


def test_read_member_refuses_by_declared_size():
    data = zip_declaring({"color.npy": b"abc"}, {"color.npy": 4_000_000_000})
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        with pytest.raises(ValueError, match="declares 3815 MB"):
            read_member(zf, zf.getinfo("color.npy"), 2**20)
