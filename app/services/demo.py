"""``doorkit serve --demo``: seed an empty database with maps/office (map, walls, doors) and a robot,
then stream a simulated robot into the running server so the console is live with no further step."""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import func, select

from app.db.models import DoorRow, MapRow, RobotRow
from app.services import maps as map_io
from app.services.doors import canonical_spec
from app.services.storage import blob_transaction

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoDoor:
    """A seeded door as the demo's captures need it (read before the seeding session closes)."""

    id: int
    name: str
    spec: dict


# The demo base's footprint (pipeline/robot/urdf/xarm7_mecanum.yaml: 0.60 x 0.50 m) and a clearance margin.
DEMO_FOOTPRINT_M = (0.60, 0.50)
DEMO_CLEARANCE_M = 0.05


def footprint_is_free(occupancy, X_WM: np.ndarray, footprint_m=DEMO_FOOTPRINT_M,
                      margin_m: float = DEMO_CLEARANCE_M) -> bool:
    """Whether the base's rectangle (grown by margin_m) at X_WM covers only known free cells of the map."""
    length, width = footprint_m[0] / 2 + margin_m, footprint_m[1] / 2 + margin_m
    step = occupancy.resolution_m / 2
    a, b = np.meshgrid(np.linspace(-length, length, int(np.ceil(2 * length / step)) + 1),
                       np.linspace(-width, width, int(np.ceil(2 * width / step)) + 1))
    X_WM = np.asarray(X_WM, dtype=float)
    p_W = np.stack([a.ravel(), b.ravel()], axis=1) @ X_WM[:2, :2].T + X_WM[:2, 3]
    rc = occupancy.world_to_grid(p_W)
    H, W = occupancy.occupancy.shape
    if not np.all((rc[:, 0] >= 0) & (rc[:, 0] < H) & (rc[:, 1] >= 0) & (rc[:, 1] < W)):
        return False
    values = occupancy.occupancy[rc[:, 0], rc[:, 1]]
    return bool(np.all((values >= 0) & (values < occupancy.free_thresh)))


def demo_base_poses(source, X_WD: np.ndarray) -> list[np.ndarray]:
    """The base poses X_WM the simulated robot streams when its scene is placed on a door at X_WD."""
    from app.robot_client import base_pose_under_camera

    source.relocate(X_WD)
    return [base_pose_under_camera(source.X_W_scene @ X_WC) for X_WC in source.X_WC_scene]


def choose_demo_door(occupancy, specs: list[dict], seed: int) -> tuple[int, list | None]:
    """Index of the first door on which the demo robot (``SimFrameSource(seed)``, its camera on the scene's
    side of the door) stands in free space at every view, and its first (farthest) base pose X_WM.

    The scene is placed on the door by X_WD, so the camera's side follows the scene; a door whose that side
    is outdoors or a small landing (the map's edge) would put the robot in a wall, and every live replan
    would be refused. Falls back to the first door (and the pose 1.2 m in front of it) without the simulator.
    """
    if not specs:
        return 0, None
    try:
        from app.robot_client import SimFrameSource

        source = SimFrameSource(seed=seed)
    except ImportError:
        return 0, _base_facing(specs[0])
    for i, spec in enumerate(specs):
        poses = demo_base_poses(source, np.asarray(spec["X_WD"], dtype=float))
        if all(footprint_is_free(occupancy, X_WM) for X_WM in poses):
            return i, poses[0].tolist()
    log.warning("demo: no door of the map leaves the simulated robot free space; using the first")
    return 0, _base_facing(specs[0])


def seed_demo(session_factory, blobs, map_dir: Path, seed: int = 0) -> dict:
    """Import the sample map once (an empty database only); returns the ids the demo robot uses.

    ``seed`` is the demo robot's (``DEMO_SEED``): the target door is one where that simulated robot's
    base poses are free in the map (``choose_demo_door``)."""
    map_dir = Path(map_dir)
    with session_factory() as s:
        if s.scalar(select(func.count()).select_from(MapRow)):
            robot = s.scalars(select(RobotRow).order_by(RobotRow.id)).first()
            door_id = robot.target_door_id if robot else s.scalar(select(func.min(DoorRow.id)))
            return {"seeded": False, "robot_id": robot.id if robot else None, "door_id": door_id}
        yaml_path = next(iter(sorted(map_dir.glob("*.yaml"))), None)
        if yaml_path is None:
            raise ValueError(f"demo_map_dir: no map YAML in {map_dir}")
        yaml_text = yaml_path.read_text()
        image_name = re.search(r"^\s*image\s*:\s*['\"]?([^'\"\n#]+?)['\"]?\s*$", yaml_text, re.MULTILINE).group(1)
        image_bytes = (yaml_path.parent / image_name.strip()).read_bytes()
        occupancy_map, fmt = map_io.load_uploaded_map(yaml_text.encode(), image_bytes)
        walls = []
        if (map_dir / "walls.json").exists():
            walls = map_io.parse_walls(json.loads((map_dir / "walls.json").read_text()))
        H, W = occupancy_map.occupancy.shape
        with blob_transaction(blobs, session_factory) as writes:
            ref = writes.put(image_bytes, fmt)
            map_row = MapRow(name=yaml_path.stem, resolution_m=float(occupancy_map.resolution_m),
                             origin_xyyaw=[float(v) for v in occupancy_map.origin_xyyaw],
                             occupied_thresh=float(occupancy_map.occupied_thresh),
                             free_thresh=float(occupancy_map.free_thresh), negate=bool(occupancy_map.negate),
                             mode=str(occupancy_map.mode), width_px=int(W), height_px=int(H), image_format=fmt,
                             image_sha256=ref.sha256, walls=walls)
            s.add(map_row)
            s.flush()
            doors = []
            for path in sorted((map_dir / "doors").glob("*.json")):
                spec = canonical_spec(json.loads(path.read_text()))
                doors.append(DoorRow(map_id=map_row.id, name=spec["name"], spec=spec))
            s.add_all(doors)
            s.flush()
            index, M = choose_demo_door(occupancy_map, [d.spec for d in doors], seed)
            target = doors[index] if doors else None
            robot = RobotRow(name="demo-robot", urdf="default", map_id=map_row.id,
                             target_door_id=target.id if target else None, M=M, a=None,
                             camera_mount={"parent_frame": "camera_color_optical_frame",
                                           "X_PC": np.eye(4).tolist()},
                             state={"connected": False, "frames": 0, "replans": 0, "fps": 0.0})
            s.add(robot)
            s.commit()
        log.info("demo: imported %s with %d doors, robot %s", yaml_path.name, len(doors), robot.id)
        ids = {"seeded": True, "robot_id": robot.id, "door_id": target.id if target else None}
        door_rows = [DemoDoor(d.id, d.name, d.spec) for d in doors]
        map_id = map_row.id
        ids.update(map_id=map_id, demo_doors=door_rows)
    return ids


def start_demo_captures(session_factory, blobs, ids: dict, display_points: int) -> threading.Thread | None:
    """Render and store the demo's captures (``app.services.demo_captures``) on a thread, when this start
    seeded the database: the server answers meanwhile (a few seconds of rendering on a busy 2-core machine), and each stored capture
    is announced (``capture.created`` without a cloud), so an open console lists it at once."""
    if not ids.get("seeded"):
        return None

    def work():
        try:
            from app.services import events
            from app.services.demo_captures import seed_demo_captures

            for capture_id, map_id in seed_demo_captures(session_factory, blobs, ids["demo_doors"], ids["map_id"],
                                                         ids["door_id"], display_points):
                events.publish("capture.created", {"capture_id": capture_id, "map_id": map_id, "robot_id": None})
        except Exception as exc:  # noqa: BLE001 — the demo serves without them; say why
            log.warning("demo: no simulated captures (%s)", exc)

    thread = threading.Thread(target=work, name="doorkit-demo-captures", daemon=True)
    thread.start()
    return thread


def _base_facing(spec: dict, distance_m: float = 1.2) -> list:
    """A base pose X_WM 1.2 m in front of the first handle, facing it."""
    X_WD = np.asarray(spec["X_WD"], dtype=float)
    handle = spec["handles"][0] if spec.get("handles") else None
    sign = 1.0 if handle is None or handle["face"] == "+y" else -1.0
    p = X_WD @ (np.asarray(handle["X_DH"], dtype=float)[:, 3] if handle else np.array([0.45, 0, 1, 1.0]))
    n = X_WD[:3, :3] @ np.array([0.0, sign, 0.0])
    base = p[:3] + distance_m * n
    yaw = float(np.arctan2(-n[1], -n[0]))
    c, si = np.cos(yaw), np.sin(yaw)
    return [[c, -si, 0.0, float(base[0])], [si, c, 0.0, float(base[1])], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


class DemoRobot:
    """The simulated robot client, in a thread, connected to this server once it answers."""

    def __init__(self, base_url: str, robot_id: int, door_id: int | None, rate_hz: float, seed: int,
                 token: str | None, adopt_door: bool = True):
        self.base_url, self.robot_id, self.door_id, self.adopt_door = base_url, robot_id, door_id, adopt_door
        self.rate_hz, self.seed, self.token = rate_hz, seed, token
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._run, name="doorkit-demo-robot", daemon=True)

    def start(self) -> "DemoRobot":
        self.thread.start()
        return self

    def stop(self) -> None:
        self.stop_event.set()

    def _run(self) -> None:
        from app.robot_client import SimFrameSource, adopt_door_spec, stream_frames

        deadline = time.monotonic() + 60
        while not self.stop_event.is_set() and time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.base_url}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        while not self.stop_event.is_set():
            try:
                source = SimFrameSource(seed=self.seed)
                if self.adopt_door and self.door_id is not None:
                    door = adopt_door_spec(self.base_url, self.door_id, source, self.token, write_spec=True)
                    log.info("demo: door %s takes the simulated scene's dims and handles (version %s)",
                             self.door_id, door["version"])
                    self.adopt_door = False  # once: a reconnect must not overwrite edits made meanwhile
                stream_frames(self.base_url, self.robot_id, source, rate_hz=self.rate_hz, token=self.token,
                              door_id=self.door_id, stop_event=self.stop_event)
            except Exception as exc:  # keep the demo alive across server hiccups; say why
                log.warning("demo robot: %s; retrying in 3 s", exc)
                self.stop_event.wait(3.0)
