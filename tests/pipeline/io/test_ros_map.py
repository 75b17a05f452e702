"""ROS map_server maps: file round trips, pixel semantics, coordinates, walls."""

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.io.door_spec import load_door_spec

from pipeline.io.ros_map import (
    OccupancyMap,
    Wall,
    load_ros_map,
    load_walls,
    parse_walls,
    rasterise_walls,
    save_ros_map,
    save_walls,
)


def _random_trinary(rng, shape=(37, 53)):
    occupancy = rng.choice([0.0, 1.0, -1.0], size=shape, p=[0.6, 0.3, 0.1])
    return OccupancyMap(occupancy=occupancy, resolution_m=0.05, origin_xyyaw=np.array([-1.25, 2.5, 0.0]))


def _write_map(tmp_path, pixels, **fields):
    Image.fromarray(pixels).save(tmp_path / "m.png")
    header = {"image": "m.png", "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "occupied_thresh": 0.65,
              "free_thresh": 0.196, "negate": 0, **fields}
    (tmp_path / "m.yaml").write_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in header.items()))
    return tmp_path / "m.yaml"


@pytest.mark.parametrize("image_format", ["pgm", "png"])
def test_trinary_round_trip_keeps_every_cell(tmp_path, image_format):
    m = _random_trinary(np.random.default_rng(0))
    image_path = save_ros_map(m, tmp_path / "office.yaml", image_format=image_format)
    assert image_path.suffix == "." + image_format
    back = load_ros_map(tmp_path / "office.yaml")
    np.testing.assert_array_equal(back.occupancy, m.occupancy)
    assert back.resolution_m == m.resolution_m
    np.testing.assert_allclose(back.origin_xyyaw, m.origin_xyyaw)
    assert (back.occupied_thresh, back.free_thresh, back.negate, back.mode) == (0.65, 0.196, False, "trinary")
    assert back.image_path == str(image_path)


def test_pgm_is_binary_p5_with_map_saver_orientation(tmp_path):
    occupancy = np.zeros((4, 6))
    occupancy[0, 0] = 1.0  # top-left of the image = max y, min x
    save_ros_map(OccupancyMap(occupancy, 0.5, np.zeros(3)), tmp_path / "m.yaml")
    raw = (tmp_path / "m.pgm").read_bytes()
    assert raw.startswith(b"P5")
    pixels = np.asarray(Image.open(tmp_path / "m.pgm"))
    assert pixels.shape == (4, 6) and pixels[0, 0] == 0 and pixels[3, 5] == 255


@pytest.mark.parametrize("negate", [False, True])
def test_round_trip_with_negate_and_custom_thresholds(tmp_path, negate):
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 1, size=(20, 30))
    m = OccupancyMap(occupancy=p, resolution_m=0.025, origin_xyyaw=np.array([1.0, -2.0, 0.3]),
                     occupied_thresh=0.7, free_thresh=0.3, negate=negate, mode="scale")
    save_ros_map(m, tmp_path / "s.yaml", image_format="pgm")
    back = load_ros_map(tmp_path / "s.yaml")
    assert back.negate is negate and back.mode == "scale"
    np.testing.assert_allclose(back.occupancy, p, atol=1 / 255)
    np.testing.assert_array_equal(back.occupied_mask(), m.occupied_mask())
    np.testing.assert_array_equal(back.free_mask(), m.free_mask())


def test_scale_unknown_needs_alpha_png(tmp_path):
    occupancy = np.array([[0.0, 0.5, -1.0], [1.0, 0.4, 0.0]])
    m = OccupancyMap(occupancy, 0.05, np.zeros(3), mode="scale")
    with pytest.raises(ValueError, match="image_format"):
        save_ros_map(m, tmp_path / "a.yaml", image_format="pgm")
    save_ros_map(m, tmp_path / "a.yaml", image_format="png")
    assert Image.open(tmp_path / "a.png").mode == "LA"
    back = load_ros_map(tmp_path / "a.yaml")
    assert back.occupancy[0, 2] == -1.0
    np.testing.assert_allclose(back.occupancy[back.occupancy >= 0], occupancy[occupancy >= 0], atol=1 / 255)


def test_raw_mode_round_trip(tmp_path):
    occupancy = np.array([[0.0, 0.37, 1.0, -1.0]])
    m = OccupancyMap(occupancy, 0.05, np.zeros(3), mode="raw")
    save_ros_map(m, tmp_path / "r.yaml", image_format="png")
    assert np.asarray(Image.open(tmp_path / "r.png")).tolist() == [[0, 37, 100, 255]]
    np.testing.assert_allclose(load_ros_map(tmp_path / "r.yaml").occupancy, occupancy)


def test_map_server_pixel_semantics(tmp_path):
    # p = (255 - v) / 255: 0 -> 1.0 occupied, 254 -> free, 205 -> p = 0.196..., between -> unknown.
    pixels = np.array([[0, 89, 90, 200, 205, 206, 254]], dtype=np.uint8)
    p = (255.0 - pixels[0]) / 255.0
    back = load_ros_map(_write_map(tmp_path, pixels))
    expected = np.where(p > 0.65, p, np.where(p < 0.196, p, -1.0))
    np.testing.assert_allclose(back.occupancy[0], expected)
    assert back.occupied_mask()[0].tolist() == [True, True, False, False, False, False, False]
    assert back.free_mask()[0].tolist() == [False, False, False, False, False, True, True]


def test_negate_flips_the_meaning_of_pixels(tmp_path):
    pixels = np.array([[0, 255, 128]], dtype=np.uint8)
    back = load_ros_map(_write_map(tmp_path, pixels, negate=1))
    assert back.occupied_mask()[0].tolist() == [False, True, False]
    assert back.free_mask()[0].tolist() == [True, False, False]
    assert back.unknown_mask()[0].tolist() == [False, False, True]


def test_rgb_image_uses_the_channel_mean(tmp_path):
    pixels = np.zeros((1, 2, 3), dtype=np.uint8)
    pixels[0, 1] = [255, 255, 0]  # mean 170 -> p = 0.333: unknown under trinary
    back = load_ros_map(_write_map(tmp_path, pixels))
    assert back.occupancy[0, 0] == 1.0 and back.occupancy[0, 1] == -1.0


def test_world_grid_round_trip_with_yaw():
    rng = np.random.default_rng(2)
    m = OccupancyMap(np.zeros((80, 120)), 0.05, np.array([-3.0, 1.5, 0.4]))
    rc = np.column_stack([rng.integers(0, 80, 500), rng.integers(0, 120, 500)])
    np.testing.assert_array_equal(m.world_to_grid(m.grid_to_world(rc)), rc)
    # Any point in a cell maps to that cell: jitter the centre within +-0.49 cells in the grid frame.
    jitter_G = rng.uniform(-0.49, 0.49, size=(500, 2)) * 0.05
    c, s = np.cos(0.4), np.sin(0.4)
    jitter_W = jitter_G @ np.array([[c, -s], [s, c]]).T
    np.testing.assert_array_equal(m.world_to_grid(m.grid_to_world(rc) + jitter_W), rc)


def test_grid_orientation_row_zero_is_max_y():
    m = OccupancyMap(np.zeros((10, 20)), 0.1, np.array([1.0, 2.0, 0.0]))
    np.testing.assert_allclose(m.grid_to_world([[9, 0]]), [[1.05, 2.05]])  # bottom-left cell
    np.testing.assert_allclose(m.grid_to_world([[0, 19]]), [[2.95, 2.95]])  # top-right cell
    rc = m.world_to_grid([[0.9, 2.5], [1.5, 3.2]])
    assert not m.in_bounds(rc).any()


def test_occupied_points_are_cell_centres():
    occupancy = np.zeros((5, 5))
    occupancy[1, 3] = 1.0
    m = OccupancyMap(occupancy, 0.2, np.array([0.0, 0.0, 0.0]))
    np.testing.assert_allclose(m.occupied_points_W(), [[0.7, 0.7]])
    assert m.is_occupied_W([[0.7, 0.7], [0.1, 0.1], [5.0, 5.0]]).tolist() == [True, False, True]


def test_rasterise_walls_marks_cells_within_half_thickness(tmp_path):
    walls = (Wall("south", np.array([[0.5, 1.0], [3.5, 1.0]]), thickness_m=0.2),
             Wall("room", np.array([[1.0, 2.0], [2.0, 2.0], [2.0, 3.0], [1.0, 3.0]]), thickness_m=0.1, closed=True))
    m = rasterise_walls(walls, 0.05, np.array([0.0, 0.0, 0.0]), (4.0, 4.0))
    assert m.occupancy.shape == (80, 80)
    # Reference: distance from every cell centre to a 1 mm dense sampling of the polylines.
    samples, half = [], []
    for wall in walls:
        for a, b in wall.segments_W():
            t = np.linspace(0.0, 1.0, int(np.linalg.norm(b - a) / 0.001) + 2)[:, None]
            samples.append(a + t * (b - a))
            half.append(np.full(len(t), wall.thickness_m / 2))
    samples, half = np.vstack(samples), np.concatenate(half)
    rows, cols = np.mgrid[0:80, 0:80]
    centres = m.grid_to_world(np.column_stack([rows.ravel(), cols.ravel()]))
    excess = np.min(np.linalg.norm(centres[:, None, :] - samples[None, ::7, :], axis=2) - half[None, ::7], axis=1)
    occupied = m.occupied_mask().ravel()
    clear = np.abs(excess) > 0.005  # skip centres on the boundary, where sampling decides
    np.testing.assert_array_equal(occupied[clear], excess[clear] <= 0)
    assert m.is_occupied_W([[2.0, 1.0], [1.5, 2.0], [1.0, 2.5], [1.5, 2.5], [0.2, 1.0]]).tolist() == [
        True, True, True, False, False]
    # 0.2 m thick at 5 cm: 4 rows of cells along the south wall.
    col = m.world_to_grid([[3.0, 1.0]])[0, 1]
    assert m.occupied_mask()[:, col].sum() == 4


def test_walls_json_round_trip_and_validation(tmp_path):
    walls = (Wall("a", np.array([[0.0, 0.0], [1.0, 0.5]]), 0.15), Wall("b", np.array([[0, 0], [0, 1], [1, 1.0]]), 0.1, True))
    save_walls(walls, tmp_path / "walls.json")
    back = load_walls(tmp_path / "walls.json")
    assert [w.name for w in back] == ["a", "b"] and back[1].closed and back[0].thickness_m == 0.15
    np.testing.assert_allclose(back[1].points_W, walls[1].points_W)
    assert back[1].segments_W().shape == (3, 2, 2)
    with pytest.raises(ValueError, match=r"walls\[0\].points"):
        parse_walls({"walls": [{"name": "x", "points": [[0, 0]]}]})
    with pytest.raises(ValueError, match=r"walls\[1\].name"):
        parse_walls([{"name": "x", "points": [[0, 0], [1, 1]]}, {"name": "x", "points": [[0, 0], [1, 1]]}])
    with pytest.raises(ValueError, match=r"walls\[0\].thickness"):
        parse_walls([{"name": "x", "points": [[0, 0], [1, 1]], "thickness": -1}])


@pytest.mark.parametrize(
    "fields, message",
    [({"resolution": -0.05}, "resolution"), ({"origin": [0, 0]}, "origin"), ({"mode": "fancy"}, "mode"),
     ({"occupied_thresh": 1.5}, "occupied_thresh"), ({"free_thresh": 0.9}, "free_thresh"),
     ({"negate": 3}, "negate"), ({"image": "missing.png"}, "image")],
)
def test_bad_yaml_fields_raise_naming_the_field(tmp_path, fields, message):
    path = _write_map(tmp_path, np.zeros((2, 2), dtype=np.uint8), **fields)
    with pytest.raises(ValueError, match=message):
        load_ros_map(path)


def test_bad_map_objects_raise_naming_the_field():
    with pytest.raises(ValueError, match="occupancy"):
        OccupancyMap(np.full((2, 2), 2.0), 0.05, np.zeros(3))
    with pytest.raises(ValueError, match="resolution_m"):
        OccupancyMap(np.zeros((2, 2)), 0.0, np.zeros(3))
    with pytest.raises(ValueError, match="origin_xyyaw"):
        OccupancyMap(np.zeros((2, 2)), 0.05, np.zeros(2))
    with pytest.raises(ValueError, match="p_W"):
        OccupancyMap(np.zeros((2, 2)), 0.05, np.zeros(3)).world_to_grid(np.zeros((3, 3)))


def test_filled_wall_occupies_its_interior():
    cabinet = Wall("cabinet", np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 1.5], [1.0, 1.5]]), 0.05, closed=True, filled=True)
    m = rasterise_walls([cabinet], 0.05, np.zeros(3), (3.0, 3.0))
    assert m.is_occupied_W([[1.5, 1.25], [1.1, 1.4], [2.5, 1.25], [1.5, 1.7]]).tolist() == [True, True, False, False]
    with pytest.raises(ValueError, match=r"walls\[0\].filled"):
        parse_walls([{"name": "x", "points": [[0, 0], [1, 1]], "filled": True}])


# -- the committed sample map --------------------------------------------------------------------
MAPS = Path(__file__).resolve().parents[3] / "maps" / "office"


def test_sample_office_map_matches_its_walls_and_script():
    m = load_ros_map(MAPS / "office.yaml")
    assert m.resolution_m == 0.05 and m.mode == "trinary"
    width_m, height_m = m.size_m
    assert width_m >= 15.0 and height_m >= 10.0
    walls = load_walls(MAPS / "walls.json")
    rebuilt = rasterise_walls(walls, m.resolution_m, m.origin_xyyaw, m.size_m)
    np.testing.assert_array_equal(rebuilt.occupied_mask(), m.occupied_mask())
    assert 0.03 < m.occupied_mask().mean() < 0.3 and m.unknown_mask().any()


def test_sample_doors_sit_in_wall_openings_and_cover_the_contract():
    m = load_ros_map(MAPS / "office.yaml")
    doors = [load_door_spec(p) for p in sorted((MAPS / "doors").glob("*.json"))]
    assert len(doors) >= 4
    assert {d.swing for d in doors} == {"cw", "ccw"}
    assert {h.type for d in doors for h in d.handles} == {"lever", "knob", "pull_bar", "push_bar"}
    for d in doors:
        X_WD = d.X_WD
        x_W, p_W = X_WD[:2, 0], X_WD[:2, 3]
        assert abs(X_WD[2, 3]) < 1e-9 and np.allclose(X_WD[:3, 2], [0, 0, 1])
        # The closed leaf lies in free cells; wall right beyond both jambs (within 10 cm).
        along = np.linspace(0.02, d.width - 0.02, 50)
        assert not m.is_occupied_W(p_W + along[:, None] * x_W).any(), d.name
        assert m.is_occupied_W(p_W - 0.08 * x_W)[0], f"{d.name}: no wall behind the hinge"
        assert m.is_occupied_W(p_W + (d.width + 0.08) * x_W)[0], f"{d.name}: no wall beyond the latch"
    # Both hinge placements occur on the corridor walls: leaf +x along and against the wall line.
    directions = {tuple(np.round(d.X_WD[:2, 0]).astype(int)) for d in doors}
    assert {(1, 0), (-1, 0)} <= directions
