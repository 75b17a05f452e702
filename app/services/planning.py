"""Planning around pipeline.planning.door_plan.plan_door_opening."""

from __future__ import annotations

import time
from datetime import datetime, timezone

import numpy as np

from app.services import pipeline_bridge
from app.services.pipeline_bridge import require
from pipeline.io.door_spec import DoorSpec


def make_plan_config(overrides: dict, time_limit_s: float | None = None):
    """PlanConfig with a request's ``config`` overrides (lists for the tuple settings) and the service's plan
    time limit [s]; ValueError naming ``config.<field>`` and its allowed range."""
    PlanConfig = require("pipeline.planning.door_plan", "PlanConfig")
    settable = require("pipeline.planning.plan_bounds", "USER_SETTINGS")
    values = {}
    for name, value in overrides.items():
        if name not in settable:
            raise ValueError(f"config.{name}: not a settable PlanConfig field")
        if isinstance(value, (list, tuple)):  # JSON lists: the config's tuples (base_offsets_m: of pairs)
            value = tuple(tuple(v) if isinstance(v, (list, tuple)) else v for v in value)
        values[name] = value
    try:
        return PlanConfig(**values, time_limit_s=time_limit_s)
    except ValueError as exc:  # the setting's range check names it
        raise ValueError(f"config.{exc}") from None
    except TypeError as exc:
        raise ValueError(f"config: {exc}") from None


def robot_model(urdf: str):
    if urdf == "default":
        return pipeline_bridge.default_robot()
    try:
        return pipeline_bridge.robot_from_urdf(urdf)
    except (OSError, ValueError) as exc:
        raise ValueError(f"urdf: cannot load robot model {urdf!r} ({exc})") from None


def planar_from_M(M) -> list[float]:
    X = np.asarray(M, dtype=float)
    return [float(X[0, 3]), float(X[1, 3]), float(np.arctan2(X[1, 0], X[0, 0]))]


def run_plan(door: DoorSpec, face: str | None, robot, occupancy, base_start, q_start, config) -> tuple[object, float]:
    """PlanResult and the wall time [s] the planner took."""
    plan_door_opening = require("pipeline.planning.door_plan", "plan_door_opening")
    t0 = time.perf_counter()
    result = plan_door_opening(door, face, robot, occupancy, np.asarray(base_start, dtype=float),
                               None if q_start is None else np.asarray(q_start, dtype=float), config)
    return result, time.perf_counter() - t0


def result_fields(result) -> dict:
    waypoints = getattr(result, "waypoints", ()) or ()
    return {"status": "ok" if result.ok else "refused", "reason": str(result.reason or ""),
            "colliding_part": result.colliding_part, "n_waypoints": len(waypoints),
            "duration_s": float(waypoints[-1].t) if waypoints else 0.0, "result": result.to_json()}


def plan_from_json(d: dict):
    """PlanResult back from its ``to_json()`` dict (as stored in PlanRow.result)."""
    return require("pipeline.planning.door_plan", "PlanResult").from_json(d)


def plan_in_progress(session, robot_id: int, door_row, now: datetime | None = None):
    """(PlanRow, t_now [s]) of the robot's newest ok plan for this door version while it is still running, or None.

    The API has no execution feedback from the robot, so a plan counts as running from the moment it is
    stored until its duration has elapsed; t_now is the time since then (where the robot is on T).
    """
    from sqlalchemy import select

    from app.db.models import PlanRow

    now = now or datetime.now(timezone.utc)
    row = session.scalars(select(PlanRow).where(PlanRow.robot_id == robot_id, PlanRow.door_id == door_row.id,
                                                PlanRow.status == "ok").order_by(PlanRow.id.desc()).limit(1)).first()
    if row is None or row.door_version != door_row.version or not row.n_waypoints:
        return None
    created = row.created_at if row.created_at.tzinfo else row.created_at.replace(tzinfo=timezone.utc)
    t_now = (now - created).total_seconds()
    if not 0.0 <= t_now < float(row.duration_s):
        return None
    return row, t_now


def planned_X_WH(plan_row, door_spec: dict, face: str) -> np.ndarray:
    """The handle pose a stored plan was built for: the live estimate it was replanned on, else the door's prior."""
    estimate = (plan_row.request or {}).get("X_WH_estimate")
    if estimate is not None:
        return np.asarray(estimate, dtype=float)
    handle = next(h for h in door_spec["handles"] if h["face"] == face)
    return np.asarray(door_spec["X_WD"], dtype=float) @ np.asarray(handle["X_DH"], dtype=float)


def run_replan(plan_json: dict, t_now: float, X_WH_planned, X_WH_new, door: DoorSpec, face: str, robot, occupancy,
               config, xi_m: float, w_m_per_rad: float) -> tuple[object, float]:
    """PLAN's ``replan_if_needed`` on a stored plan's ``to_json()``: (PlanResult | None, wall seconds)."""
    replan = require("pipeline.planning.replan", "replan_if_needed")
    t0 = time.perf_counter()
    result = replan(plan_from_json(plan_json), t_now, X_WH_planned, X_WH_new, xi_m, door=door, robot=robot,
                    occupancy=occupancy, face=face, config=config, w_m_per_rad=w_m_per_rad)
    return result, time.perf_counter() - t0


def replan_mid_trajectory(plan_row, t_now: float, X_WH_planned, X_WH_new, door: DoorSpec, face: str, urdf: str,
                          occupancy, config, xi_m: float, w_m_per_rad: float, plans=None):
    """PLAN's ``replan_if_needed`` on a stored plan: (PlanResult | None, seconds, start waypoint, door planned for),
    built in ``plans`` (the worker's PlanPool: a planner process, within the plan time limit) or, without, here.

    None while the new estimate is within xi of what the plan was built for (the plan stays)."""
    state_at = require("pipeline.planning.replan", "state_at")
    corrected_door = require("pipeline.planning.replan", "corrected_door")
    args = (plan_row.result, t_now, np.asarray(X_WH_planned, dtype=float), np.asarray(X_WH_new, dtype=float), door,
            face)
    if plans is not None:
        result, seconds = plans.run_replan(*args, urdf, occupancy, config, xi_m, w_m_per_rad)
    else:
        result, seconds = run_replan(*args, robot_model(urdf), occupancy, config, xi_m, w_m_per_rad)
    plan = plan_from_json(plan_row.result)
    return result, seconds, state_at(plan, t_now), corrected_door(door, X_WH_planned, X_WH_new)
