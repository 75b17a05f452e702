"""Live frames: each frame a robot streams is detected against its door, checked against the replanning
rule (se3_distance > xi), folded into the robot's state, and published to viewers."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone

import cv2
import numpy as np
from sqlalchemy import select, update

from app.db.models import DoorRow, RobotRow
from app.services import events
from app.services.captures import display_cloud, load_capture_bytes
from app.services.detection import applied_spec, compare_to_prior, make_config, run_detect
from app.services.doors import spec_of
from app.services.pipeline_bridge import Unavailable
from app.services.priority import low_priority_pool
from pipeline.geometry.se3 import needs_replan
from pipeline.io.arrays import checked_array
from pipeline.io.capture import Capture
from pipeline.io.door_spec import parse_door_spec

log = logging.getLogger(__name__)


def decode_frame(data: bytes) -> Capture:
    """A streamed frame: the contract's capture fields as one .npz (ValueError names the bad field)."""
    return load_capture_bytes(data)


_STATE_KEYS = {"type", "timestamp", "M", "a", "phase", "wrench", "gripper_width_m", "door"}
_DOOR_STATE_KEYS = {"door_id", "face", "leaf_angle_rad", "handle_position"}


def _finite_array(value, shape: tuple[int, ...], field: str) -> list:
    return checked_array(value, shape, field).tolist()


def _finite_number(value, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ValueError(f"{field}: expected a finite number")
    return float(value)


def parse_state_message(obj: dict) -> dict:
    """A robot's ``{"type": "state"}`` message (``app.robot_client.state_message``), checked: the sample
    ``{"timestamp", "M", "a", "phase", "wrench", "gripper_width_m", "door"}`` with what was sent;
    ValueError naming the field otherwise (unknown fields too: a typo must not pass silently)."""
    unknown = sorted(set(obj) - _STATE_KEYS)
    if unknown:
        raise ValueError(f"{unknown[0]}: not a field of a state message (fields: {sorted(_STATE_KEYS)})")
    if "M" not in obj or "a" not in obj:
        raise ValueError(f"{'M' if 'M' not in obj else 'a'}: a state message needs the base pose M and joints a")
    sample = {"M": _finite_array(obj["M"], (4, 4), "M"), "a": _finite_array(obj["a"], (7,), "a")}
    if obj.get("timestamp") is not None:
        sample["timestamp"] = _finite_number(obj["timestamp"], "timestamp")
    if obj.get("phase") is not None:
        if not isinstance(obj["phase"], str) or len(obj["phase"]) > 40:
            raise ValueError("phase: expected a string of at most 40 characters")
        sample["phase"] = obj["phase"]
    if obj.get("wrench") is not None:
        sample["wrench"] = _finite_array(obj["wrench"], (6,), "wrench")
    if obj.get("gripper_width_m") is not None:
        sample["gripper_width_m"] = _finite_number(obj["gripper_width_m"], "gripper_width_m")
    door = obj.get("door")
    if door is not None:
        if not isinstance(door, dict):
            raise ValueError("door: expected an object {door_id, face, leaf_angle_rad, handle_position}")
        unknown = sorted(set(door) - _DOOR_STATE_KEYS)
        if unknown:
            raise ValueError(f"door.{unknown[0]}: not a field of the door state")
        door_id = door.get("door_id")
        if isinstance(door_id, bool) or not isinstance(door_id, int) or not 1 <= door_id <= 2**31 - 1:
            raise ValueError("door.door_id: expected a door id")
        if door.get("face") not in (None, "+y", "-y"):
            raise ValueError("door.face: expected +y or -y")
        sample["door"] = {"door_id": door_id, "face": door.get("face"),
                          "leaf_angle_rad": _finite_number(door.get("leaf_angle_rad", 0.0), "door.leaf_angle_rad")}
        if door.get("handle_position") is not None:
            sample["door"]["handle_position"] = _finite_number(door["handle_position"], "door.handle_position")
    return sample


class LiveHub:
    """Per-robot live state of the robots streaming to this worker, shared by their stream sockets, the
    REST routes and the event publisher.

    With several service workers a robot's stream may land on any of them, so nothing a robot needs
    across connections stays here only: its state (counters, last estimate, the pose its plan was
    built for) is its row's ``state`` (written at most every ``live_state_write_period_s``, and at once
    on connect, disconnect and replan), read back when it connects; its latest colour frame is a
    file in the data dir all workers share. A worker asked about a robot streaming elsewhere answers
    from those (``state_of`` is None for it).
    """

    def __init__(self, settings, session_factory, services):
        self.settings, self.session_factory, self.services = settings, session_factory, services
        self.frames_dir = settings.data_dir / "live"
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._states: dict[int, dict] = {}
        self._jpeg: dict[int, bytes] = {}
        self._reference: dict[tuple[int, int, int], np.ndarray] = {}  # (robot, door, version) -> X_WH planned for
        self._last_write: dict[int, float] = {}
        self._replanning: set[int] = set()
        # planning below the frames; robots' replans side by side (each waits for a planner process), so one
        # running to the plan time limit holds up no other robot's
        self._replan_pool = low_priority_pool(max(2, settings.plan_processes), settings.plan_nice, "doorkit-replan")
        # Frames of all robots share a few threads of their own (not the 40 of the request pool): a robot has
        # at most one frame here at a time (its socket waits for the result), so the queue is bounded by the
        # robots, served in arrival order, and requests (plans, edits) keep the request pool.
        self.frame_pool = ThreadPoolExecutor(max_workers=settings.live_detect_threads,
                                             thread_name_prefix="doorkit-live")
        self._detect_config = None
        self._latest: dict[int, dict] = {}  # robot -> its latest processed frame (LiveHub.latest_view)

    # ---------------------------------------------------------------- queries
    def state_of(self, robot_id: int) -> dict | None:
        """The live state of a robot streaming to this worker now (None otherwise: its row has it)."""
        with self._lock:
            state = self._states.get(robot_id)
            return None if state is None or not state.get("connected") else dict(state)

    def latest_jpeg(self, robot_id: int) -> bytes | None:
        with self._lock:
            jpeg = self._jpeg.get(robot_id)
            if jpeg is not None and self._states.get(robot_id, {}).get("connected"):
                return jpeg
        try:  # streamed to another worker, or before this one started
            return self._jpeg_path(robot_id).read_bytes()
        except FileNotFoundError:
            return jpeg

    def latest_view(self, robot_id: int) -> dict | None:
        """The robot's latest processed frame as the console's live view draws it: seq, time, K, X_WC,
        image size, the estimate with its cluster pixels, the prior grasp frame and the distance to it.
        None when it has streamed no frame to this worker since it started."""
        with self._lock:
            latest = self._latest.get(robot_id)
            state = dict(self._states.get(robot_id, {}))
        if latest is None:
            return None
        capture, i, estimate = latest["capture"], latest["frame_index"], latest["estimate"]
        return {"robot_id": robot_id, "seq": latest["seq"], "at": latest["at"], "door_id": latest["door_id"],
                "K": capture.K.tolist(), "X_WC": capture.camera_pose(i).tolist(),
                "image_size": [capture.width, capture.height],
                "estimate": None if estimate is None else estimate.to_json(),
                "prior_X_WH": latest["prior_X_WH"], "distance_m": latest["distance_m"], "error": latest["error"],
                "replan": latest["replan"], "replans": state.get("replans", 0), "fps": state.get("fps"),
                "connected": bool(state.get("connected"))}

    def latest_capture(self, robot_id: int) -> Capture | None:
        """The robot's latest processed frame as a one-frame capture (colour, depth, K, X_WC, M, a, time)."""
        with self._lock:
            latest = self._latest.get(robot_id)
        if latest is None:
            return None
        c, i = latest["capture"], latest["frame_index"]
        one = slice(i, i + 1)
        return Capture(c.color[one], c.depth[one], c.depth_scale, c.K,
                       X_WC=None if c.X_WC is None else c.X_WC[one], M=None if c.M is None else c.M[one],
                       a=None if c.a is None else c.a[one],
                       timestamp=None if c.timestamp is None else c.timestamp[one])

    def snapshot(self) -> list[dict]:
        """Every robot's state: live for those streaming here, its row's for the others."""
        with self.session_factory() as s:
            stored = {row.id: dict(row.state or {}) for row in s.scalars(select(RobotRow).limit(1000))}
        with self._lock:
            for robot_id, state in self._states.items():
                if state.get("connected") or robot_id not in stored:
                    stored[robot_id] = dict(state)
        return [dict(state, robot_id=r) for r, state in stored.items()]

    def _jpeg_path(self, robot_id: int):
        return self.frames_dir / f"robot_{int(robot_id)}.jpg"

    # ---------------------------------------------------------------- connection
    def connected(self, robot_id: int) -> None:
        """A stream opened here: the robot's state continues from its row (whichever worker wrote it)."""
        with self.session_factory() as s:
            row = s.get(RobotRow, robot_id)
            base = dict(row.state or {}) if row else {}
        reference = base.get("replan_reference") or {}
        with self._lock:
            state = {"frames": 0, "replans": 0, **base}
            self._states[robot_id] = state
            state.update(connected=True, fps=0.0, connected_at=_iso(), session_frames=0, dropped=0, received=0)
            state.pop("_t", None)
            if reference.get("X_WH") is not None:  # the pose this robot's plans were last built for
                key = (robot_id, reference.get("door_id"), reference.get("door_version"))
                self._reference[key] = np.asarray(reference["X_WH"], dtype=float)
        self._publish_state(robot_id, force_write=True)

    def disconnected(self, robot_id: int) -> None:
        with self._lock:
            if robot_id in self._states:
                self._states[robot_id]["connected"] = False
        self._publish_state(robot_id, force_write=True)

    def count_received(self, robot_id: int) -> int:
        """A frame arrived on the robot's stream: its number in this connection (1, 2, ...)."""
        with self._lock:
            state = self._states.setdefault(robot_id, {"frames": 0, "replans": 0})
            state["received"] = state.get("received", 0) + 1
            return state["received"]

    def count_dropped(self, robot_id: int) -> int:
        """A waiting frame was replaced by a newer one before it was processed; the robot hears the
        running count in every result (``dropped``). Returns it."""
        with self._lock:
            state = self._states.setdefault(robot_id, {"frames": 0, "replans": 0})
            state["dropped"] = state.get("dropped", 0) + 1
            state["dropped_total"] = state.get("dropped_total", 0) + 1
            return state["dropped"]

    # ---------------------------------------------------------------- frames
    def process_frame(self, robot_id: int, capture: Capture, door_hint: int | None, seq: int,
                      frame: int | None = None, with_pixels: bool = False) -> dict:
        """Detect, check the replanning rule, update state, publish. Runs in a worker thread. ``frame``:
        the frame's number among those received on this connection (``count_received``). The result's
        estimate carries the cluster's pixels (``cluster_uv``) only ``with_pixels``; the robot's state never
        does (its row is written, and published, every frame); the ``live.frame`` event has them as an
        array (drawn in this process, summarised as {shape, dtype} beyond it)."""
        t0 = time.perf_counter()
        last = capture.n_frames - 1
        with self.session_factory() as s:
            # only the columns a frame needs: the row's state (written by this very path) is not read back
            robot = s.execute(select(RobotRow.target_door_id, RobotRow.map_id, RobotRow.M)
                              .where(RobotRow.id == robot_id)).first()
            if robot is None:
                raise ValueError(f"robot_id: robot {robot_id} no longer exists")
            door_row = self._choose_door(s, robot, door_hint, capture)
            door_id = door_row.id if door_row else None
            door_version = door_row.version if door_row else None
            door_spec_dict = dict(door_row.spec) if door_row else None
            robot_M = robot.M
        M = capture.M[last].tolist() if capture.M is not None else robot_M
        a = capture.a[last].tolist() if capture.a is not None else None
        estimate_json, error, cmp, replan = None, None, {}, False
        estimate = None
        if door_spec_dict is None:
            error = "no door to look for: give door_id, set the robot's target_door_id, or add doors to its map"
        else:
            door = spec_of(door_spec_dict)
            try:
                if self._detect_config is None:
                    self._detect_config = make_config(None, {})
                estimate = run_detect(capture, door, detector_name=self.settings.default_detector,
                                      config=self._detect_config)
                estimate_json = estimate.to_json(with_pixels=False)
                cmp = compare_to_prior(door, estimate, self.settings.replan_w_m_per_rad)
            except (Unavailable, ValueError) as exc:
                error = str(exc)
        if estimate is not None and estimate.found and cmp.get("prior_X_WH") is not None:
            key = (robot_id, door_id, door_version)
            X_new = np.asarray(estimate.X_WH, dtype=float)
            with self._lock:
                reference = self._reference.get(key)
                if reference is None:
                    reference = np.asarray(cmp["prior_X_WH"], dtype=float)  # plans are built on the prior
                replan = needs_replan(reference, X_new, self.settings.replan_xi_m, self.settings.replan_w_m_per_rad)
                self._reference[key] = X_new if replan else reference
                if replan:  # kept in the row: the robot's next stream may land on another worker
                    self._states.setdefault(robot_id, {})["replan_reference"] = {
                        "door_id": door_id, "door_version": door_version, "X_WH": X_new.tolist()}
            if replan and self.settings.live_replan:
                self._schedule_replan(robot_id, door_id, door_spec_dict, cmp["face"], X_new, M, a)
        elapsed_ms = (time.perf_counter() - t0) * 1e3
        now = time.time()
        with self._lock:
            state = self._states.setdefault(robot_id, {"frames": 0, "replans": 0})
            prev = state.get("_t")
            if prev is not None and now > prev:
                inst = 1.0 / (now - prev)
                state["fps"] = round(inst if not state.get("fps") else 0.8 * state["fps"] + 0.2 * inst, 3)
            state["_t"] = now
            state["frames"] = state.get("frames", 0) + 1
            state["session_frames"] = state.get("session_frames", 0) + 1
            state["replans"] = state.get("replans", 0) + int(replan)
            state.update(last_seen=_iso(), door_id=door_id, M=M, a=a, last_estimate=estimate_json,
                         last_error=error, last_distance_m=cmp.get("distance_m"),
                         last_angle_rad=cmp.get("angle_rad"), process_ms=round(elapsed_ms, 2), seq=seq)
            if replan:
                state["last_replan_at"] = state["last_seen"]
        with self._lock:  # references only: the live view and "keep as capture" read it (latest_view, latest_capture)
            self._latest[robot_id] = {"seq": seq, "capture": capture, "frame_index": last, "estimate": estimate,
                                      "door_id": door_id, "prior_X_WH": cmp.get("prior_X_WH"),
                                      "distance_m": cmp.get("distance_m"), "error": error, "replan": replan,
                                      "at": self._states[robot_id]["last_seen"]}
        self._store_jpeg(robot_id, capture.color[last])
        self._publish_state(robot_id, force_write=replan)
        # Only the primary worker draws clouds (its 3D view, its Foxglove server); another worker's events
        # reach viewers as {shape, dtype} anyway, so it spends nothing on a cloud nobody gets. Nor does the
        # primary when nothing in it draws (no 3D view, no Foxglove, no recorder: ≈ 3 ms a 640×360 frame).
        registry = getattr(self.services, "registry", None)
        want_arrays = (registry is None or registry.primary) and events.wants_arrays()
        want_cloud = bool(self.settings.live_cloud_points) and want_arrays
        points_W, colors = (display_cloud(capture, last, self.settings.live_cloud_points, seed=seq)
                            if want_cloud else (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)))
        events.publish("live.frame", {
            "robot_id": robot_id, "seq": seq, "door_id": door_id,
            "estimate": _with_pixel_array(estimate_json, estimate), "replan": replan,
            "replanned": replan, "fps": self._states[robot_id].get("fps"),
            "X_WC": capture.camera_pose(last).tolist(), "M": M, "a": a, "points_W": points_W, "colors": colors,
            "prior_X_WH": cmp.get("prior_X_WH"), "distance_m": cmp.get("distance_m"),
            "K": capture.K.tolist(), "image_size": [capture.width, capture.height],
            # the colour frame for this process's 3D view (its camera frustum); {shape, dtype} beyond it
            "color": capture.color[last] if want_arrays else None,
            "timestamp": None if capture.timestamp is None else float(capture.timestamp[last])})
        if with_pixels and estimate is not None:
            estimate_json = estimate.to_json()
        return {"type": "result", "seq": seq, "robot_id": robot_id, "door_id": door_id, "estimate": estimate_json,
                "error": error, "replan": replan, "distance_m": cmp.get("distance_m"),
                "angle_rad": cmp.get("angle_rad"), "se3_distance_m": cmp.get("se3_distance_m"),
                "replans": self._states[robot_id]["replans"], "process_ms": round(elapsed_ms, 2),
                "frame": frame, "dropped": self._states[robot_id].get("dropped", 0)}

    def apply_state(self, robot_id: int | None, message: dict, trial_id: int | None = None) -> dict:
        """A robot's state message (``parse_state_message``): folded into the robot's live state and
        published as ``robot.state`` (written to its row at most every ``live_state_write_period_s``).
        With ``trial_id`` it is a simulated trial's telemetry (``app.services.trials``): published with
        ``trial_id`` and ``simulated: true`` only, so a simulation never overwrites a real robot's
        last known pose. Returns the checked sample."""
        sample = parse_state_message(message)
        if trial_id is not None:
            events.publish("robot.state", {"robot_id": robot_id, "trial_id": trial_id, "simulated": True, **sample})
            return sample
        with self._lock:
            state = self._states.setdefault(robot_id, {"frames": 0, "replans": 0})
            state.update(sample, last_state_at=_iso(), state_messages=state.get("state_messages", 0) + 1)
        self._publish_state(robot_id)
        return sample

    def _choose_door(self, session, robot, hint: int | None, capture: Capture) -> DoorRow | None:
        """The door a frame is detected against: the stream's hint, else the robot's target door, else the
        map door whose handle is nearest the camera (within 5 m). ``robot``: its target_door_id and map_id."""
        for door_id in (hint, robot.target_door_id):
            if door_id is not None:
                row = session.get(DoorRow, door_id)
                if row is not None:
                    return row
        q = select(DoorRow)
        if robot.map_id is not None:
            q = q.where(DoorRow.map_id == robot.map_id)
        p_WC = capture.camera_pose(capture.n_frames - 1)[:3, 3]
        best, best_d = None, 5.0  # metres: farther doors are not what the camera looks at
        for row in session.scalars(q.limit(500)):
            for X in _handle_positions(row.spec):
                d = float(np.linalg.norm(X - p_WC))
                if d < best_d:
                    best, best_d = row, d
        return best

    def _schedule_replan(self, robot_id, door_id, spec, face, X_WH_new, M, a) -> None:
        with self._lock:
            if robot_id in self._replanning or M is None or face is None:
                return
            self._replanning.add(robot_id)
        self._replan_pool.submit(self._replan, robot_id, door_id, spec, face, X_WH_new, M, a)

    def replan(self, robot_id: int, door_id: int, spec: dict, face: str, X_WH_new: np.ndarray, M, a) -> dict:
        """The plan for a live estimate that tripped the rule: PLAN's ``replan_if_needed`` from the current
        waypoint of the robot's plan in progress for this door (``plan_in_progress``), else, with none, a
        fresh plan from the robot's current base pose M. Returns {"mode", "plan_id" | None, ...}."""
        from app.api.routes.plans import build_and_store
        from app.services import planning as plan_svc

        with self.session_factory() as s:
            door_row, robot_row = s.get(DoorRow, door_id), s.get(RobotRow, robot_id)
            if door_row is None or robot_row is None:
                return {"mode": "none", "plan_id": None}
            active = plan_svc.plan_in_progress(s, robot_id, door_row)
            extra = {"X_WH_estimate": np.asarray(X_WH_new, dtype=float).tolist()}
            if active is not None:
                previous, t_now = active
                X_WH_planned = plan_svc.planned_X_WH(previous, door_row.spec, face)
                door = parse_door_spec(applied_spec(spec, face, X_WH_planned, "handle"))  # its handle where planned
                plan_svc.robot_model(robot_row.urdf)  # a bad URDF fails here, before the planner process
                result, seconds, start, planned_door = plan_svc.replan_mid_trajectory(
                    previous, t_now, X_WH_planned, X_WH_new, door, face,
                    robot_row.urdf, self.services.occupancy_for(s, door_row.map_id),
                    plan_svc.make_plan_config((previous.request or {}).get("config") or {},
                                              time_limit_s=self.settings.plan_time_limit_s),
                    self.settings.replan_xi_m, self.settings.replan_w_m_per_rad, plans=self.services.plans)
                if result is None:  # within xi of what the running plan was built for: it stays
                    return {"mode": "kept", "plan_id": previous.id}
                extra.update(mode="mid-trajectory", replanned_from=previous.id, t_now=round(t_now, 4),
                             start_phase=start.phase)
                row = build_and_store(self.services, s, door_row, face=face, robot_row=robot_row,
                                      base_start=np.asarray(start.base_xytheta, dtype=float).tolist(),
                                      q_start=np.asarray(start.a, dtype=float).tolist(),
                                      config_overrides=(previous.request or {}).get("config") or {}, trigger="replan",
                                      door_spec=planned_door, extra_request=extra, result=(result, seconds))
            else:
                extra["mode"] = "fresh"
                row = build_and_store(self.services, s, door_row, face=face, robot_row=robot_row,
                                      base_start=plan_svc.planar_from_M(M), q_start=a, config_overrides={},
                                      trigger="replan", door_spec=parse_door_spec(applied_spec(spec, face, X_WH_new,
                                                                                               "handle")),
                                      extra_request=extra)
            return {"mode": extra["mode"], "plan_id": row.id, "status": row.status, "reason": row.reason}

    def _replan(self, robot_id, door_id, spec, face, X_WH_new, M, a) -> None:
        try:
            outcome = self.replan(robot_id, door_id, spec, face, X_WH_new, M, a)
            with self._lock:
                state = self._states.setdefault(robot_id, {})
                state["last_replan_mode"] = outcome["mode"]
                if outcome.get("plan_id") is not None:
                    state["last_plan_id"] = outcome["plan_id"]
        except Exception as exc:  # replanning is best effort on the live path; the reason is kept in the state
            log.info("live replan for robot %s failed: %s", robot_id, exc)
            with self._lock:
                self._states.setdefault(robot_id, {})["last_replan_error"] = str(getattr(exc, "detail", exc))
        finally:
            with self._lock:
                self._replanning.discard(robot_id)

    def _store_jpeg(self, robot_id: int, rgb: np.ndarray) -> None:
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
        if ok:
            data = jpeg.tobytes()
            with self._lock:
                self._jpeg[robot_id] = data
            # for the other workers: written beside, then renamed over, so a reader never sees half a frame
            path = self._jpeg_path(robot_id)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}")
            tmp.write_bytes(data)
            os.replace(tmp, path)

    def _publish_state(self, robot_id: int, force_write: bool = False) -> None:
        with self._lock:
            state = {k: v for k, v in self._states.get(robot_id, {}).items() if not k.startswith("_")}
            due = force_write or time.monotonic() - self._last_write.get(robot_id, 0.0) >= \
                self.settings.live_state_write_period_s
            if due:
                self._last_write[robot_id] = time.monotonic()
        if due:
            values = {"state": state}
            if state.get("M") is not None:
                values["M"] = state["M"]
            if state.get("a") is not None:
                values["a"] = state["a"]
            # Telemetry, not an edit: a Core UPDATE leaves the row's version (and editors' If-Match) alone.
            with self.session_factory() as s:
                s.execute(update(RobotRow).where(RobotRow.id == robot_id).values(**values))
                s.commit()
        events.publish("robot.state", {"robot_id": robot_id, **state})

    def shutdown(self) -> None:
        self._replan_pool.shutdown(wait=False, cancel_futures=True)
        self.frame_pool.shutdown(wait=False, cancel_futures=True)


def _with_pixel_array(estimate_json: dict | None, estimate) -> dict | None:
    """The estimate a ``live.frame`` event carries: ``cluster_uv`` as the (N, 2) array it is, so the
    subscribers in this process draw it, and the bus and the /api/live sockets summarise it as
    ``{shape, dtype}`` like every large array."""
    if estimate_json is None or estimate is None or estimate.cluster_uv is None:
        return estimate_json
    return dict(estimate_json, cluster_uv=np.asarray(estimate.cluster_uv))


def _handle_positions(spec: dict) -> list[np.ndarray]:
    X_WD = np.asarray(spec["X_WD"], dtype=float)
    return [(X_WD @ np.asarray(h["X_DH"], dtype=float))[:3, 3] for h in spec.get("handles", [])]


def _iso() -> str:
    return datetime.now(timezone.utc).isoformat()


class ViewerHub:
    """Fans events out to /api/live sockets as JSON (arrays summarised as their shape)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._viewers: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue, frozenset]] = []
        self._unsubscribe = events.subscribe(self._on_event, summarises_arrays=True)

    def add(self, loop, queue: asyncio.Queue, kinds: frozenset) -> None:
        with self._lock:
            self._viewers.append((loop, queue, kinds))

    def remove(self, queue: asyncio.Queue) -> None:
        with self._lock:
            self._viewers = [v for v in self._viewers if v[1] is not queue]

    def _on_event(self, kind: str, payload: dict) -> None:
        with self._lock:
            targets = [v for v in self._viewers if not v[2] or kind in v[2]]
        if not targets:
            return
        text = json.dumps({"kind": kind, "payload": events.jsonable(payload)}, default=str)
        for loop, queue, _ in targets:
            try:
                loop.call_soon_threadsafe(_offer, queue, text)
            except RuntimeError:  # the viewer's loop is closed
                self.remove(queue)

    def close(self) -> None:
        self._unsubscribe()


def _offer(queue: asyncio.Queue, text: str) -> None:
    if queue.full():  # a slow viewer loses the oldest events, never stalls the robot
        try:
            queue.get_nowait()
        except asyncio.QueueEmpty:
            pass
    queue.put_nowait(text)
