"""Plans, doors and robots refuse nonsense with a 422 naming the field (issue 25: a swing step of 1e-5 or 0,
a speed fraction of 0, a negative opening angle, poses kilometres away, non-finite numbers), and a plan past
the service's plan time limit is stored refused with the reason while a normal plan beside it is built."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from api_helpers import office_map_files

OFFICE = Path(__file__).resolve().parents[2] / "maps" / "office"
BASE = [1.975, 4.5, 1.5708]
# legal settings (each within its range) at their finest, every strategy failing late: ≈ 100 s unbounded
SLOW = {"swing_step_rad": 0.0087, "turn_step_rad": 0.0087, "collision_step_rad": 0.01, "collision_step_m": 0.005,
        "cartesian_step_m": 0.002, "max_joint_jump_rad": 0.05, "max_step_halvings": 5, "opening_angle_rad": 3.14,
        "stop_when_passable": False}


def _office_door(client) -> dict:
    m = client.post("/api/maps", files=office_map_files())
    assert m.status_code == 201, m.text
    spec = json.loads((OFFICE / "doors" / "office-n1.json").read_text())
    door = client.post("/api/doors", json={"map_id": m.json()["id"], "spec": spec})
    assert door.status_code == 201, door.text
    return door.json()


def _refused(r, field: str) -> dict:
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == field and body["detail"].startswith(f"{field}: "), body
    return body


@pytest.mark.parametrize("config, field", [
    ({"swing_step_rad": 1e-5}, "config.swing_step_rad"), ({"swing_step_rad": 0}, "config.swing_step_rad"),
    ({"speed_fraction": 0}, "config.speed_fraction"), ({"opening_angle_rad": -1}, "config.opening_angle_rad"),
    ({"opening_angle_rad": 3.2}, "config.opening_angle_rad"), ({"turn_step_rad": 0}, "config.turn_step_rad"),
    ({"max_step_halvings": 1000}, "config.max_step_halvings"), ({"wall_influence_m": 0}, "config.wall_influence_m"),
    ({"swing_step_rad": "0.05"}, "config.swing_step_rad"), ({"warm_start": 1}, "config.warm_start"),
    ({"yaw_follow_options": [2.0]}, "config.yaw_follow_options.0"), ({"time_limit_s": 1e6}, "config.time_limit_s"),
    ({"prefer_candidate": 1}, "config.prefer_candidate"), ({"accel_fraction": 1e-6}, "config.accel_fraction"),
])
def test_a_plan_setting_outside_its_range_is_a_422_naming_it(client, config, field):
    door = _office_door(client)
    _refused(client.post(f"/api/doors/{door['id']}/plans", json={"base_start_xytheta": BASE, "config": config}),
             field)
    assert client.get("/api/plans").json() == []  # nothing planned, nothing stored


def test_plan_settings_within_their_ranges_plan_and_are_stored_as_sent(client):
    door = _office_door(client)
    config = {"swing_step_rad": 0.06, "speed_fraction": 0.5, "yaw_follow_options": [1.0, 0.0],
              "base_offsets_m": [[0.0, 0.0], [0.0, 0.15]], "swing_whole_body": None, "pre_grasp_distance_m": None}
    r = client.post(f"/api/doors/{door['id']}/plans", json={"base_start_xytheta": BASE, "config": config})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["status"] == "ok", plan["reason"]
    assert plan["request"]["config"] == config


@pytest.mark.parametrize("start, field", [
    ([1e308, 4.5, 0.0], "base_start_xytheta.0"), ([1.975, -1e308, 0.0], "base_start_xytheta.1"),
    ([1.975, 4.5, 1e308], "base_start_xytheta.2"), ([1.975, 4.5, 10.0], "base_start_xytheta"),
    ([80.0, 4.5, 0.0], "base_start_xytheta"),
])
def test_a_base_start_off_the_map_is_a_422_naming_it(client, start, field):
    door = _office_door(client)
    _refused(client.post(f"/api/doors/{door['id']}/plans", json={"base_start_xytheta": start}), field)


def test_a_non_finite_start_or_joint_is_a_422_naming_it(client):
    door = _office_door(client)
    body = json.dumps({"base_start_xytheta": [1.975, float("nan"), 0.0]})  # NaN: JSON as Python writes it
    _refused(client.post(f"/api/doors/{door['id']}/plans", content=body,
                         headers={"content-type": "application/json"}), "base_start_xytheta.1")
    _refused(client.post(f"/api/doors/{door['id']}/plans", json={"base_start_xytheta": BASE, "q_start": [1e308] * 7}),
             "q_start.0")


def test_a_door_kilometres_away_lying_down_or_skewed_is_a_422_naming_X_WD(client):
    door = _office_door(client)
    spec = json.loads((OFFICE / "doors" / "office-n1.json").read_text())
    far = [[1, 0, 0, 1e308], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    lying = [[1, 0, 0, 2], [0, 0, -1, 5], [0, 1, 0, 0], [0, 0, 0, 1]]
    skewed = [[2, 0, 0, 2], [0, 1, 0, 5], [0, 0, 1, 0], [0, 0, 0, 1]]
    for X_WD in (far, lying, skewed):
        _refused(client.post("/api/doors", json={"spec": {**spec, "X_WD": X_WD}}), "spec.X_WD")
        _refused(client.patch(f"/api/doors/{door['id']}", json={"spec": {**spec, "X_WD": X_WD}, "version": 1}),
                 "spec.X_WD")
    assert client.get(f"/api/doors/{door['id']}").json()["version"] == 1  # nothing written


def test_a_robot_pose_kilometres_away_is_a_422_naming_it(client):
    far = [[1, 0, 0, 1e308], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    _refused(client.post("/api/robots", json={"name": "r", "M": far}), "M")
    mount = {"parent_frame": "camera_link", "X_PC": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 100.0], [0, 0, 0, 1]]}
    _refused(client.post("/api/robots", json={"name": "r", "camera_mount": mount}), "camera_mount.X_PC")
    _refused(client.post("/api/robots", json={"name": "r", "a": [0.0] * 6 + [1e308]}), "a.6")
    robot = client.post("/api/robots", json={"name": "r"}).json()
    _refused(client.patch(f"/api/robots/{robot['id']}", json={"M": far, "version": robot["version"]}), "M")


def test_a_plan_past_the_time_limit_is_refused_and_one_beside_it_is_built(make_client):
    """The real planner processes, a 3 s limit: the slow plan is stored refused with the reason, and a
    normal plan sent while it runs is answered first (its own planner process), status ok."""
    client = make_client(plan_processes=2, plan_time_limit_s=3.0)  # a normal plan: ≈ 0.5 s
    door = _office_door(client)
    url = f"/api/doors/{door['id']}/plans"
    client.app.state.services.plans.wait_ready()
    warm = [threading.Thread(target=client.post, args=(url,), kwargs={"json": {"base_start_xytheta": BASE}})
            for _ in range(2)]  # both planner processes build the robot model once
    for t in warm:
        t.start()
    for t in warm:
        t.join(timeout=120)
    answers: dict[str, object] = {}
    order: list[str] = []

    def post(name: str, config: dict) -> None:
        answers[name] = client.post(url, json={"base_start_xytheta": BASE, "config": config})
        order.append(name)

    slow = threading.Thread(target=post, args=("slow", SLOW))
    slow.start()
    deadline = time.monotonic() + 30
    while client.app.state.services.plans.free_planners() > 1 and time.monotonic() < deadline:
        time.sleep(0.02)  # the slow plan holds a planner process
    post("normal", {})
    slow.join(timeout=120)
    assert order == ["normal", "slow"]
    normal, refused = answers["normal"].json(), answers["slow"].json()
    assert answers["normal"].status_code == 201 and normal["status"] == "ok", normal["reason"]
    assert answers["slow"].status_code == 201 and refused["status"] == "refused"
    assert refused["reason"].startswith("time limit: planning stopped after 3 s"), refused["reason"]
    assert refused["n_waypoints"] == 0 and client.get(f"/api/plans/{refused['id']}").json()["status"] == "refused"


def test_the_api_docs_list_every_plan_setting_with_its_range():
    from pipeline.planning import plan_bounds

    text = (Path(__file__).resolve().parents[2] / "docs" / "api.md").read_text()
    for name in plan_bounds.USER_SETTINGS:
        if name in plan_bounds.SCALAR_BOUNDS:
            low, high, unit, _ = plan_bounds.SCALAR_BOUNDS[name]
            assert f"| `{name}` | {plan_bounds.range_text(low, high, unit)}" in text, name
        elif name in plan_bounds.TUPLE_BOUNDS:
            low, high, unit, least, most = plan_bounds.TUPLE_BOUNDS[name]
            assert f"| `{name}` | {least}–{most} " in text and plan_bounds.range_text(low, high, unit) in text, name
        else:
            assert f"`{name}`" in text, name
