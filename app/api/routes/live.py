"""Live WebSockets: robots push frames (``/api/robots/{id}/stream``); viewers watch events (``/api/live``).

Robot -> server, per frame, either
  * a binary message: the contract's capture fields as one ``.npz`` (color (H,W,3) uint8, depth (H,W) uint16,
    K, depth_scale, optional X_WC, M, a, timestamp; a leading frame axis is allowed), or
  * a text message ``{"type": "frame", "npz_b64": "<base64 of the same .npz>"}``.
  A text ``{"type": "hello", "door_id": N}`` chooses the door to track (or ``?door_id=N``).
  A text ``{"type": "state", "M", "a", "timestamp"?, "phase"?, "wrench"?, "gripper_width_m"?, "door"?}``
  (``app.robot_client.state_message``) is the robot's telemetry between frames (10–20 Hz): applied to its
  live state and published as ``robot.state``; answered only when bad (an error naming the field).
Server -> robot: ``{"type": "result", "seq", "estimate", "replan", "distance_m", ...}`` per processed frame,
``{"type": "error", "detail", "field"}`` for a bad frame. Only the newest frame waits while one is being
processed; older waiting frames are dropped: counted in the robot's state, and every result carries
``frame`` (its number among the frames received on this connection, from 1) and ``dropped`` (how many
were dropped so far on it), so a robot can tell which of its frames were answered.
Auth: with DOORKIT_API_TOKEN set, ``Authorization: Bearer <token>``; else close 1008. A token in the URL
(``?token=``) is refused (close 1008 saying so) whether or not it is right: URLs are written to access logs
(where ``app.core.redact`` blanks it anyway).
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import functools
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from app.api.deps import PathId, token_ok
from app.core.errors import field_of
from app.db.models import RobotRow
from app.services.live import decode_frame

router = APIRouter(prefix="/robots", tags=["live"])
live_router = APIRouter(prefix="/live", tags=["live"])


TOKEN_IN_URL = "token: send it as the Authorization: Bearer <token> header, never in the URL (URLs are logged)"


def _presented_token(websocket: WebSocket) -> str | None:
    auth = websocket.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return None


@router.websocket("/{robot_id}/stream")
async def robot_stream(websocket: WebSocket, robot_id: PathId):
    app = websocket.app
    settings, services = app.state.settings, app.state.services
    if "token" in websocket.query_params:
        await websocket.accept()  # accepted first so the robot reads the reason (a refused handshake has none)
        await websocket.close(code=1008, reason=TOKEN_IN_URL)
        return
    if not token_ok(settings, _presented_token(websocket)):
        await websocket.close(code=1008, reason="a valid bearer token is needed to stream")
        return

    def robot_exists() -> bool:
        with app.state.session_factory() as s:
            return s.get(RobotRow, robot_id) is not None

    if not await run_in_threadpool(robot_exists):
        await websocket.close(code=1008, reason=f"robot_id: robot {robot_id} not found")
        return
    door_hint = websocket.query_params.get("door_id")
    door_hint = int(door_hint) if door_hint and door_hint.isdigit() else None
    # ?with_pixels=true: results carry the handle cluster's pixels (estimate.cluster_uv), ≈ 7 kB a frame
    with_pixels = (websocket.query_params.get("with_pixels") or "").lower() in ("1", "true", "yes")
    await websocket.accept()
    hub = services.live
    await run_in_threadpool(hub.connected, robot_id)
    pending: dict = {}
    wake = asyncio.Event()
    closed = asyncio.Event()

    async def worker():
        seq = 0
        while not closed.is_set():
            await wake.wait()
            wake.clear()
            item = pending.pop("frame", None)
            if item is None:
                continue
            seq += 1
            number, capture = item
            try:
                result = await asyncio.get_running_loop().run_in_executor(
                    hub.frame_pool, functools.partial(hub.process_frame, robot_id, capture, pending.get("door"), seq,
                                                      number, with_pixels))
            except ValueError as exc:
                result = {"type": "error", "detail": str(exc), "field": field_of(str(exc)), "seq": seq,
                          "frame": number}
            try:
                await websocket.send_text(json.dumps(result))
            except Exception:  # the robot went away mid-send
                closed.set()
                return

    task = asyncio.create_task(worker())
    pending["door"] = door_hint
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            data = message.get("bytes")
            if data is None:
                text = message.get("text") or ""
                try:
                    obj = json.loads(text)
                    if not isinstance(obj, dict):
                        raise ValueError
                except ValueError:
                    await websocket.send_text(json.dumps({"type": "error", "detail": "message: not a JSON object",
                                                          "field": "message"}))
                    continue
                if obj.get("type") == "state":  # telemetry between frames: applied at once, no answer unless bad
                    try:
                        await run_in_threadpool(hub.apply_state, robot_id, obj)
                    except ValueError as exc:
                        await websocket.send_text(json.dumps({"type": "error", "detail": str(exc),
                                                              "field": field_of(str(exc))}))
                    continue
                if obj.get("type") == "hello":
                    door = obj.get("door_id")
                    pending["door"] = door if isinstance(door, int) and not isinstance(door, bool) else None
                    await websocket.send_text(json.dumps({"type": "hello", "robot_id": robot_id,
                                                          "door_id": pending["door"]}))
                    continue
                number = hub.count_received(robot_id)
                try:
                    data = base64.b64decode(obj.get("npz_b64", ""), validate=True)
                except (binascii.Error, TypeError, ValueError):
                    await websocket.send_text(json.dumps({"type": "error", "detail": "npz_b64: not base64",
                                                          "field": "npz_b64", "frame": number}))
                    continue
            else:
                number = hub.count_received(robot_id)
            try:
                capture = await run_in_threadpool(decode_frame, data)
            except ValueError as exc:
                await websocket.send_text(json.dumps({"type": "error", "detail": str(exc),
                                                      "field": field_of(str(exc)), "frame": number}))
                continue
            if "frame" in pending:  # the robot hears of it: every result carries the running count
                hub.count_dropped(robot_id)
            pending["frame"] = (number, capture)
            wake.set()
    except WebSocketDisconnect:
        pass
    finally:
        closed.set()
        wake.set()
        # Synchronously (one small write): the task running this handler may be cancelled at the next await.
        hub.disconnected(robot_id)
        await asyncio.gather(task, return_exceptions=True)


@live_router.websocket("")
async def live_events(websocket: WebSocket):
    """Every event as JSON ``{"kind", "payload"}`` (numpy arrays summarised as shape/dtype).
    ``?kinds=robot.state,detection.created`` filters. Read-only, no token needed."""
    kinds = frozenset(k for k in (websocket.query_params.get("kinds") or "").split(",") if k)
    await websocket.accept()
    queue: asyncio.Queue = asyncio.Queue(maxsize=256)
    viewers = websocket.app.state.services.viewers
    viewers.add(asyncio.get_running_loop(), queue, kinds)
    await websocket.send_text(json.dumps({"kind": "hello", "payload": {"robots": _clean(
        websocket.app.state.services.live.snapshot())}}, default=str))

    async def pump():
        while True:
            await websocket.send_text(await queue.get())

    sender = asyncio.create_task(pump())
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
    except WebSocketDisconnect:
        pass
    finally:
        sender.cancel()
        viewers.remove(queue)


def _clean(states: list[dict]) -> list[dict]:
    return [{k: v for k, v in s.items() if not k.startswith("_")} for s in states]
