"""Live replanning with the real planner: mid-trajectory through PLAN's ``replan_if_needed`` while the robot's
plan is running, a fresh plan from the current base pose only when there is none."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest

from app.db.models import DoorRow, PlanRow
from app.services.planning import plan_from_json, plan_in_progress
from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import door_spec_to_dict
from pipeline.planning.replan import state_at


def _start_in_front(door: dict, face: str, distance_m: float = 1.5) -> np.ndarray:
    X_WH = np.asarray(door["X_WH"][face], dtype=float)
    n = X_WH[:3, 2].copy()  # the face's outward normal
    n[2] = 0.0
    n /= np.linalg.norm(n)
    p = X_WH[:3, 3] + distance_m * n
    return make_transform(rot_z(float(np.arctan2(-n[1], -n[0]))), [p[0], p[1], 0.0])


def _hand_reach_m(plan: dict, p_W: np.ndarray) -> float:
    return min(float(np.linalg.norm(np.asarray(w["X_WE"])[:3, 3] - p_W)) for w in plan["waypoints"])


def test_live_replan_is_mid_trajectory_while_a_plan_runs_else_fresh(client, sim_sample):
    face = sim_sample.truth.face
    door = client.post("/api/doors", json={"spec": door_spec_to_dict(sim_sample.prior)}).json()
    M = _start_in_front(door, face)
    robot = client.post("/api/robots", json={"name": "r", "M": M.tolist(), "target_door_id": door["id"]}).json()
    hub = client.app.state.services.live
    X_WH_prior = np.asarray(door["X_WH"][face], dtype=float)
    X_WH_new = X_WH_prior.copy()
    X_WH_new[:3, 3] += 0.04 * X_WH_prior[:3, 0]  # the estimate: 4 cm along the grip from the prior

    # no plan for the robot yet: a fresh plan from its current base pose
    fresh = hub.replan(robot["id"], door["id"], door["spec"], face, X_WH_new, M.tolist(), None)
    assert fresh["mode"] == "fresh" and fresh["status"] == "ok", fresh
    plan1 = client.get(f"/api/plans/{fresh['plan_id']}").json()
    assert plan1["request"]["base_start_xytheta"] == pytest.approx([M[0, 3], M[1, 3], np.arctan2(M[1, 0], M[0, 0])])
    assert _hand_reach_m(plan1["result"], X_WH_new[:3, 3]) < 0.005  # the hand goes to the estimate

    # that plan is running now: the next estimate replans from its current waypoint, not from M
    X_WH_newer = X_WH_new.copy()
    X_WH_newer[:3, 3] += 0.03 * X_WH_prior[:3, 0]
    elsewhere = M.copy()
    elsewhere[:2, 3] += 0.4  # a stale base pose: must not be the start
    mid = hub.replan(robot["id"], door["id"], door["spec"], face, X_WH_newer, elsewhere.tolist(), None)
    assert mid["mode"] == "mid-trajectory" and mid["status"] == "ok", mid
    plan2 = client.get(f"/api/plans/{mid['plan_id']}").json()
    req = plan2["request"]
    assert req["replanned_from"] == plan1["id"] and 0 <= req["t_now"] < plan1["result"]["duration_s"]
    start = state_at(plan_from_json(plan1["result"]), req["t_now"])
    assert req["base_start_xytheta"] == pytest.approx(np.asarray(start.base_xytheta).tolist(), abs=1e-9)
    assert req["q_start"] == pytest.approx(np.asarray(start.a).tolist(), abs=1e-9)
    first = plan2["result"]["waypoints"][0]
    np.testing.assert_allclose(first["base_xytheta"], start.base_xytheta, atol=1e-6)
    # replan_if_needed moved the door by the correction: the hand now goes to the newer estimate
    assert _hand_reach_m(plan2["result"], X_WH_newer[:3, 3]) < 0.005
    assert _hand_reach_m(plan2["result"], X_WH_new[:3, 3]) > 0.02

    # within xi of what the running plan was built for: replan_if_needed keeps it
    kept = hub.replan(robot["id"], door["id"], door["spec"], face, X_WH_newer, M.tolist(), None)
    assert kept == {"mode": "kept", "plan_id": plan2["id"]}

    # once the plan's duration has passed it is not in progress: back to a fresh plan
    with client.app.state.session_factory() as s:
        row = s.get(PlanRow, plan2["id"])
        door_row = s.get(DoorRow, door["id"])
        assert plan_in_progress(s, robot["id"], door_row) is not None
        later = row.created_at + timedelta(seconds=row.duration_s + 1.0)
        if later.tzinfo is None:
            from datetime import timezone

            later = later.replace(tzinfo=timezone.utc)
        assert plan_in_progress(s, robot["id"], door_row, now=later) is None
