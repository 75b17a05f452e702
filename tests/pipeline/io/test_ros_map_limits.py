"""Maps read from a client: YAML without aliases, short error messages, images checked by their header
before decoding, and the YAML's image restricted to the uploaded file (issue 25)."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest
from PIL import Image

from pipeline.io.hostile import billion_laughs_yaml, map_yaml, nested_yaml, png_declaring, png_of_zeros
from pipeline.io.ros_map import MapLimits, load_ros_map, parse_map_yaml, ros_map_from_bytes


def _png(values: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(values.astype(np.uint8)).save(out, format="PNG")
    return out.getvalue()


def test_an_uploaded_map_is_read_from_memory():
    values = np.full((20, 30), 254, np.uint8)
    values[5, :] = 0
    m = ros_map_from_bytes(map_yaml("room.png"), _png(values))
    assert m.occupancy.shape == (20, 30) and m.occupied_mask().sum() == 30 and m.image_path == "room.png"


def test_billion_laughs_is_refused_at_the_first_alias_with_a_short_message():
    text = billion_laughs_yaml(levels=9)
    assert len(text) < 600
    with pytest.raises(ValueError, match=r"^yaml: aliases \(\*a0\) are not allowed in a map YAML") as err:
        parse_map_yaml(text)
    assert len(str(err.value)) < 300


def test_a_control_character_is_a_value_error_naming_the_yaml():
    """PyYAML's reader refuses non-printable characters while the loader is built, before parsing (found
    by the API fuzzer: POST /api/maps with \x14 in the YAML raised ReaderError out of the route)."""
    with pytest.raises(ValueError, match=r"^yaml: map YAML is not valid YAML \('unacceptable character #x0014"):
        parse_map_yaml("ima\x14ge: room.png\nresolution: 0.05\norigin: [0, 0, 0]\n")


def test_deep_nesting_is_refused_not_a_recursion_error():
    with pytest.raises(ValueError, match="yaml: collections nested deeper than 8 levels"):
        parse_map_yaml(nested_yaml(1000))
    with pytest.raises(ValueError, match="yaml: collections nested deeper than 8 levels"):
        parse_map_yaml(nested_yaml(200_000), MapLimits(max_yaml_bytes=2**20))


def test_yaml_over_the_size_limit_is_refused_before_parsing():
    with pytest.raises(ValueError, match="larger than the limit of 1024 bytes"):
        parse_map_yaml(map_yaml() + "# " + "x" * 2000 + "\n", MapLimits(max_yaml_bytes=1024))


def test_echoed_values_are_cut_to_a_few_hundred_characters():
    for text in (map_yaml(origin="[" + ", ".join(["1.5"] * 3000) + "]"),
                 map_yaml(mode='"' + "m" * 5000 + '"'),
                 map_yaml(resolution='"' + "r" * 5000 + '"'),
                 map_yaml(negate='"' + "n" * 5000 + '"')):
        with pytest.raises(ValueError) as err:
            parse_map_yaml(text, MapLimits(max_yaml_bytes=2**20))
        assert len(str(err.value)) < 400, str(err.value)[:100]


@pytest.mark.parametrize("image", ["/etc/passwd", "../../etc/passwd", "maps/../x.pgm", "sub/map.pgm",
                                   "C:\\\\windows\\\\map.pgm", ".."])
def test_the_yaml_image_must_be_a_plain_file_name(image):
    with pytest.raises(ValueError, match=r"^yaml.image: must be the plain file name of the uploaded image"):
        ros_map_from_bytes(map_yaml(f'"{image}"'), _png(np.zeros((4, 4))))


def test_no_existence_oracle_for_server_paths(tmp_path):
    """Same answer whether the path names a real image on the server or nothing."""
    real = tmp_path / "real.png"
    real.write_bytes(_png(np.zeros((4, 4))))
    messages = []
    for present in (True, False):
        if not present:
            real.unlink()
        with pytest.raises(ValueError) as err:
            ros_map_from_bytes(map_yaml(str(real)), _png(np.zeros((4, 4))))
        messages.append(str(err.value))
    assert messages[0] == messages[1]


@pytest.mark.parametrize("width, height", [(12000, 12000), (15000, 15000), (70000, 70000)])
def test_image_dimensions_are_checked_from_the_header_before_decoding(width, height):
    """A PNG whose header declares the size but holds one row of data: refused before a pixel is decoded
    (decoding would fail on the missing rows, with another message)."""
    data = png_declaring(width, height)
    assert len(data) < 100_000
    with pytest.raises(ValueError, match=rf"^image: {width}x{height} pixels, more than the limit of 16777216 pixels"):
        ros_map_from_bytes(map_yaml("map.png"), data)


def test_pgm_headers_are_checked_too():
    data = b"P5\n# a comment\n20000 20000\n255\n" + bytes(100)
    with pytest.raises(ValueError, match=r"^image: 20000x20000 pixels, more than the limit"):
        ros_map_from_bytes(map_yaml("map.pgm"), data)


def test_a_valid_huge_png_of_zeros_is_refused_and_a_lower_limit_applies():
    data = png_of_zeros(2000, 2000)  # 4 Mpx of zeros in a few kB
    assert len(data) < 20_000
    with pytest.raises(ValueError, match=r"image: 2000x2000 pixels, more than the limit of 1000000 pixels"):
        ros_map_from_bytes(map_yaml("map.png"), data, MapLimits(max_image_pixels=1_000_000))
    assert ros_map_from_bytes(map_yaml("map.png"), data).occupancy.shape == (2000, 2000)


def test_local_maps_still_take_any_image_path(tmp_path):
    (tmp_path / "img").mkdir()
    (tmp_path / "img" / "m.png").write_bytes(_png(np.full((3, 5), 254)))
    (tmp_path / "m.yaml").write_text(map_yaml("img/m.png"))
    assert load_ros_map(tmp_path / "m.yaml").occupancy.shape == (3, 5)
    (tmp_path / "big.png").write_bytes(png_declaring(15000, 15000))
    (tmp_path / "big.yaml").write_text(map_yaml("big.png"))
    with pytest.raises(ValueError, match="^image: more than 178956970 pixels"):  # PIL's guard, as a ValueError
        load_ros_map(tmp_path / "big.yaml")
