"""A door-opening trial in the 3D view: a recorded one played back, or a running one shown live.

Playback (:meth:`TrialView.load`): a ``pipeline.execution.record.TrialRecord`` — from ``doorkit trial
--out DIR`` (``doorkit serve --trial DIR``) or a stored trial (``POST /api/trials/{id}/replay``) — with a
slider ``trial t [s]``, Play and Pause of its own. At time t the robot (URDF) stands at the recorded
*true* base pose with the *true* joint angles, the trial's door is drawn as the door ``trial`` with its
leaf at the recorded angle and its handle turned (or pressed) by the recorded amount, and the panel says
the phase, the hand force (drawn as an arrow at the hand too), the leaf and handle. The samples are
interpolated linearly between their times (50 Hz), so the slider may stop anywhere. From the first look
on, what the robot saw last is drawn too (:mod:`app.viz.trial_frames`: the believed camera as a frustum
with its image, the estimated and true grasp points) and the panel says the estimate beside the truth.

Live (:meth:`TrialView.show_live`): the ``robot.state`` events of a running trial's telemetry — the same
state messages a robot streams (``app.robot_client.state_message``) — already moved the robot and the
stored door; this only writes the panel and the force arrow.
"""

from __future__ import annotations

from collections import deque

import functools
import threading
import time
from typing import Any

import numpy as np

from app.viz.trial_frames import TrialFramesLayer

TRIAL_DOOR_ID = "trial"  # the door a played-back record brings (its own spec: the simulated one)
FORCE_COLOR = (230, 30, 30)
FORCE_SCALE_M_PER_N = 0.006  # arrow length per newton: 50 N draws 0.3 m


@functools.lru_cache(maxsize=1)
def _robot_model():
    from pipeline.robot.model import load_default_robot  # noqa: PLC0415 — pinocchio: load once, when needed

    return load_default_robot()


def hand_position_W(base_xytheta: np.ndarray, q: np.ndarray) -> np.ndarray | None:
    """The TCP's position in W by the robot model's forward kinematics, or None without a model."""
    try:
        return np.asarray(_robot_model().ee_pose(np.asarray(base_xytheta, float), np.asarray(q, float)))[:3, 3]
    except Exception:  # noqa: BLE001 — no model in this build: no arrow, the panel still says the force
        return None


def sample_at(arrays: dict[str, np.ndarray], t: float) -> dict[str, np.ndarray]:
    """Every series of a record at time t [s], linear between samples (θ along the shorter arc)."""
    ts = arrays["t_s"]
    t = float(np.clip(t, ts[0], ts[-1]))
    k = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1))
    if k == len(ts) - 1 or ts[k + 1] <= ts[k]:
        return {name: np.asarray(v[k], dtype=np.float64) for name, v in arrays.items()}
    u = (t - ts[k]) / (ts[k + 1] - ts[k])
    out = {name: (1 - u) * np.asarray(v[k], np.float64) + u * np.asarray(v[k + 1], np.float64)
           for name, v in arrays.items()}
    for name in ("base_xytheta", "base_estimate_xytheta"):
        if name in arrays:
            a, b = np.asarray(arrays[name][k], np.float64), np.asarray(arrays[name][k + 1], np.float64)
            out[name][2] = a[2] + u * ((b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi)
    return out


def _state_text(t: float, phase: str, force_W: np.ndarray, leaf_rad: float, handle: float, push_bar: bool) -> str:
    handle_text = f"{handle * 1e3:.1f} mm" if push_bar else f"{np.rad2deg(handle):.0f}°"
    return (f"t = {t:.2f} s · phase **{phase}** · hand force **{float(np.linalg.norm(force_W)):.1f} N** · "
            f"leaf {np.rad2deg(leaf_rad):.1f}° · handle {handle_text}")


def frame_text(frame) -> str:
    """The look shown: when, found or not, the box's source, the estimate's error against the truth."""
    if not frame.found or frame.error_mm is None:
        return f"{frame.stage} at {frame.t_s:.2f} s: handle **not found** ({frame.reason})"
    source = frame.box_source or "detector"
    score = "" if frame.box_score is None else f" {frame.box_score:.2f}"
    return (f"{frame.stage} at {frame.t_s:.2f} s: found ({source} box{score}) · estimate vs truth "
            f"**{frame.error_mm:.1f} mm** as the robot sees it, {frame.error_in_W_mm:.1f} mm in W "
            f"(red: estimate, green: true handle)")


def outcome_text(result: dict) -> str:
    """One line: passed through, opened, opened then stopped (why), not opened (why) or locked, in
    the words of :func:`pipeline.execution.outcome_text.outcome_sentence`, its verdict in bold."""
    if not result:
        return ""
    from pipeline.execution.outcome_text import outcome_of_result, outcome_sentence  # noqa: PLC0415

    word = {"passed": "passed through", "opened": "opened", "opened_stopped": "opened, then stopped",
            "not_opened": "failed", "locked": "locked"}[outcome_of_result(result)]
    where = f" (in {result['stopped_phase']})" if result.get("stopped_phase") and word == "failed" else ""
    return f"**{word}** ({result.get('mode', '')}): {outcome_sentence(result)}{where}"


class TrialView:
    """The "Trial" panel of a :class:`app.viz.scene.DoorkitScene` and what it shows."""

    def __init__(self, scene, play_rate_hz: float = 30.0) -> None:
        self.scene = scene
        self.record = None
        self.label = ""
        self.door_id: str | None = None
        self.face: str | None = None
        self.hidden_door: str | None = None
        self._t = 0.0
        self._playing = threading.Event()
        # the slider follows set_time: its (rounded) values, echoed at once or later by a browser
        # (perhaps after the next set_time), are not a user's move
        self._slider_echoes: deque[float] = deque(maxlen=8)
        self.counters = {"loads": 0, "live_samples": 0, "play_ticks": 0}
        self.frames_layer = TrialFramesLayer(scene.server.scene)
        gui = scene.server.gui
        with gui.add_folder("Trial"):
            self.slider = gui.add_slider("trial t [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0,
                                         disabled=True)
            self.play_button = gui.add_button("Play trial", disabled=True)
            self.pause_button = gui.add_button("Pause trial", disabled=True)
            self.markdown = gui.add_markdown("no trial yet: **Execute in simulation** on a plan (console), "
                                             "or `doorkit serve --trial DIR`")

        @self.slider.on_update
        def _(_event) -> None:
            value = float(self.slider.value)
            # (a browser may send it back through float32: within a tenth of a step is the echo)
            echo = any(abs(value - v) < 1e-3 for v in self._slider_echoes)
            if not self._playing.is_set() and not echo:
                self.set_time(value, from_slider=True)

        @self.play_button.on_click
        def _(_event) -> None:
            self.play()

        @self.pause_button.on_click
        def _(_event) -> None:
            self.pause()

        self._period = 1.0 / play_rate_hz
        threading.Thread(target=self._play_loop, name="viser-trial-play", daemon=True).start()

    # ------------------------------------------------------------------ playback
    def load(self, record, label: str, stored_door_id: Any = None) -> None:
        """Show ``record`` (a TrialRecord with ``meta["door"]`` and ``meta["face"]``) at t = 0. The stored
        door it was run on (``stored_door_id``) is hidden meanwhile: the record's own door stands there."""
        meta = record.meta or {}
        if len(record) == 0 or not meta.get("door"):
            raise ValueError("record: no samples or no door in its meta (nothing to play back)")
        scene = self.scene
        scene.pause()
        self.unload()
        scene.show_door(TRIAL_DOOR_ID, dict(meta["door"], name=f"{label}: {meta['door'].get('name', '')}"),
                        editable=False)
        if stored_door_id is not None and str(stored_door_id) in scene._doors:  # noqa: SLF001
            node = scene.server.scene.get_handle_by_name(f"/doors/{stored_door_id}")
            if node is not None:
                node.visible = False
                self.hidden_door = str(stored_door_id)
        self.record, self.label = record, label
        self.door_id, self.face = TRIAL_DOOR_ID, meta.get("face")
        end = float(record.arrays["t_s"][-1])
        self.slider.max = max(end, 0.01)
        for control in (self.slider, self.play_button, self.pause_button):
            control.disabled = end <= 0
        self.counters["loads"] += 1
        scene.frame_door(TRIAL_DOOR_ID, np.asarray(record.arrays["base_xytheta"][0], dtype=np.float64)[:2])
        self.frames_layer.load(record.frames)
        self.set_time(0.0)

    def unload(self) -> None:
        """Take the played-back record away: its door goes, the stored door it hid comes back."""
        self.pause()
        if self.hidden_door is not None:
            node = self.scene.server.scene.get_handle_by_name(f"/doors/{self.hidden_door}")
            if node is not None:
                node.visible = True
            self.hidden_door = None
        if self.record is not None:
            self.scene.remove_door(TRIAL_DOOR_ID)
            self.scene._remove("/trial/force")  # noqa: SLF001
            self.frames_layer.clear()
            self.record = None
            for control in (self.slider, self.play_button, self.pause_button):
                control.disabled = True

    @property
    def time_s(self) -> float:
        return self._t

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def set_time(self, t: float, from_slider: bool = False) -> None:
        """The robot, the leaf, the handle and the panel at time t [s] of the loaded record."""
        record = self.record
        if record is None:
            return
        arrays = record.arrays
        self._t = float(np.clip(t, 0.0, arrays["t_s"][-1]))
        now = sample_at(arrays, self._t)
        k = int(np.clip(np.searchsorted(arrays["t_s"], self._t, side="right") - 1, 0, len(record) - 1))
        if not from_slider:
            self._slider_echoes.append(round(self._t, 2))
            self.slider.value = self._slider_echoes[-1]
        self.scene.set_robot(now["base_xytheta"], now["q"])
        self.scene.set_door_state(self.door_id, float(now["leaf_angle_rad"]), self.face,
                                  float(now["handle_position"]))
        self._draw_force(now["base_xytheta"], now["q"], now["force_W"])
        seen = self.frames_layer.show_at(self._t)
        result = (record.meta or {}).get("result") or {}
        self.markdown.content = (f"{self.label}: {outcome_text(result)}\n\n"
                                 + _state_text(self._t, record.phase[k], now["force_W"], float(now["leaf_angle_rad"]),
                                               float(now["handle_position"]),
                                               self._handle_type(TRIAL_DOOR_ID, self.face) == "push_bar")
                                 + ("" if seen is None else "\n\n" + frame_text(self.frames_layer.frames[seen])))

    def _handle_type(self, door_id: Any, face: str | None) -> str | None:
        entry = self.scene._doors.get(str(door_id))  # noqa: SLF001
        door = entry.get("door") if entry else None
        handle = door.handle_on(face) if door is not None and face in ("+y", "-y") else None
        return None if handle is None else handle.type

    def _draw_force(self, base_xytheta: np.ndarray, q: np.ndarray, force_W: np.ndarray) -> None:
        p = hand_position_W(base_xytheta, q)
        if p is None:
            return
        tip = p + FORCE_SCALE_M_PER_N * np.asarray(force_W, dtype=np.float64)
        self.scene.server.scene.add_line_segments("/trial/force", np.array([[p, tip]]), colors=FORCE_COLOR,
                                                  thickness=0.02)

    def play(self) -> None:
        with self.scene._lock:  # noqa: SLF001 — one lock for both clocks: play/pause of either is ordered
            if self.record is None:
                return
            if self._t >= float(self.record.arrays["t_s"][-1]) - 1e-6:
                self._t = 0.0
            self.scene.pause()
            self._playing.set()

    def pause(self) -> None:
        """Stop playing; once this returns the play loop moves the clock no further."""
        with self.scene._lock:  # noqa: SLF001
            self._playing.clear()

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self.scene._stop.is_set():  # noqa: SLF001 — the scene's lifetime is this loop's
            time.sleep(self._period)
            now = time.monotonic()
            dt, last = now - last, now
            self.counters["play_ticks"] += 1
            if not self._playing.is_set() or self.record is None:
                continue
            with self.scene._lock:  # noqa: SLF001 — checked again under the lock pause() takes
                if not self._playing.is_set() or self.record is None:
                    continue
                t = self._t + dt
                end = float(self.record.arrays["t_s"][-1])
                if t >= end:
                    t = end
                    self._playing.clear()
                self.set_time(t)

    # ------------------------------------------------------------------ live
    def show_live(self, sample: dict) -> None:
        """A running trial's telemetry sample (a ``robot.state`` event with ``trial_id``): panel and arrow;
        the robot and the stored door were moved by the scene from the same sample."""
        self.unload()
        wrench = np.asarray(sample.get("wrench") or np.zeros(6), dtype=np.float64)
        door = sample.get("door") or {}
        M = np.asarray(sample["M"], dtype=np.float64)
        base = np.array([M[0, 3], M[1, 3], np.arctan2(M[1, 0], M[0, 0])])
        self._draw_force(base, np.asarray(sample["a"], dtype=np.float64), wrench[:3])
        self.counters["live_samples"] += 1
        self.markdown.content = (f"trial {sample.get('trial_id')} **running** (simulated)\n\n"
                                 + _state_text(float(sample.get("timestamp") or 0.0), sample.get("phase", ""),
                                               wrench[:3], float(door.get("leaf_angle_rad", 0.0)),
                                               float(door.get("handle_position", 0.0)),
                                               self._handle_type(door.get("door_id"), door.get("face")) == "push_bar"))

    def show_outcome(self, trial_id: Any, result: dict | None, error: str = "") -> None:
        """A trial finished (``trial.finished``): its outcome in the panel."""
        self.markdown.content = (f"trial {trial_id}: " + (outcome_text(result) if result else f"**error**: {error}")
                                 + "\n\nReplay it: **Replay in 3D** in the console's Plan tab.")
