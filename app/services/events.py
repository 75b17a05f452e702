"""Publish/subscribe between the API and its viewers (viser scene, /api/live sockets).

In one process as it stands; with several service workers on one PostgreSQL, ``set_relay`` installs
the cross-process bus (:mod:`app.services.event_bus`): every event published here goes to this
process's subscribers at once and to the relay, which hands it to the other workers, where
``deliver`` gives it to their subscribers (as :func:`jsonable` makes it: large arrays summarised).

``subscribe(callback)`` registers ``callback(kind: str, payload: dict) -> None``; ``publish(kind, payload)``
calls every subscriber in the publisher's thread, in subscription order. A subscriber that raises is
logged and kept; a slow one delays the publisher, so subscribers hand heavy work to their own thread.

Kinds and payloads (ids plus the pipeline objects viewers need; arrays are numpy):
  map.changed        {"map_id", "action": created|updated|deleted, "map": MapPublic dict | None}
  door.changed       {"door_id", "map_id", "action", "version", "spec": door spec dict | None}
  capture.created    {"capture_id", "robot_id", "map_id", "points_W": (N,3) float32, "colors": (N,3) uint8,
                      "X_WC": (4,4) list | None}
  detection.created  {"detection_id", "door_id", "capture_id", "estimate": estimate JSON, "prior_X_WH",
                      "distance_m", "angle_rad", "cluster_points_W": (K,3) float32 or None (the estimate's
                      cluster pixels deprojected)}; door_id, prior_X_WH and the offsets None for a detection
                      made without a door (POST /api/captures/{id}/detect)
  plan.created       {"plan_id", "door_id", "robot_id", "status", "plan": PlanResult.to_json() dict}
  plan.cursor        {"plan_id", "t_s", "phase"}: a viewer's scrubber moved (the 3D view follows)
  view.focus         {"door_id", "from_xy": (2,) | None}: a viewer picked a door; 3D views frame it (from the
                      side of from_xy, else of the robot they draw)
  robot.state        {"robot_id", "M", "a", "fps", "frames", "replans", "connected", "last_estimate", ...}; from a
                      state message also "timestamp", "phase", "wrench", "gripper_width_m", "door": {"door_id",
                      "face", "leaf_angle_rad", "handle_position"}; a simulated trial's sample adds "trial_id",
                      "simulated": true (robot_id: the plan's robot or None)
  trial.finished     {"trial_id", "plan_id", "door_id", "status", "result": TrialResult.to_json() | None, "error"}
  trial.replay       {"trial_id"}: a viewer asked every 3D view to play the stored trial back
  live.frame         {"robot_id", "seq", "door_id", "estimate", "replan": bool, "X_WC", "M", "a",
                      "points_W": (N,3) float32, "colors": (N,3) uint8, "K": 3x3 list, "image_size": [w, h],
                      "color": (H,W,3) uint8 the frame (the 3D view's camera frustum) | None, "timestamp"}
"""

from __future__ import annotations

import logging
import threading
from typing import Callable

import numpy as np

__all__ = ["KINDS", "subscribe", "unsubscribe", "publish", "deliver", "set_relay", "relay", "jsonable", "Callback"]

log = logging.getLogger(__name__)

KINDS = ("map.changed", "door.changed", "capture.created", "detection.created", "plan.created", "plan.cursor",
         "view.focus", "robot.state", "live.frame", "trial.finished", "trial.replay")

Callback = Callable[[str, dict], None]

_lock = threading.Lock()
_subscribers: list[Callback] = []
_relay: Callback | None = None
# arrays larger than this travel as {"shape", "dtype"} to viewers outside this process
MAX_ARRAY_ELEMENTS = 64


_summarising: set[int] = set()  # ids of subscribers that reduce large arrays to {shape, dtype} anyway


def subscribe(callback: Callback, summarises_arrays: bool = False) -> Callable[[], None]:
    """Register ``callback(kind, payload)``; returns a function that unsubscribes it.
    ``summarises_arrays``: the callback passes large arrays on only as ``{shape, dtype}`` (a JSON fan-out),
    so a publisher need not compute them for it (:func:`wants_arrays`)."""
    with _lock:
        _subscribers.append(callback)
        if summarises_arrays:
            _summarising.add(id(callback))
    return lambda: unsubscribe(callback)


def unsubscribe(callback: Callback) -> None:
    with _lock:
        if callback in _subscribers:
            _subscribers.remove(callback)
            if callback not in _subscribers:
                _summarising.discard(id(callback))


def wants_arrays() -> bool:
    """Whether a subscriber of this process uses large arrays (a 3D view, a Foxglove server, a recorder):
    without one, a publisher may leave them out (a live frame's display cloud)."""
    with _lock:
        return any(id(callback) not in _summarising for callback in _subscribers)


def set_relay(relay: Callback | None) -> None:
    """Also hand every event published in this process to ``relay(kind, payload)`` (None: stop)."""
    global _relay
    _relay = relay


def relay() -> Callback | None:
    return _relay


def publish(kind: str, payload: dict) -> None:
    """Deliver ``payload`` to every subscriber (and the relay). ``kind`` must be one of :data:`KINDS`."""
    if kind not in KINDS:
        raise ValueError(f"kind: unknown event kind {kind!r}; expected one of {KINDS}")
    deliver(kind, payload)
    relay = _relay
    if relay is not None:
        try:
            relay(kind, payload)
        except Exception:  # the other workers' viewers missing an event must not break the API
            log.exception("event relay failed on %s", kind)


def deliver(kind: str, payload: dict) -> None:
    """Deliver to this process's subscribers only (the bus hands in the other workers' events here)."""
    with _lock:
        targets = list(_subscribers)
    for callback in targets:
        try:
            callback(kind, payload)
        except Exception:  # a broken viewer must not break the API
            log.exception("event subscriber %r failed on %s", callback, kind)


def jsonable(value):
    """``value`` as JSON can carry it: numpy scalars as numbers, small arrays as lists, arrays of more
    than MAX_ARRAY_ELEMENTS as ``{"shape", "dtype"}`` (what a viewer outside this process gets)."""
    if isinstance(value, np.ndarray):
        if value.size > MAX_ARRAY_ELEMENTS:
            return {"shape": list(value.shape), "dtype": str(value.dtype)}
        return value.tolist()
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value
