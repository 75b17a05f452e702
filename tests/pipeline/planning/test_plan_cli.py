"""``doorkit plan`` and ``doorkit bench-plan`` end to end through the dispatcher."""

import json

import numpy as np

from pipeline.cli import main
from pipeline.io.door_spec import save_door_spec
from pipeline.io.ros_map import save_ros_map
from pipeline.planning.scenarios import door_in_wall_map
from plan_helpers import make_door, start_in_front  # this folder


def _write(tmp_path, boxes=()):
    door = make_door()
    save_door_spec(tmp_path / "door.json", door)
    save_ros_map(door_in_wall_map(door.X_WD, door.width, boxes_D=boxes), tmp_path / "map.yaml")
    return door


def test_plan_prints_the_trajectory_as_json(tmp_path, capsys):
    door = _write(tmp_path)
    x, y, th = start_in_front(door, "+y")
    rc = main(["plan", "--door", str(tmp_path / "door.json"), "--map", str(tmp_path / "map.yaml"),
               "--base-pose", f"{x},{y},{th}", "--face", "+y", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["ok"] is True
    assert out["n_waypoints"] == len(out["waypoints"]) > 10
    w = out["waypoints"][0]
    assert set(w) >= {"t", "phase", "base_xytheta", "M", "a", "X_WE"}
    np.testing.assert_allclose(w["base_xytheta"], [x, y, th], atol=1e-9)


def test_plan_refuses_with_a_reason(tmp_path, capsys):
    door = _write(tmp_path, boxes=((0.3, 0.25, 1.2, 0.6),))
    x, y, th = start_in_front(door, "+y")
    rc = main(["plan", "--door", str(tmp_path / "door.json"), "--map", str(tmp_path / "map.yaml"),
               "--base-pose", f"{x},{y},{th}", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and out["ok"] is False and out["reason"]


def test_plan_bad_pose_is_a_usage_error(tmp_path, capsys):
    _write(tmp_path)
    rc = main(["plan", "--door", str(tmp_path / "door.json"), "--base-pose", "1,2", "--json"])
    assert rc == 2 and "--base-pose" in capsys.readouterr().err


def test_bench_plan_reports_both_methods(capsys):
    rc = main(["bench-plan", "--n", "2", "--baseline-n", "1", "--no-validate", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["planner"]["n"] == 2 and out["baseline"]["n"] == 1
    assert 0.0 <= out["planner"]["success_rate"] <= 1.0 and out["planner"]["median_ms"] > 0


def test_face_minus_y_is_accepted_as_written(tmp_path, capsys):
    door = _write(tmp_path)
    x, y, th = start_in_front(door, "+y")
    rc = main(["plan", "--door", str(tmp_path / "door.json"), "--base-pose", f"{x},{y},{th}", "--face", "-y",
               "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and "no handle on face -y" in out["reason"]
