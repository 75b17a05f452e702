"""The /api router: every resource router, behind the write-auth dependency."""

from fastapi import APIRouter, Depends

from app.api.deps import check_write_auth
from app.api.routes import captures, detections, doors, health, jobs, live, maps, plans, recordings, robots, trials

api_router = APIRouter(dependencies=[Depends(check_write_auth)])
for module in (health, maps, doors, robots, captures, detections, plans, trials, jobs, recordings):
    api_router.include_router(module.router)
api_router.include_router(detections.door_router)
api_router.include_router(detections.capture_router)
api_router.include_router(plans.door_router)
api_router.include_router(trials.plan_router)

ws_router = APIRouter()  # WebSockets authenticate themselves (browsers cannot set headers on them)
ws_router.include_router(live.router)
ws_router.include_router(live.live_router)
