"""A robot-side client of ``WS /api/robots/{id}/stream``: frame sources (the simulator, a RealSense camera)
and the streaming loop used by ``doorkit sim-robot`` and the ``serve --demo`` robot."""

from __future__ import annotations

import io
import json
import logging
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import replace

import httpx
import numpy as np

from pipeline.geometry.se3 import invert, make_transform, rot_z
from pipeline.io.door_spec import door_spec_to_dict

log = logging.getLogger(__name__)


def frame_npz(arrays: dict, compressed: bool = False) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def base_pose_under_camera(X_WC: np.ndarray, setback_m: float = 0.35) -> np.ndarray:
    """A plausible base pose X_WM for a camera pose: on the floor, heading along the optical axis."""
    forward = X_WC[:3, 2].copy()
    forward[2] = 0.0
    norm = np.linalg.norm(forward)
    forward = forward / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    yaw = float(np.arctan2(forward[1], forward[0]))
    p = X_WC[:3, 3] - setback_m * forward
    return make_transform(rot_z(yaw), [p[0], p[1], 0.0])


def state_message(*, timestamp_s: float, X_WM: np.ndarray, a: np.ndarray, phase: str | None = None,
                  wrench: np.ndarray | None = None, gripper_width_m: float | None = None,
                  door: dict | None = None) -> dict:
    """A ``{"type": "state"}`` text message for ``WS /api/robots/{id}/stream``: the robot's own telemetry
    between camera frames, at 10–20 Hz — base pose X_WM (4, 4), arm joints a (7,) [rad], what it is doing
    (``phase``), the wrist's contact wrench (6,) [N, N·m] (force then torque, at the TCP, in W), the
    gripper's opening [m], and the door as the robot has it: ``{"door_id", "face", "leaf_angle_rad"
    (0 closed, > 0 opening), "handle_position" (turn [rad]; a push bar's depression [m])}``. Only
    ``type``, ``M`` and ``a`` are required (docs/api.md)."""
    message = {"type": "state", "timestamp": float(timestamp_s), "M": np.asarray(X_WM, dtype=float).tolist(),
               "a": np.asarray(a, dtype=float).tolist()}
    if phase is not None:
        message["phase"] = str(phase)
    if wrench is not None:
        message["wrench"] = np.asarray(wrench, dtype=float).tolist()
    if gripper_width_m is not None:
        message["gripper_width_m"] = float(gripper_width_m)
    if door is not None:
        message["door"] = dict(door)
    return message


class SimFrameSource:
    """Frames of one simulated door scene from camera poses that approach the handle (far to near, then back).

    ``relocate(X_WD_target)`` moves the whole scene so that its a-priori door lands on a mapped door's
    pose: frames then come in the map frame and ``prior_spec`` is the spec to give that door.
    """

    def __init__(self, seed: int = 0, n_views: int = 8, config=None):
        from pipeline.sim import SimConfig, perturb_door, sample_camera_poses, sample_scene

        self.config = config or SimConfig()
        self.rng = np.random.default_rng(int(seed))
        self.scene = sample_scene(self.rng, self.config, name=f"sim-{int(seed)}")
        self.prior = perturb_door(self.rng, self.scene.door, self.config.prior_pos_error_m,
                                  self.config.prior_rot_error_rad)
        poses = np.concatenate([sample_camera_poses(self.rng, self.scene, self.config, 1) for _ in range(n_views)])
        p_WH = self.scene.X_WH[:3, 3]
        order = np.argsort(-np.linalg.norm(poses[:, :3, 3] - p_WH, axis=1))
        self.X_WC_scene = poses[order]
        self.X_W_scene = np.eye(4)  # map W <- scene world
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def relocate(self, X_WD_target: np.ndarray) -> None:
        self.X_W_scene = np.asarray(X_WD_target, dtype=float) @ invert(self.prior.X_WD)

    @property
    def prior_spec(self) -> dict:
        return door_spec_to_dict(replace(self.prior, X_WD=self.X_W_scene @ self.prior.X_WD))

    @property
    def X_WH_true(self) -> np.ndarray:
        return self.X_W_scene @ self.scene.X_WH

    def _render(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        if i not in self._cache:
            from pipeline.sim import render_scene

            frame = render_scene(self.scene, self.X_WC_scene[i], self.config, self.rng)[0]
            self._cache[i] = (frame.color, frame.depth)
        return self._cache[i]

    def frames(self) -> Iterator[dict]:
        n = len(self.X_WC_scene)
        order = list(range(n)) + list(range(n - 2, 0, -1))  # approach, back off, approach ...
        t0 = time.time()
        k = 0
        while True:
            for i in order:
                color, depth = self._render(i)
                X_WC = self.X_W_scene @ self.X_WC_scene[i]
                yield {"color": color, "depth": depth, "depth_scale": np.float64(self.config.depth_scale_m),
                       "K": self.config.K, "X_WC": X_WC, "M": base_pose_under_camera(X_WC),
                       "timestamp": np.array([t0 + k / max(self.config.frame_rate_hz, 1.0)])}
                k += 1


class RealSenseSource:
    """Aligned colour + depth from an Intel RealSense (pyrealsense2, optional). X_WC is a fixed pose
    (identity = the camera frame is W) unless given."""

    def __init__(self, width: int = 1280, height: int = 720, fps: int = 30, X_WC: np.ndarray | None = None):
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise ValueError("source: pyrealsense2 is not installed (pip install pyrealsense2)") from None
        self.rs = rs
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        profile = self.pipeline.start(cfg)
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = np.array([[intr.fx, 0, intr.ppx], [0, intr.fy, intr.ppy], [0, 0, 1.0]])
        self.align = rs.align(rs.stream.color)
        self.X_WC = np.eye(4) if X_WC is None else np.asarray(X_WC, dtype=float)

    def frames(self) -> Iterator[dict]:
        try:
            while True:
                frames = self.align.process(self.pipeline.wait_for_frames())
                color, depth = frames.get_color_frame(), frames.get_depth_frame()
                if not color or not depth:
                    continue
                yield {"color": np.asanyarray(color.get_data()).copy(), "depth": np.asanyarray(depth.get_data()).copy(),
                       "depth_scale": np.float64(self.depth_scale), "K": self.K, "X_WC": self.X_WC,
                       "timestamp": np.array([frames.get_timestamp() * 1e-3])}
        finally:
            self.pipeline.stop()


def _headers(token: str | None) -> dict:
    return {"Authorization": f"Bearer {token}"} if token else {}


def adopt_door_spec(server: str, door_id: int, source: SimFrameSource, token: str | None,
                    write_spec: bool = True) -> dict:
    """Place the simulated scene on the mapped door; with ``write_spec`` also give that door the scene's
    a-priori dims and handles (its X_WD is kept): an explicit, versioned write (If-Match)."""
    with httpx.Client(base_url=server, headers=_headers(token), timeout=30) as http:
        door = http.get(f"/api/doors/{door_id}")
        door.raise_for_status()
        door = door.json()
        source.relocate(np.asarray(door["spec"]["X_WD"], dtype=float))
        spec = source.prior_spec
        spec["name"] = door["spec"]["name"]
        if not write_spec or json.dumps(spec, sort_keys=True) == json.dumps(door["spec"], sort_keys=True):
            return door
        r = http.patch(f"/api/doors/{door_id}", json={"spec": spec}, headers={"If-Match": f'"{door["version"]}"'})
        if r.status_code >= 400:
            raise RuntimeError(f"adopting door {door_id} failed: {r.status_code} {r.text}")
        return r.json()


def stream_frames(server: str, robot_id: int, source, *, rate_hz: float = 2.0, n_frames: int | None = None,
                  token: str | None = None, door_id: int | None = None, adopt_door: bool = False,
                  wait_for_result: bool = True, compressed: bool = False, stop_event: threading.Event | None = None,
                  on_result=None) -> dict:
    """Send frames at ``rate_hz`` (at most) over the robot's stream socket. Waiting for each result keeps
    the robot from outrunning detection. Returns a summary (frames sent, results, replans, latency)."""
    from websockets.sync.client import connect

    token = token if token is not None else os.environ.get("DOORKIT_API_TOKEN")
    if door_id is not None and isinstance(source, SimFrameSource):
        placed = adopt_door_spec(server, door_id, source, token, write_spec=adopt_door)
        if adopt_door:
            log.info("sim robot: door %s has the simulated scene's prior (version %s)", door_id, placed["version"])
    url = server.rstrip("/").replace("http://", "ws://", 1).replace("https://", "wss://", 1)
    url += f"/api/robots/{robot_id}/stream" + (f"?door_id={door_id}" if door_id is not None else "")
    period = 1.0 / rate_hz
    sent, results, latencies, errors = 0, [], [], []
    # no permessage-deflate: deflating megabyte frames costs both ends far more CPU than a LAN saves
    # (stream_frames(compressed=True), np.savez_compressed, where the link is thin)
    with connect(url, additional_headers=_headers(token), max_size=None, open_timeout=20,
                 close_timeout=5, compression=None) as ws:
        next_t = time.monotonic()
        for arrays in source.frames():
            if (n_frames is not None and sent >= n_frames) or (stop_event is not None and stop_event.is_set()):
                break
            t_send = time.monotonic()
            ws.send(frame_npz(arrays, compressed))
            sent += 1
            if wait_for_result:
                reply = json.loads(ws.recv(timeout=120))
                latencies.append(time.monotonic() - t_send)
                (errors if reply.get("type") == "error" else results).append(reply)
                if on_result is not None:
                    on_result(reply)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                if stop_event is not None:
                    stop_event.wait(delay)
                else:
                    time.sleep(delay)
            else:
                next_t = time.monotonic()
    found = [r for r in results if r.get("estimate") and r["estimate"].get("found")]
    return {"frames_sent": sent, "results": len(results), "errors": errors[-3:], "found": len(found),
            "replans": sum(1 for r in results if r.get("replan")),
            "latency_ms_p50": round(float(np.median(latencies)) * 1e3, 1) if latencies else None,
            "last": results[-1] if results else None}


