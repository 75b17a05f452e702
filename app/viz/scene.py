"""The console's 3D view: a viser server on its own port, fed by the app's in-process events.

``start_viser(host, port, settings)`` starts it (the API's lifespan calls it when
``settings.viser_enabled``); the console embeds it in an iframe. The scene shows the map's floor
and walls, each door (leaf, hinge axis, swing arc, a-priori handle frames), the robot from its
URDF at M with the arm at a, the latest capture's cloud (plane inliers tinted, handle cluster
highlighted), estimated vs a-priori handle frames, and the latest plan as a path with the robot
animated along it (timeline slider, play / pause).

Dragged a-priori poses (transform controls, per viewer, and with a service token only for a viewer
that presented the operator's token: ``door_layer``) are written back over HTTP to the app's own REST
API, with that viewer's credential, rather than through the service layer: the write then takes the
same path as any client's — validation, auth token, optimistic locking (If-Match → 409 on a stale version), one transaction,
and the ``door.changed`` event that redraws every view — and the viewer never holds a database
session of its own.

Events are queued and drawn by one worker thread, so a publisher never waits on the viewer;
``live.frame`` events are coalesced (only the newest is drawn) so a slow browser cannot build a
backlog.
"""

from __future__ import annotations

import hmac
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

import viser

from app.viz import shapes
from app.viz.camera import CameraPose, WallMap, door_points_W, frame_points
from app.viz.cloud_layer import CloudLayer
from app.viz.door_layer import DoorLayer, wxyz_pos
from app.viz.live_camera import show_live_camera
from app.viz.trial_playback import TrialView
from pipeline.geometry.se3 import rotation_to_quat_wxyz, rot_z

log = logging.getLogger("doorkit.viz")

__all__ = ["SceneConfig", "DoorkitScene", "start_viser", "find_robot_urdf"]

REPO_ROOT = Path(__file__).resolve().parents[2]
URDF_DIR = REPO_ROOT / "pipeline" / "robot" / "urdf"

WALL_COLOR = (150, 150, 160)
BASE_PATH_COLOR = (30, 170, 90)
EE_PATH_COLOR = (250, 160, 20)


@dataclass(frozen=True)
class SceneConfig:
    """Display settings (units in names). ``seed`` fixes the display subsample."""

    max_display_points: int = 200_000
    float16_tolerance_m: float = 0.002
    point_size_m: float = 0.008
    plane_tint_tol_m: float = 0.012
    cluster_radius_m: float = 0.09
    wall_height_m: float = 2.2
    max_wall_cells: int = 4_000
    play_rate_hz: float = 30.0
    trial_live_hold_s: float = 2.0  # other robots' poses wait this long after a trial's last sample
    http_timeout_s: float = 10.0
    seed: int = 0


def find_robot_urdf() -> Path | None:
    """PLAN's robot URDF: ``pipeline.robot.model.load_default_robot().urdf_path`` if importable,
    else the first ``*.urdf`` under ``pipeline/robot/urdf/``; None when there is none yet."""
    try:  # PLAN's model knows which file is the robot
        from pipeline.robot.model import load_default_robot  # noqa: PLC0415

        path = Path(load_default_robot().urdf_path)
        if path.is_file():
            return path
    except Exception as exc:  # noqa: BLE001 — any failure: fall back to the folder
        log.debug("load_default_robot unavailable: %s", exc)
    if URDF_DIR.is_dir():
        found = sorted(URDF_DIR.rglob("*.urdf"))
        if found:
            return found[0]
    return None


def _wall_segments(walls: list[dict] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Segments of named wall polylines: starts (K, 2), ends (K, 2), thickness (K,) [m] (0.1 if unset)."""
    starts, ends, thick = [], [], []
    for wall in walls or []:
        pts = np.asarray(wall.get("points", []), dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] >= 2:
            starts.append(pts[:-1])
            ends.append(pts[1:])
            thick.append(np.full(len(pts) - 1, float(wall.get("thickness") or 0.1)))
    if not starts:
        return None
    return np.concatenate(starts), np.concatenate(ends), np.concatenate(thick)



class DoorkitScene(DoorLayer, CloudLayer):
    """The viser scene and its state. Thread-safe: public methods may be called from any thread."""

    def __init__(self, server: viser.ViserServer, *, api_base_url: str | None = None,
                 check_token: Callable[[str], bool] | None = None, urdf_path: Path | None = None,
                 config: SceneConfig = SceneConfig()) -> None:
        """``check_token``: with a service token, whether a token a viewer presents is the operator's
        (a viewer edits only after presenting it, and its writes carry it); None: open writes."""
        self.server = server
        self.config = config
        self.api_base_url = api_base_url.rstrip("/") if api_base_url else None
        self.check_token = check_token
        self._lock = threading.RLock()
        self._doors: dict[str, dict] = {}  # door_id -> {"spec", "version", "map_id"}
        self._editors: dict[int, Any] = {}  # viser client id -> its editing state (door_layer._Editor)
        self._plan: dict | None = None
        self._plan_t = 0.0
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._queue: queue.Queue = queue.Queue()
        self._live_latest: dict | None = None
        self._live_wakeup = threading.Event()
        self._unsubscribe: Callable[[], None] | None = None
        self.counters: dict[str, int] = {"cloud_sends": 0, "live_updates": 0, "plan_sends": 0,
                                          "door_sends": 0, "writes_ok": 0, "writes_failed": 0, "cursor_moves": 0,
                                          "edits_refused": 0, "play_ticks": 0}
        self.last_write: dict | None = None
        self.last_cloud_precision: str | None = None
        self._map_id: Any = None
        self._walls: WallMap | None = None  # what the view draws as walls, for the camera's sight lines
        self.camera_pose: CameraPose | None = None  # where the view looks (new viewers are put there)

        server.scene.set_up_direction("+z")
        server.scene.add_grid("/grid", width=20.0, height=20.0, cell_size=0.5, plane="xy",
                              position=(0.0, 0.0, -0.002), visible=False)
        self._build_gui()
        self.trial_view = TrialView(self, config.play_rate_hz)
        self._trial_live_until = 0.0  # monotonic time until which a streaming trial owns the drawn robot
        self.robot_urdf_path = urdf_path if urdf_path is not None else find_robot_urdf()
        self._urdf = None
        self._arm_joint_index: np.ndarray | None = None
        self._robot_note = ""
        self._load_robot()

        self._worker = threading.Thread(target=self._work, name="viser-scene", daemon=True)
        self._worker.start()
        self._live_worker = threading.Thread(target=self._live_work, name="viser-live", daemon=True)
        self._live_worker.start()
        self._player = threading.Thread(target=self._play_loop, name="viser-play", daemon=True)
        self._player.start()
        server.on_client_connect(self._client_connected)
        server.on_client_disconnect(lambda client: self._drop_editor(client.client_id))

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        self._status_md = gui.add_markdown("**doorkit** 3D view")
        with gui.add_folder("Plan timeline"):
            self._time_slider = gui.add_slider("t [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0,
                                               disabled=True)
            self._play_button = gui.add_button("Play", disabled=True)
            self._pause_button = gui.add_button("Pause", disabled=True)
            self._phase_md = gui.add_markdown("no plan yet")

        @self._time_slider.on_update
        def _(_event) -> None:
            if not self._playing.is_set():
                self.set_time(float(self._time_slider.value), from_slider=True)

        @self._play_button.on_click
        def _(_event) -> None:
            self.play()

        @self._pause_button.on_click
        def _(_event) -> None:
            self.pause()

    def _set_status(self) -> None:
        lines = ["**doorkit** 3D view", ""]
        lines.append(f"- robot: {self._robot_note}")
        lines.append(f"- doors: {len(self._doors)}")
        if self._plan is not None:
            p = self._plan
            lines.append(f"- plan {p['id']}: {'ok' if p['ok'] else 'refused'}"
                         + ("" if p["ok"] else f" ({p['reason']})"))
        self._status_md.content = "\n".join(lines)

    # ------------------------------------------------------------------ robot
    def _load_robot(self) -> None:
        path = self.robot_urdf_path
        if path is None:
            self._robot_note = "no URDF in pipeline/robot/urdf/ yet — robot not shown"
            self._set_status()
            return
        try:
            import yourdfpy  # noqa: PLC0415
            from viser.extras import ViserUrdf  # noqa: PLC0415

            urdf = yourdfpy.URDF.load(str(path), mesh_dir=str(path.parent), build_scene_graph=True,
                                      load_meshes=True, build_collision_scene_graph=False,
                                      load_collision_meshes=False)
            self._robot_frame = self.server.scene.add_frame("/robot", show_axes=False)
            self._urdf = ViserUrdf(self.server, urdf, root_node_name="/robot")
            names = list(self._urdf.get_actuated_joint_names())
            self._actuated_names = names
            self._arm_joint_index = self._arm_joints(names)
            self._robot_note = f"{path.name} ({len(names)} actuated joints)"
        except Exception as exc:  # noqa: BLE001 — a broken URDF must not take the app down
            log.warning("robot URDF %s not shown: %s", path, exc)
            self._urdf = None
            self._robot_note = f"URDF {path.name} could not be loaded ({exc}) — robot not shown"
        self._set_status()

    @staticmethod
    def _arm_joints(names: list[str]) -> np.ndarray:
        """Indices of the 7 arm joints among the URDF's actuated joints.

        PLAN's model names them (``RobotModel.arm_joint_names``) when available; otherwise the
        actuated joints that are not wheels/base, in URDF order.
        """
        try:
            from pipeline.robot.model import load_default_robot  # noqa: PLC0415

            arm = list(getattr(load_default_robot(), "arm_joint_names", []))
            if len(arm) == 7 and all(n in names for n in arm):
                return np.array([names.index(n) for n in arm])
        except Exception:  # noqa: BLE001
            pass
        skip = ("wheel", "roller", "base", "caster", "gripper", "finger")
        idx = [i for i, n in enumerate(names) if not any(s in n.lower() for s in skip)]
        return np.array(idx[:7])

    def set_robot(self, X_WM: np.ndarray | None = None, a: np.ndarray | None = None) -> None:
        """Place the robot: base pose X_WM (4, 4) (or (3,) planar x, y, θ) and arm joints a (7,)."""
        if self._urdf is None:
            return
        with self._lock:
            if X_WM is not None:
                X_WM = np.asarray(X_WM, dtype=np.float64)
                if X_WM.shape == (3,):
                    X_WM = shapes.base_pose_to_X_WM(X_WM)
                wxyz, pos = wxyz_pos(X_WM)
                self._robot_frame.wxyz = wxyz
                self._robot_frame.position = pos
            if a is not None:
                cfg = np.zeros(len(self._actuated_names))
                a = np.asarray(a, dtype=np.float64).reshape(-1)
                n = min(len(self._arm_joint_index), a.size)
                cfg[self._arm_joint_index[:n]] = a[:n]
                self._urdf.update_cfg(cfg)

    # ------------------------------------------------------------------ map
    def show_map(self, occupancy: np.ndarray, resolution_m: float, origin_xyyaw: np.ndarray,
                 walls: list[dict] | None = None, occupied_thresh: float = 0.65) -> None:
        """Floor (the occupancy image) and walls (occupied cells as blocks, named polylines as lines).

        occupancy (H, W) in [0, 1] (1 = occupied) or -1 unknown; row 0 = top of the map image.
        """
        occupancy = np.asarray(occupancy, dtype=np.float64)
        H, W = occupancy.shape
        x0, y0, yaw = (float(v) for v in origin_xyyaw)
        grey = np.where(occupancy < 0, 205, np.clip(255 - occupancy * 255, 0, 255)).astype(np.uint8)
        image = np.repeat(grey[:, :, None], 3, axis=2)
        # The image node is centred on its position, its +x right and +y up in the image.
        R = rot_z(yaw)
        centre = np.array([x0, y0, 0.0]) + R @ np.array([W * resolution_m / 2, H * resolution_m / 2, 0.0])
        with self._lock:
            self.server.scene.add_image("/map/floor", image, render_width=W * resolution_m,
                                        render_height=H * resolution_m, format="png",
                                        wxyz=rotation_to_quat_wxyz(R), position=centre - [0, 0, 0.001])
            import trimesh  # noqa: PLC0415

            box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
            h = self.config.wall_height_m
            segments = _wall_segments(walls)
            occupied = occupancy > occupied_thresh  # map_server: p > occupied_thresh
            self._walls = WallMap(None if segments else occupied, float(resolution_m),
                                  np.asarray(origin_xyyaw, dtype=np.float64), segments, h)
            if segments:
                # named walls: one box per polyline segment (few instances, cheap to render)
                a, b, thickness = segments
                d = b - a
                length = np.linalg.norm(d, axis=1)
                yaw_seg = np.arctan2(d[:, 1], d[:, 0])
                positions = np.column_stack([(a + b) / 2, np.full(len(a), h / 2)])
                wxyz = np.stack([np.cos(yaw_seg / 2), np.zeros_like(yaw_seg), np.zeros_like(yaw_seg),
                                 np.sin(yaw_seg / 2)], axis=1)
                scales = np.column_stack([length + thickness, thickness, np.full(len(a), h)])
            else:
                # no named walls: occupied cells, merged into blocks so the instance count stays small
                centres, block_m, _ = shapes.occupied_cells_W(occupied, resolution_m, origin_xyyaw,
                                                              self.config.max_wall_cells)
                n = centres.shape[0]
                positions = np.column_stack([centres, np.full(n, h / 2)])
                wxyz = np.tile(rotation_to_quat_wxyz(R), (n, 1))
                scales = np.tile([block_m, block_m, h], (n, 1))
            if positions.shape[0]:
                self.server.scene.add_batched_meshes_simple(
                    "/map/walls", np.asarray(box.vertices, np.float32), np.asarray(box.faces, np.uint32),
                    batched_wxyzs=wxyz, batched_positions=positions, batched_scales=scales,
                    batched_colors=WALL_COLOR, opacity=0.6)
            else:
                self._remove("/map/walls")
            # until a door is framed, look at the map from above one long side: the whole floor in view
            # (a later map edit keeps whatever the viewers look at)
            if self.camera_pose is None:
                size = max(W, H) * resolution_m
                self.set_camera(CameraPose(centre + np.array([0.0, -0.55 * size, 0.7 * size]), centre, True))

    # ------------------------------------------------------------------ clouds and estimates
    # ------------------------------------------------------------------ plans
    def show_plan(self, plan_id: Any, plan: dict, ok: bool | None = None, reason: str | None = None,
                  colliding_part: str | None = None, door_id: Any = None, focus: bool = True) -> None:
        """Base path (green, on the floor), end-effector path (orange), robot animated along it;
        with ``focus``, every viewer's camera frames it."""
        waypoints = list(plan.get("waypoints", []))
        ok = bool(plan.get("ok", ok)) if ok is None else ok
        reason = plan.get("reason", reason) if reason is None else reason
        colliding_part = plan.get("colliding_part", colliding_part) if colliding_part is None else colliding_part
        with self._lock:
            self._plan = {"id": str(plan_id), "waypoints": waypoints, "ok": ok, "reason": reason or "",
                          "colliding_part": colliding_part, "door_id": None if door_id is None else str(door_id),
                          "face": plan.get("face")}
            if len(waypoints) >= 2:
                base = np.array([w["base_xytheta"] for w in waypoints], dtype=np.float64)
                p = np.column_stack([base[:, :2], np.full(len(base), 0.02)])
                self.server.scene.add_line_segments("/plan/base_path", np.stack([p[:-1], p[1:]], axis=1),
                                                    colors=BASE_PATH_COLOR, thickness=0.025)
                ee = np.array([np.asarray(w["X_WE"], dtype=np.float64)[:3, 3] for w in waypoints])
                self.server.scene.add_line_segments("/plan/ee_path", np.stack([ee[:-1], ee[1:]], axis=1),
                                                    colors=EE_PATH_COLOR, thickness=0.01)
            else:
                self._remove("/plan/base_path")
                self._remove("/plan/ee_path")
            if waypoints and focus:
                self._frame_plan(waypoints, door_id)
            duration = shapes.plan_duration(waypoints)
            has_motion = len(waypoints) >= 2 and duration > 0
            self._time_slider.max = max(duration, 0.01)
            self._time_slider.disabled = not has_motion
            self._play_button.disabled = not has_motion
            self._pause_button.disabled = not has_motion
            self._phase_md.content = (f"plan {plan_id}: {len(waypoints)} waypoints, {duration:.1f} s" if ok
                                      else f"plan {plan_id} **refused**: {reason}"
                                      + (f" (colliding part: {colliding_part})" if colliding_part else ""))
            self.counters["plan_sends"] += 1
            self._set_status()
        if waypoints:
            self.set_time(0.0)

    def set_time(self, t: float, from_slider: bool = False) -> None:
        """Put the robot where the plan has it at time t [s]."""
        with self._lock:
            plan = self._plan
            if plan is None or not plan["waypoints"]:
                return
            base, a, phase = shapes.interpolate_plan(plan["waypoints"], t)
            self._plan_t = float(np.clip(t, 0.0, shapes.plan_duration(plan["waypoints"])))
            if not from_slider:
                self._time_slider.value = round(self._plan_t, 2)
            self.set_robot(base, a)
            if plan.get("door_id") is not None:
                waypoints = plan["waypoints"]
                self.set_door_state(plan["door_id"], shapes.interpolate_door_angle(waypoints, self._plan_t),
                                    plan.get("face"),
                                    shapes.interpolate_door_angle(waypoints, self._plan_t, "handle_angle_rad"))
            self._phase_md.content = f"plan {plan['id']}: t = {self._plan_t:.2f} s, phase **{phase}**"

    @property
    def plan_time(self) -> float:
        return self._plan_t

    def play(self) -> None:
        with self._lock:
            if self._plan is not None and self._plan["waypoints"]:
                if self._plan_t >= shapes.plan_duration(self._plan["waypoints"]) - 1e-6:
                    self._plan_t = 0.0
                self.trial_view.pause()
                self._playing.set()

    def pause(self) -> None:
        """Stop playing; once this returns the play loop moves the clock no further (it checks the flag
        under the same lock it advances the clock under)."""
        with self._lock:
            self._playing.clear()

    def follow_cursor(self, plan_id: Any, t: float) -> bool:
        """Another viewer (the console's scrubber) moved plan ``plan_id`` to time t [s]: stop playing
        and show the robot there, fetching the plan from the API first if another one is on display.
        False when the plan cannot be had."""
        with self._lock:
            shown = self._plan is not None and self._plan["id"] == str(plan_id)
        if not shown:
            plan = self._fetch_plan(plan_id)
            if plan is None:
                return False
            self.show_plan(plan["id"], plan.get("result", {}), plan.get("status") == "ok", plan.get("reason"),
                           plan.get("colliding_part"), plan.get("door_id"))
        self.pause()
        self.set_time(t)
        self.counters["cursor_moves"] += 1
        return True

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def _play_loop(self) -> None:
        period = 1.0 / self.config.play_rate_hz
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(period)
            now = time.monotonic()
            dt, last = now - last, now
            self.counters["play_ticks"] += 1
            if not self._playing.is_set():
                continue
            with self._lock:
                if not self._playing.is_set():  # paused while this tick waited for the lock
                    continue
                plan = self._plan
                if plan is None or not plan["waypoints"]:
                    self._playing.clear()
                    continue
                t = self._plan_t + dt
                end = shapes.plan_duration(plan["waypoints"])
                if t >= end:
                    t = end
                    self._playing.clear()
                self.set_time(t)

    # ------------------------------------------------------------------ events
    def on_event(self, kind: str, payload: dict) -> None:
        """Subscriber for ``app.services.events``: queue, never block the publisher."""
        if kind == "live.frame":
            self._live_latest = payload
            self._live_wakeup.set()
        else:
            self._queue.put((kind, payload))

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """Block until every queued event is drawn (tests, benchmarks)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._queue.unfinished_tasks == 0 and self._live_latest is None:
                return True
            time.sleep(0.01)
        return False

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                kind, payload = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._dispatch(kind, payload)
            except Exception:  # noqa: BLE001 — one bad event must not stop the view
                log.exception("viser scene: drawing %s failed", kind)
            finally:
                self._queue.task_done()

    def _live_work(self) -> None:
        while not self._stop.is_set():
            if not self._live_wakeup.wait(timeout=0.2):
                continue
            self._live_wakeup.clear()
            payload, self._live_latest = self._live_latest, None
            if payload is None:
                continue
            try:
                self._draw_live(payload)
            except Exception:  # noqa: BLE001
                log.exception("viser scene: drawing live.frame failed")

    def _dispatch(self, kind: str, payload: dict) -> None:
        if kind == "map.changed":
            m = payload.get("map") or {}
            if payload.get("action") == "deleted":
                for name in ("/map/floor", "/map/walls", "/map/wall_lines"):
                    self._remove(name)
                return
            occupancy = payload.get("occupancy", m.get("occupancy"))
            if occupancy is None:
                occupancy = self._fetch_occupancy(payload.get("map_id", m.get("id")), m)
            if occupancy is None:
                return
            new_map_id = payload.get("map_id", m.get("id"))
            if new_map_id != self._map_id:
                with self._lock:
                    for door_id, entry in list(self._doors.items()):
                        if entry.get("map_id") not in (None, new_map_id):
                            self.remove_door(door_id)
            self._map_id = new_map_id
            self.show_map(np.asarray(occupancy), float(m["resolution_m"]), np.asarray(m["origin_xyyaw"]),
                          walls=m.get("walls"), occupied_thresh=float(m.get("occupied_thresh", 0.65)))
        elif kind == "door.changed":
            door_id = payload.get("door_id", payload.get("id"))
            other_map = self._map_id is not None and payload.get("map_id") not in (None, self._map_id)
            if payload.get("deleted") or payload.get("action") == "deleted" or payload.get("spec") is None or other_map:
                self.remove_door(door_id)
            else:
                self.show_door(door_id, payload["spec"], payload.get("version"), payload.get("map_id"))
        elif kind == "capture.created":
            points_W, colors = _points(payload.get("points_W")), _points(payload.get("colors"))
            if points_W is None and isinstance(payload.get("points_W"), dict):
                points_W, colors = self._fetch_cloud(payload.get("capture_id"))  # stored by another worker
            if points_W is not None:
                self.show_capture(payload.get("capture_id"), points_W, colors)
        elif kind == "detection.created":
            self.show_estimate(payload.get("estimate", {}), payload.get("prior_X_WH"), payload.get("capture_id"),
                               cluster_points_W=_points(payload.get("cluster_points_W")))
        elif kind == "plan.created":
            # a plan the live path built on its own does not take the camera from what the user looks at
            self.show_plan(payload.get("plan_id", payload.get("id")), payload.get("plan", {}),
                           payload.get("ok"), payload.get("reason"), payload.get("colliding_part"),
                           payload.get("door_id"), focus=payload.get("trigger") != "replan")
        elif kind == "view.focus":
            from_xy = payload.get("from_xy")
            self.frame_door(payload.get("door_id"), None if from_xy is None else np.asarray(from_xy, dtype=np.float64))
        elif kind == "plan.cursor":
            self.follow_cursor(payload.get("plan_id"), float(payload.get("t_s", 0.0)))
        elif kind == "robot.state":
            self._robot_state(payload)
        elif kind == "trial.replay":
            self.replay_trial(payload.get("trial_id"))
        elif kind == "trial.record":  # a record handed over in process (doorkit serve --trial DIR)
            self.trial_view.load(payload["record"], payload.get("label", "trial"))
        elif kind == "trial.finished":
            self.trial_view.show_outcome(payload.get("trial_id"), payload.get("result"), payload.get("error", ""))

    def _robot_state(self, payload: dict) -> None:
        """A robot's state (a streamed frame's or state message's pose, or a simulated trial's sample:
        ``trial_id`` set). While a trial streams, other robots' poses wait (the demo robot would yank
        the drawn robot back every second); while a plan or a record plays, only a trial moves it."""
        now = time.monotonic()
        if payload.get("trial_id") is not None:
            self._trial_live_until = now + self.config.trial_live_hold_s
        elif now < self._trial_live_until or self._playing.is_set() or self.trial_view.playing:
            return
        M = payload.get("M", payload.get("base_xytheta"))
        self.set_robot(None if M is None else np.asarray(M), payload.get("a"))
        door = payload.get("door")
        if door and door.get("door_id") is not None:
            self.set_door_state(door["door_id"], float(door.get("leaf_angle_rad") or 0.0), door.get("face"),
                                door.get("handle_position"))
        if payload.get("trial_id") is not None:
            self.trial_view.show_live(payload)

    def replay_trial(self, trial_id: Any) -> bool:
        """Load stored trial ``trial_id``'s record from the API (``record.npz`` + ``record.json``) and show
        it at t = 0 (Play runs it). False when it cannot be had."""
        import tempfile  # noqa: PLC0415

        from pipeline.execution.record import load_record  # noqa: PLC0415

        trial = self._api_get_or_none(f"/api/trials/{trial_id}", f"trial {trial_id}")
        npz = self._api_get_or_none(f"/api/trials/{trial_id}/record.npz", f"trial {trial_id} record")
        extra = self._api_get_or_none(f"/api/trials/{trial_id}/record.json", f"trial {trial_id} record")
        if trial is None or npz is None or extra is None:
            return False
        with tempfile.TemporaryDirectory(prefix="doorkit-trial-") as folder:
            (Path(folder) / "trial.npz").write_bytes(npz.content)
            (Path(folder) / "trial.json").write_bytes(extra.content)
            record = load_record(folder)
        self.trial_view.load(record, f"trial {trial_id}", stored_door_id=trial.json().get("door_id"))
        return True

    def _draw_live(self, payload: dict) -> None:
        # a frame streamed to another service worker comes without its cloud (docs/scaling.md): pose only
        if _points(payload.get("points_W")) is not None:
            self.update_live_cloud(_points(payload["points_W"]), _points(payload.get("colors")))
        if payload.get("estimate"):
            self.show_estimate(payload["estimate"], payload.get("prior_X_WH"), retint=False)
        show_live_camera(self.server.scene, payload)  # the frame on the camera's frustum, detection drawn
        M = payload.get("M")
        if M is not None and not (self._playing.is_set() or self.trial_view.playing
                                  or time.monotonic() < self._trial_live_until):
            self.set_robot(np.asarray(M), payload.get("a"))

    # ------------------------------------------------------------------ initial state from the API
    def _get_json(self, path: str) -> Any:
        import httpx  # noqa: PLC0415

        response = httpx.get(f"{self.api_base_url}{path}", timeout=self.config.http_timeout_s)
        response.raise_for_status()
        return response.json()

    def _fetch_cloud(self, capture_id: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        """A capture's display cloud from the API (a capture another service worker stored)."""
        if capture_id is None or not self.api_base_url:
            return None, None
        response = self._api_get_or_none(f"/api/captures/{int(capture_id)}/cloud?format=json&max_points=100000",
                                         f"capture {capture_id}'s cloud")
        if response is None:
            return None, None
        body = response.json()
        return np.asarray(body["points_W"], dtype=np.float32), np.asarray(body["colors"], dtype=np.uint8)

    def _api_get_or_none(self, path: str, what: str):
        """GET ``path`` from the API: the response, or None (logged) when there is no API or it fails."""
        if self.api_base_url is None:
            return None
        import httpx  # noqa: PLC0415

        try:
            response = httpx.get(f"{self.api_base_url}{path}", timeout=self.config.http_timeout_s)
            response.raise_for_status()
        except httpx.HTTPError as exc:
            log.warning("%s unavailable to the 3D view: %s", what, exc)
            return None
        return response

    def _fetch_plan(self, plan_id: Any) -> dict | None:
        """The API's PlanPublic of ``plan_id``, or None (no API, not found, unreachable)."""
        if plan_id is None:
            return None
        response = self._api_get_or_none(f"/api/plans/{plan_id}", f"plan {plan_id}")
        return None if response is None else response.json()

    def _fetch_occupancy(self, map_id: Any, meta: dict) -> np.ndarray | None:
        """Occupancy (H, W) p in [0, 1] from the API's map image (map_server's p = (255 - v) / 255)."""
        if map_id is None:
            return None
        import io  # noqa: PLC0415

        from PIL import Image  # noqa: PLC0415

        response = self._api_get_or_none(f"/api/maps/{map_id}/image.png", f"map {map_id} image")
        if response is None:
            return None
        grey = np.asarray(Image.open(io.BytesIO(response.content)).convert("L"), dtype=np.float64)
        return grey / 255.0 if meta.get("negate") else (255.0 - grey) / 255.0

    def sync_from_api(self, wait_s: float = 60.0) -> bool:
        """Draw what the API already holds (first map, its doors, the first robot's pose): the
        events only carry changes. Retries until the API answers or ``wait_s`` passes."""
        if self.api_base_url is None:
            return False
        import httpx  # noqa: PLC0415

        deadline = time.monotonic() + wait_s
        while not self._stop.is_set():
            try:
                maps = self._get_json("/api/maps")
                break
            except httpx.HTTPError:
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.5)
        else:
            return False
        try:
            map_id = None
            if maps:
                m = maps[0]
                map_id = m["id"]
                self.on_event("map.changed", {"map_id": map_id, "action": "created", "map": m})
            door_ids = []
            for door in self._get_json("/api/doors?limit=500"):
                if map_id is None or door.get("map_id") in (None, map_id):
                    door_ids.append(door["id"])
                    self.on_event("door.changed", {"door_id": door["id"], "map_id": door.get("map_id"),
                                                   "action": "created", "version": door["version"],
                                                   "spec": door["spec"]})
            robots = self._get_json("/api/robots")
            robot = robots[0] if robots else None
            if robot is not None and robot.get("M") is not None:
                self.on_event("robot.state", {"robot_id": robot["id"], "M": robot["M"], "a": robot.get("a")})
            # open on the door the robot is after (else the first), seen from the robot's side
            target = robot.get("target_door_id") if robot is not None else None
            focus = target if target in door_ids else (door_ids[0] if door_ids else None)
            if focus is not None:
                from_xy = None if robot is None or robot.get("M") is None else np.asarray(robot["M"])[:2, 3]
                self.on_event("view.focus", {"door_id": focus, "from_xy": from_xy})
        except (httpx.HTTPError, KeyError, ValueError) as exc:
            log.warning("3D view: initial sync from the API failed: %s", exc)
            return False
        return True

    # ------------------------------------------------------------------ helpers
    def frame_door(self, door_id: Any, from_xy: np.ndarray | None = None) -> CameraPose | None:
        """Point every viewer at door ``door_id`` (drawn already), from the side of ``from_xy`` (the
        robot) when given, from outside every wall; None when the door is not in the view."""
        entry = self._doors.get(str(door_id))
        if entry is None:
            return None
        spec = entry["spec"]
        facing = np.asarray(spec["X_WD"], dtype=np.float64)[:3, 1]
        if from_xy is None and self._urdf is not None:  # where the robot is drawn
            from_xy = np.asarray(self._robot_frame.position, dtype=np.float64)[:2]
        pose = frame_points(door_points_W(spec), self._walls, facing_W=facing, from_xy=from_xy)
        self.set_camera(pose)
        return pose

    def _frame_plan(self, waypoints: list[dict], door_id: Any) -> None:
        """Point every viewer at a plan's hand and base paths, from the side of its start."""
        points = ([np.asarray(w["X_WE"], dtype=np.float64)[:3, 3] for w in waypoints]
                  + [np.r_[np.asarray(w["base_xytheta"], dtype=np.float64)[:2], 0.0] for w in waypoints])
        entry = self._doors.get(str(door_id)) if door_id is not None else None
        facing = None if entry is None else np.asarray(entry["spec"]["X_WD"], dtype=np.float64)[:3, 1]
        start = np.asarray(waypoints[0]["base_xytheta"], dtype=np.float64)[:2]
        self.set_camera(frame_points(np.array(points), self._walls, facing_W=facing, from_xy=start))

    def set_camera(self, pose: CameraPose) -> None:
        """Every connected viewer's camera to ``pose``, and new viewers' (``initial_camera`` is also
        the view's "Reset view")."""
        self.camera_pose = pose
        eye, look_at = (tuple(float(v) for v in pose.eye), tuple(float(v) for v in pose.look_at))
        self.server.initial_camera.look_at = look_at
        self.server.initial_camera.position = eye
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        for client in self.server.get_clients().values():
            self._move_client_camera(client, pose)

    @staticmethod
    def _move_client_camera(client, pose: CameraPose) -> bool:
        """False while the client has not reported its camera yet (viser cannot move it then)."""
        try:
            client.camera.position  # noqa: B018 — raises until the browser has sent its camera
        except AssertionError:
            return False
        with client.atomic():
            client.camera.position = pose.eye
            client.camera.look_at = pose.look_at
        return True

    def _client_connected(self, client) -> None:
        """A new viewer: move its camera to the view's pose once it reports one. viser's initial
        camera alone is not enough: a browser whose first camera report crosses the server's
        initial-camera messages stays at viser's default pose (3, 3, 3), inside the office map's
        walls — what a new user of ``serve --demo`` saw. It also gets its own editing panel
        (``DoorLayer._add_editor``)."""
        self._add_editor(client)

        def place() -> None:
            deadline = time.monotonic() + 30.0
            while not self._stop.is_set() and time.monotonic() < deadline:
                pose = self.camera_pose
                if pose is not None and self._move_client_camera(client, pose):
                    return
                time.sleep(0.05)

        threading.Thread(target=place, name="viser-camera", daemon=True).start()

    def _remove(self, name: str) -> None:
        handle = self.server.scene.get_handle_by_name(name)
        if handle is not None:
            handle.remove()

    def node_names(self) -> list[str]:
        """Names of the scene nodes now in the scene (server-side view, for checks)."""
        return sorted(self.server.scene._handle_from_node_name.keys())  # noqa: SLF001

    def subscribe_to(self, subscribe: Callable[[Callable[[str, dict], None]], Any]) -> None:
        unsubscribe = subscribe(self.on_event)
        self._unsubscribe = unsubscribe if callable(unsubscribe) else None

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def stop(self) -> None:
        self._stop.set()
        if self._unsubscribe is not None:
            try:
                self._unsubscribe()
            except Exception:  # noqa: BLE001
                pass
        self.server.stop()


def _points(value: Any) -> np.ndarray | None:
    """An event's array (an ndarray, or lists from another worker), or None: absent, or only its
    ``{"shape", "dtype"}`` summary (the array itself stayed in the worker that published it)."""
    if value is None or isinstance(value, dict):
        return None
    return np.asarray(value)


def start_viser(host: str, port: int, settings: Any = None, trial_record: Any = None,
                trial_label: str = "trial") -> DoorkitScene:
    """Start the viser server on (host, port) and subscribe the scene to the app's events.

    ``settings`` (app.core.config.Settings) gives the app's own base URL for write-back
    (``public_base_url`` or ``host``/``port``) and ``api_token``, which viewers must present to edit
    (the view itself never writes with it); all optional. ``trial_record`` (a
    ``TrialRecord``): shown for playback once the API's map and doors are drawn (``serve --trial``).
    """
    server = viser.ViserServer(host=host, port=port, label="doorkit", verbose=False)
    base_url = None
    check_token = None
    if settings is not None:
        base_url = getattr(settings, "public_base_url", None) or getattr(settings, "base_url", None)
        if not base_url and getattr(settings, "port", None):
            app_host = getattr(settings, "host", "127.0.0.1")
            app_host = "127.0.0.1" if app_host in ("0.0.0.0", "::", "") else app_host
            base_url = f"http://{app_host}:{settings.port}"
        token = getattr(settings, "api_token", None)
        token = token.get_secret_value() if hasattr(token, "get_secret_value") else token
        if token:
            def check_token(presented: str, expected: bytes = token.encode()) -> bool:
                return hmac.compare_digest(presented.encode(), expected)
    base_url = base_url or getattr(settings, "demo_server_url", None)  # until Settings names its own URL
    scene = DoorkitScene(server, api_base_url=base_url, check_token=check_token)
    try:
        from app.services import events  # noqa: PLC0415

        scene.subscribe_to(events.subscribe)
    except ImportError as exc:
        log.warning("app.services.events not available, the 3D view gets no events: %s", exc)
    def sync() -> None:  # the HTTP server starts after the lifespan returns: sync in the background
        scene.sync_from_api()
        if trial_record is not None:  # after the map and doors: the record's door and camera win
            scene.on_event("trial.record", {"record": trial_record, "label": trial_label})

    threading.Thread(target=sync, name="viser-sync", daemon=True).start()
    return scene
