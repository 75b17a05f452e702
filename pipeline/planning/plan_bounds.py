"""The allowed range of every PlanConfig setting, and its check (ValueError naming the field, its range and units).

One table for the planner (``PlanConfig.__post_init__``) and the service's request schema
(app/schemas.py builds its pydantic fields from it), so the two can never disagree. The floors keep a
plan's work finite (a swing step of 1e-5 rad is 150,000 waypoints; a step, speed or influence of 0 divides
by zero); the ceilings keep it physical (an opening past π, a stand-off of metres). Within the ranges a
plan can still take long (the finest steps with every strategy failing: minutes), which is what
``PlanConfig.time_limit_s`` and the service's planner time limit are for. No heavy imports here.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from pipeline.io.door_spec import MAX_WORLD_EXTENT_M

__all__ = ["SCALAR_BOUNDS", "TUPLE_BOUNDS", "FLAGS", "OPTIONAL_FLAGS", "USER_SETTINGS", "MAX_APPROACH_M",
           "check_plan_settings", "check_base_start"]


def _deg(degrees: float) -> float:
    """An angle bound given in degrees, in rad to 4 decimals (messages stay readable)."""
    return round(math.radians(degrees), 4)


# farthest base start from the door's hinge [m]: without a map the planner grids the rectangle around
# both (5 cm cells), so a start kilometres away would be gigabytes of grid; a robot drives up first
MAX_APPROACH_M = 50.0

# name -> (low, high, unit, kind): inclusive range; kind "float" or "int"
SCALAR_BOUNDS: dict[str, tuple[float, float, str, str]] = {
    "opening_angle_rad": (_deg(5), math.pi, "rad", "float"),
    "passage_clearance_m": (0.0, 0.5, "m", "float"),
    "lever_turn_rad": (0.0, _deg(90), "rad", "float"),
    "knob_turn_rad": (0.0, math.pi, "rad", "float"),
    "unlatch_angle_rad": (0.0, _deg(30), "rad", "float"),
    "push_bar_depress_m": (0.0, 0.10, "m", "float"),
    "pre_grasp_distance_m": (0.0, 0.5, "m", "float"),  # or None: the robot's
    "retreat_distance_m": (0.0, 0.5, "m", "float"),
    "swing_step_rad": (_deg(0.5), _deg(20), "rad", "float"),
    "turn_step_rad": (_deg(0.5), _deg(30), "rad", "float"),
    "cartesian_step_m": (0.002, 0.10, "m", "float"),
    "collision_step_rad": (0.01, 0.5, "rad", "float"),
    "collision_step_m": (0.005, 0.5, "m", "float"),
    "collision_margin_m": (0.0, 0.2, "m", "float"),
    "base_clearance_m": (0.0, 0.5, "m", "float"),
    "ik_tol_pos_m": (1e-6, 0.01, "m", "float"),
    "ik_tol_rot_rad": (1e-5, 0.1, "rad", "float"),
    "ik_damping": (1e-4, 1.0, "m or rad", "float"),
    "max_joint_jump_rad": (0.01, math.pi, "rad", "float"),
    "max_step_halvings": (0, 5, "1", "int"),
    "speed_fraction": (0.01, 1.0, "1", "float"),
    "accel_fraction": (0.0, 1.0, "1", "float"),  # 0: no acceleration pass; else at least ACCEL_FRACTION_MIN
    "max_hand_speed_mps": (0.01, 1.0, "m/s", "float"),
    "min_segment_s": (0.001, 1.0, "s", "float"),
    "approach_time_limit_s": (0.01, 10.0, "s", "float"),
    "max_pivot_rad": (0.0, _deg(90), "rad", "float"),
    "push_overswing_rad": (0.0, _deg(30), "rad", "float"),
    "pass_flank_gap_m": (0.0, 0.3, "m", "float"),
    "pass_beyond_m": (0.0, 2.0, "m", "float"),
    "pass_wall_depth_m": (0.0, 1.0, "m", "float"),
    "body_push_release_rad": (_deg(5), _deg(60), "rad", "float"),
    "wall_avoidance_gain": (0.0, 10.0, "1/s", "float"),
    "wall_influence_m": (0.01, 1.0, "m", "float"),
    "time_limit_s": (0.01, 3600.0, "s", "float"),  # or None: no limit
    "seed": (0, 2**32 - 1, "1", "int"),
}
ACCEL_FRACTION_MIN = 0.01
OPTIONAL = ("pre_grasp_distance_m", "time_limit_s")  # None allowed

# name -> (element low, high, unit, least count, most count); base_offsets_m: pairs (back, lateral)
TUPLE_BOUNDS: dict[str, tuple[float, float, str, int, int]] = {
    "yaw_follow_options": (0.0, 1.0, "1", 1, 8),
    "base_offsets_m": (-0.5, 0.5, "m", 1, 12),
    "push_pivot_options": (0.0, 1.0, "1", 1, 4),
    "grasp_yaw_options_rad": (_deg(-90), _deg(90), "rad", 0, 8),
}
FLAGS = ("stop_when_passable", "warm_start", "square_grasps", "pass_through", "pass_hold_open", "pass_body_push", "pass_pull", "pull_bar_hook")
OPTIONAL_FLAGS = ("swing_whole_body",)
# what a plan's requester may set (the service's API): not the time limit (the service's), a replan's
# prefer_candidate, nor the world's obstacle settings
USER_SETTINGS = (tuple(n for n in SCALAR_BOUNDS if n != "time_limit_s") + tuple(TUPLE_BOUNDS) + FLAGS
                 + OPTIONAL_FLAGS)


def range_text(low: float, high: float, unit: str) -> str:
    """``[low, high] unit`` (integers in full, units of 1 left out)."""
    text = f"[{low}, {high}]" if isinstance(low, int) and isinstance(high, int) else f"[{low:g}, {high:g}]"
    return text if unit == "1" else f"{text} {unit}"


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _scalar(name: str, value: Any) -> None:
    low, high, unit, kind = SCALAR_BOUNDS[name]
    if value is None and name in OPTIONAL:
        return
    if kind == "int":
        if not _is_integer(value):
            raise ValueError(f"{name}: expected an integer in {range_text(low, high, unit)}, got {value!r}")
    elif not _is_number(value):
        raise ValueError(f"{name}: expected a number in {range_text(low, high, unit)}, got {value!r}")
    if not math.isfinite(value) or not low <= value <= high:
        raise ValueError(f"{name}: {value!r} is outside the allowed range {range_text(low, high, unit)}")
    if name == "accel_fraction" and 0.0 < value < ACCEL_FRACTION_MIN:
        raise ValueError(f"{name}: {value!r} is outside the allowed range: 0 (no acceleration pass) or "
                         f"{range_text(ACCEL_FRACTION_MIN, high, unit)}")


def _options(name: str, value: Any) -> None:
    low, high, unit, least, most = TUPLE_BOUNDS[name]
    if not isinstance(value, tuple) or not least <= len(value) <= most:
        raise ValueError(f"{name}: expected a tuple of {least} to {most} values, got {value!r}")
    pairs = name == "base_offsets_m"
    for k, item in enumerate(value):
        parts = item if pairs else (item,)
        if pairs and (not isinstance(item, tuple) or len(item) != 2):
            raise ValueError(f"{name}[{k}]: expected a (back, lateral) pair [m], got {item!r}")
        for part in parts:
            if not _is_number(part) or not math.isfinite(part) or not low <= part <= high:
                raise ValueError(f"{name}[{k}]: {item!r} is outside the allowed range {range_text(low, high, unit)}")


def check_plan_settings(config: Any) -> None:
    """ValueError naming the first PlanConfig setting of ``config`` with a wrong type or outside its range."""
    for name in SCALAR_BOUNDS:
        _scalar(name, getattr(config, name))
    for name in TUPLE_BOUNDS:
        _options(name, getattr(config, name))
    for name in FLAGS:
        if not isinstance(getattr(config, name), bool):
            raise ValueError(f"{name}: expected true or false, got {getattr(config, name)!r}")
    for name in OPTIONAL_FLAGS:
        if getattr(config, name) not in (None, True, False):
            raise ValueError(f"{name}: expected true, false or null, got {getattr(config, name)!r}")
    candidate = config.prefer_candidate
    if candidate is not None and not (isinstance(candidate, tuple) and len(candidate) == 2
                                      and all(_is_integer(i) and 0 <= i < 10_000
                                              for i in candidate)):
        raise ValueError(f"prefer_candidate: expected None or two indices in [0, 9999], got {candidate!r}")


def check_base_start(X_WD, base_start) -> None:
    """ValueError naming base_start_xytheta for a start off any map or too far from the door to plan from."""
    x, y, theta = (float(v) for v in base_start)
    if max(abs(x), abs(y)) > MAX_WORLD_EXTENT_M:
        raise ValueError(f"base_start_xytheta: ({x:g}, {y:g}) m is outside the world's extent "
                         f"(|x|, |y| <= {MAX_WORLD_EXTENT_M:g} m)")
    if abs(theta) > 2.0 * math.pi:
        raise ValueError(f"base_start_xytheta: theta {theta:g} rad is outside [-2π, 2π] rad")
    distance = math.hypot(x - float(X_WD[0][3]), y - float(X_WD[1][3]))
    if distance > MAX_APPROACH_M:
        raise ValueError(f"base_start_xytheta: the start is {distance:.1f} m from the door's hinge; plans start "
                         f"within {MAX_APPROACH_M:g} m of the door (drive the robot there first)")
