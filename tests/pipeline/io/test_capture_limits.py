"""Capture .npz read with every size checked before it is spent (issue 25: a 3.9 MB .npz inflating to 4 GB)."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest

from pipeline.io.capture import CaptureLimits, capture_from_arrays, load_capture, read_npz_bounded
from pipeline.io.hostile import declare_size, npy_header, npz_member_of_zeros, zip_declaring


def _arrays(seed: int = 0, n: int = 2, h: int = 24, w: int = 32) -> dict:
    rng = np.random.default_rng(seed)
    K = np.array([[30.0, 0, (w - 1) / 2], [0, 30.0, (h - 1) / 2], [0, 0, 1]])
    return {"color": rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8),
            "depth": rng.integers(300, 3000, (n, h, w), dtype=np.uint16), "K": K, "depth_scale": np.float64(0.001),
            "X_WC": np.tile(np.eye(4), (n, 1, 1)), "timestamp": np.arange(n, dtype=float)}


def _npz(compressed: bool = True, **arrays) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


@pytest.mark.parametrize("compressed", [True, False])
def test_bounded_read_gives_what_np_load_gives(compressed):
    arrays = _arrays(1)
    arrays["a_fortran"] = np.asfortranarray(np.arange(24.0).reshape(2, 3, 4))
    got = read_npz_bounded(_npz(compressed, **arrays), CaptureLimits())
    assert set(got) == set(arrays)
    for name, value in arrays.items():
        assert got[name].dtype == value.dtype and np.array_equal(got[name], value)
    cap = load_capture(_npz(compressed, **_arrays(2)), CaptureLimits())
    assert cap.n_frames == 2 and cap.depth_scale == 0.001


def test_a_member_declaring_4_gb_is_refused_before_inflating():
    """The issue's 3.9 MB .npz: here 300 bytes whose color.npy header claims 4 GB."""
    data = zip_declaring({"color.npy": npy_header((1, 10, 10, 3)) + bytes(300)}, {"color.npy": 4_000_000_000})
    with pytest.raises(ValueError, match=r"^capture: member 'color.npy' declares 3815 MB uncompressed, more than "
                                         r"the limit of 256 MB"):
        read_npz_bounded(data, CaptureLimits())


def test_an_honest_member_over_the_limit_is_refused_by_its_header():
    """2 MB of zeros deflated to a few kB, the limit at 1 MB: refused from the zip header, nothing inflated."""
    data = npz_member_of_zeros("color", (2, 512, 1024, 3))
    assert len(data) < 20_000
    with pytest.raises(ValueError, match=r"declares 3 MB uncompressed, more than the limit of 1 MB"):
        read_npz_bounded(data, CaptureLimits(max_decompressed_bytes=2**20))


def test_members_together_over_the_limit_are_refused():
    data = zip_declaring({"color.npy": b"x", "depth.npy": b"y"}, {"color.npy": 200 * 2**20, "depth.npy": 200 * 2**20})
    with pytest.raises(ValueError, match="declare more than 256 MB uncompressed together"):
        read_npz_bounded(data, CaptureLimits())


def test_a_member_lying_small_is_cut_at_its_claim():
    """4 MB of zeros whose headers claim 1 kB: the read stops at the claim and the member is refused."""
    data = declare_size(npz_member_of_zeros("depth", (2, 1024, 1024), "<u2"), "depth.npy", 1024)
    with pytest.raises(ValueError, match="depth"):
        read_npz_bounded(data, CaptureLimits())


@pytest.mark.parametrize("name, shape, match", [
    ("color", (100_000, 720, 1280, 3), r"color: 100000 frames, more than the limit of 300"),
    ("color", (15000, 15000, 3), r"color: 15000x15000 pixels per frame, more than the limit of 8294400"),
    ("depth", (1, 20000, 20000), r"depth: 20000x20000 pixels"),
    ("X_WC", (10**6, 4, 4), r"X_WC: 1000000 frames"),
])
def test_frame_and_pixel_counts_are_checked_from_the_npy_header_before_allocating(name, shape, match):
    """The header declares the huge shape; the member holds 64 bytes of data: refused before np.empty."""
    data = zip_declaring({f"{name}.npy": npy_header(shape, "<u2" if name == "depth" else "|u1") + bytes(64)}, {})
    with pytest.raises(ValueError, match=match):
        read_npz_bounded(data, CaptureLimits())


def test_a_header_that_disagrees_with_its_data_is_refused():
    data = zip_declaring({"color.npy": npy_header((1, 4, 4, 3)) + bytes(10)}, {})
    with pytest.raises(ValueError, match=r"color: the .npy header declares 48 bytes of data, the member holds 10"):
        read_npz_bounded(data, CaptureLimits())


def test_object_arrays_are_never_unpickled():
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("K.npy", npy_header((1,), "|O") + b"\x80\x04N.")  # a pickle of None
    with pytest.raises(ValueError, match=r"K: dtype 'object' is not a number type"):
        read_npz_bounded(buf.getvalue(), CaptureLimits())


def test_too_many_members_are_refused():
    arrays = {f"x{i}": np.zeros(1) for i in range(5)}
    with pytest.raises(ValueError, match="5 members, more than the limit of 4"):
        read_npz_bounded(_npz(**arrays), CaptureLimits(max_members=4))


def test_capture_from_arrays_applies_frame_and_pixel_limits():
    with pytest.raises(ValueError, match="color: 2 frames, more than the limit of 1"):
        capture_from_arrays(_arrays(), CaptureLimits(max_frames=1))
    with pytest.raises(ValueError, match="color: 32x24 pixels per frame, more than the limit of 100"):
        capture_from_arrays(_arrays(), CaptureLimits(max_pixels=100))


@pytest.mark.parametrize("scale", [1e308, 1.0, 0.5, 1e-9])
def test_physically_impossible_depth_scales_are_refused(scale):
    arrays = {**_arrays(), "depth_scale": np.float64(scale)}
    with pytest.raises(ValueError, match=r"^depth_scale: .* is no depth sensor's"):
        capture_from_arrays(arrays)


@pytest.mark.parametrize("scale", [0.001, 0.0002, 0.00025, 1e-4])
def test_real_sensor_depth_scales_are_accepted(scale):
    assert capture_from_arrays({**_arrays(), "depth_scale": np.float64(scale)}).depth_scale == scale


def test_limits_are_checked_themselves():
    with pytest.raises(ValueError, match="max_frames"):
        CaptureLimits(max_frames=0)
