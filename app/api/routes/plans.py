"""Plans: build a door-opening trajectory for a door (and robot) and store it with its validation status."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from sqlalchemy import select

from app.api.deps import Limit, Offset, PathId, QueryId, SessionDep
from app.api.routes.doors import get_door_or_404
from app.api.routes.robots import get_robot_or_404
from app.core.errors import ApiError, invalid
from app.db.models import PlanRow
from app.schemas import ErrorPublic, PlanCreate, PlanCursor, PlanCursorPublic, PlanPublic, PlanSummary
from app.services import events
from app.services import planning as plan_svc
from app.services.doors import spec_of
from app.services.records import plan_public, plan_summary

router = APIRouter(prefix="/plans", tags=["plans"], responses={404: {"model": ErrorPublic}})
door_router = APIRouter(prefix="/doors", tags=["plans"], responses={404: {"model": ErrorPublic}})


def build_and_store(services, session, door_row, *, face, robot_row, base_start, q_start, config_overrides,
                    trigger: str = "request", door_spec=None, extra_request: dict | None = None,
                    result: tuple | None = None) -> PlanRow:
    """Run the planner (or take ``result`` = (PlanResult, seconds) already planned) and add + commit the
    PlanRow (status ok | refused); publishes plan.created."""
    try:
        config = plan_svc.make_plan_config(config_overrides, time_limit_s=services.settings.plan_time_limit_s)
        urdf = robot_row.urdf if robot_row is not None else "default"
        plan_svc.robot_model(urdf)  # a bad URDF is a 422 here, before anything is planned
    except ValueError as exc:
        raise invalid(str(exc)) from None
    occupancy = services.occupancy_for(session, door_row.map_id)
    door = door_spec if door_spec is not None else spec_of(door_row.spec)
    if result is not None:
        result, seconds = result
    else:
        try:
            # in one of the worker's niced planner processes: a plan waits for the live path, never the other
            # way round, and past its time limit it is stored refused with the reason
            result, seconds = services.plans.run_plan(door, face, urdf, occupancy, base_start, q_start, config)
        except ValueError as exc:
            raise invalid(str(exc)) from None
    fields = plan_svc.result_fields(result)
    req = {"face": face, "robot_id": robot_row.id if robot_row else None, "base_start_xytheta": list(base_start),
           "q_start": None if q_start is None else list(q_start), "config": config_overrides,
           "occupancy": occupancy is not None, "planning_s": round(seconds, 4), **(extra_request or {})}
    row = PlanRow(door_id=door_row.id, door_version=door_row.version, robot_id=req["robot_id"], face=face,
                  request=req, trigger=trigger, **fields)
    session.add(row)
    session.commit()
    events.publish("plan.created", {"plan_id": row.id, "door_id": row.door_id, "robot_id": row.robot_id,
                                    "status": row.status, "ok": row.status == "ok", "reason": row.reason,
                                    "colliding_part": row.colliding_part, "plan": row.result, "trigger": trigger})
    return row


@door_router.post("/{door_id}/plans", response_model=PlanPublic, status_code=201,
                  responses={422: {"model": ErrorPublic}, 501: {"model": ErrorPublic}})
def create_plan(door_id: PathId, body: PlanCreate, request: Request, session: SessionDep, response: Response):
    """Plan grasp, turn and swing for the door. A plan the planner refuses is stored too (status refused,
    with its reason and colliding part), as is one stopped at the service's plan time limit (reason
    "time limit: ...")."""
    door_row = get_door_or_404(session, door_id)
    robot_row = get_robot_or_404(session, body.robot_id) if body.robot_id is not None else None
    base_start = body.base_start_xytheta
    if base_start is None:
        if robot_row is None or robot_row.M is None:
            raise ApiError(422, "base_start_xytheta: required unless robot_id names a robot with a known base pose M",
                           "base_start_xytheta")
        base_start = plan_svc.planar_from_M(robot_row.M)
    q_start = body.q_start if body.q_start is not None else (robot_row.a if robot_row is not None else None)
    if body.face is not None and spec_of(door_row.spec).handle_on(body.face) is None:
        raise ApiError(422, f"face: door {door_id} has no handle on face {body.face}", "face")
    row = build_and_store(request.app.state.services, session, door_row, face=body.face, robot_row=robot_row, base_start=base_start,
                          q_start=q_start, config_overrides=body.config.model_dump(exclude_unset=True))
    response.headers["Location"] = f"/api/plans/{row.id}"
    return plan_public(row)


def get_plan_or_404(session, plan_id: int) -> PlanRow:
    row = session.get(PlanRow, plan_id)
    if row is None:
        raise ApiError(404, f"plan_id: plan {plan_id} not found", "plan_id")
    return row


@router.get("", response_model=list[PlanSummary])
def list_plans(session: SessionDep, door_id: QueryId = None, robot_id: QueryId = None,
               limit: Limit = 100, offset: Offset = 0):
    q = select(PlanRow).order_by(PlanRow.id)
    if door_id is not None:
        q = q.where(PlanRow.door_id == door_id)
    if robot_id is not None:
        q = q.where(PlanRow.robot_id == robot_id)
    return [plan_summary(r) for r in session.scalars(q.offset(offset).limit(limit))]


@router.get("/{plan_id}", response_model=PlanPublic)
def get_plan(plan_id: PathId, session: SessionDep):
    row = get_plan_or_404(session, plan_id)
    return plan_public(row)


@router.post("/{plan_id}/cursor", response_model=PlanCursorPublic, status_code=202,
             responses={422: {"model": ErrorPublic}})
def move_cursor(plan_id: PathId, body: PlanCursor, session: SessionDep):
    """Show the plan at time t_s in every 3D view (the console's scrubber drives this): publishes
    plan.cursor; nothing is stored."""
    row = get_plan_or_404(session, plan_id)
    waypoints = (row.result or {}).get("waypoints") or []
    if row.status != "ok" or not waypoints:
        raise ApiError(422, f"plan_id: plan {plan_id} was refused and has no trajectory to show", "plan_id")
    if body.t_s > row.duration_s + 1e-9:
        raise ApiError(422, f"t_s: {body.t_s:g} s is past the end of plan {plan_id} ({row.duration_s:.3f} s)", "t_s")
    phase = next((w["phase"] for w in waypoints if float(w["t"]) >= body.t_s), waypoints[-1]["phase"])
    events.publish("plan.cursor", {"plan_id": plan_id, "t_s": float(body.t_s), "phase": phase})
    return PlanCursorPublic(plan_id=plan_id, t_s=float(body.t_s), phase=phase)


@router.delete("/{plan_id}", status_code=204)
def delete_plan(plan_id: PathId, session: SessionDep):
    row = get_plan_or_404(session, plan_id)
    session.delete(row)
    session.commit()
    return Response(status_code=204)
