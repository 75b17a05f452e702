"""Planning around pipeline.planning.door_plan.plan_door_opening."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from app.services import pipeline_bridge
from app.services.pipeline_bridge import require
from pipeline.io.door_spec import DoorSpec


def make_plan_config(overrides: dict):
    PlanConfig = require("pipeline.planning.door_plan", "PlanConfig")
    base = PlanConfig()
    names = {f.name for f in dataclasses.fields(base)}
    for name, value in overrides.items():
        if name not in names or dataclasses.is_dataclass(getattr(base, name)):
            raise ValueError(f"config.{name}: not a settable PlanConfig field")
        current = getattr(base, name)
        if isinstance(current, (int, float)) and not isinstance(current, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"config.{name}: expected a finite number")
            if abs(value) > 1e6:
                raise ValueError(f"config.{name}: {value} is beyond any sensible setting (|value| <= 1e6)")
    try:
        return dataclasses.replace(base, **overrides)
    except (TypeError, ValueError) as exc:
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
