"""Doors in the 3D view: each door's leaf, hinge, swing arc and a-priori handle frames, and the
transform controls ("Drag doors / handles") whose release writes the new pose back through the REST API.

Editing is per viewer: each browser connected to the viser port gets its own panel and its own drag
controls (client-scoped in viser, so only that browser's socket reaches them). With a service token
(``DOORKIT_API_TOKEN``) a viewer edits only after typing the operator's token into its panel, and its
writes carry that token: the view never writes with a credential of the server's own, so reaching the
viser port gives no more than reaching the HTTP port without the token (reads).

Write-back goes over HTTP to the app's own API rather than through the service layer: the write then
takes the same path as any client's — validation, auth token, optimistic locking (If-Match → 409 on a
stale version), one transaction, and the ``door.changed`` event that redraws every view — and the viewer
never holds a database session of its own.

``DoorLayer`` is a mixin of :class:`app.viz.scene.DoorkitScene`: it uses the scene's ``server``,
``_lock``, ``_doors``, ``_editors``, ``config``, ``api_base_url``, ``check_token``, ``counters``,
``_remove`` and ``_set_status``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from app.viz import shapes
from pipeline.io.door_spec import parse_door_spec
from pipeline.geometry.se3 import invert, quat_wxyz_to_rotation, rotation_to_quat_wxyz, rot_z

DOOR_COLOR = (196, 140, 82)
HANDLE_COLOR = (70, 70, 76)


def face_key(face: str) -> str:
    return "py" if face == "+y" else "ny"


def wxyz_pos(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=np.float64)
    return rotation_to_quat_wxyz(X[:3, :3]), X[:3, 3].copy()


def pose_from_wxyz_pos(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = quat_wxyz_to_rotation(np.asarray(wxyz, dtype=np.float64))
    X[:3, 3] = np.asarray(position, dtype=np.float64)
    return X


def planar_door_pose(X_WD: np.ndarray) -> np.ndarray:
    """Keep a dragged door pose a door pose: +z up, origin on the floor (z = 0), yaw only."""
    X_WD = np.asarray(X_WD, dtype=np.float64)
    x_axis = X_WD[:3, 0]
    yaw = float(np.arctan2(x_axis[1], x_axis[0]))
    X = np.eye(4)
    X[:3, :3] = rot_z(yaw)
    X[:2, 3] = X_WD[:2, 3]
    return X


@dataclass
class _Editor:
    """One viewer's editing state: its viser client, its panel, and the token it presented."""

    client: Any  # viser.ClientHandle
    checkbox: Any
    status: Any
    token_field: Any | None
    unlock: Any | None
    authorised: bool
    token: str | None = None


class DoorLayer:
    """Drawing and editing of doors (a mixin of DoorkitScene; see the module docstring)."""

    def show_door(self, door_id: Any, spec: dict, version: int | None = None, map_id: Any = None,
                  editable: bool = True) -> None:
        """Draw a door from its contract spec dict (X_WD, width, height, thickness, swing, handles);
        ``editable=False``: no transform controls (a door that is not a stored one, e.g. a trial's)."""
        door_id = str(door_id)
        X_WD = np.asarray(spec["X_WD"], dtype=np.float64)
        w, h, t = float(spec["width"]), float(spec["height"]), float(spec["thickness"])
        root = f"/doors/{door_id}"
        try:  # the parsed door turns its handles (handle_pose_D); a spec it refuses is still drawn
            door = parse_door_spec(spec)
        except ValueError:
            door = None
        with self._lock:
            self._doors[door_id] = {"spec": spec, "version": version, "map_id": map_id, "door": door,
                                    "editable": editable}
            self._remove(root)
            wxyz, pos = wxyz_pos(X_WD)
            self.server.scene.add_frame(root, show_axes=True, axes_length=0.25, axes_radius=0.008,
                                        wxyz=wxyz, position=pos)
            # the leaf and its handles hang on a frame at the hinge, which the plan's timeline turns
            self.server.scene.add_frame(f"{root}/swing", show_axes=False)
            centre, dims = shapes.door_leaf_box_D(w, h, t)
            self.server.scene.add_box(f"{root}/swing/leaf", color=DOOR_COLOR, dimensions=tuple(dims),
                                      position=tuple(centre), opacity=0.8)
            hinge = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, h + 0.1]]])
            self.server.scene.add_line_segments(f"{root}/hinge", hinge, colors=(20, 20, 20), thickness=0.015)
            arc = shapes.swing_arc_D(w, spec["swing"])
            self.server.scene.add_line_segments(f"{root}/arc", np.stack([arc[:-1], arc[1:]], axis=1),
                                                colors=DOOR_COLOR, thickness=0.012)
            self.server.scene.add_label(f"{root}/label", str(spec.get("name", door_id)),
                                        position=(w / 2, 0.0, h + 0.15))
            for handle in spec.get("handles", []):
                X_DH = np.asarray(handle["X_DH"], dtype=np.float64)
                hw, hp = wxyz_pos(X_DH)
                name = f"{root}/swing/handles/{face_key(handle['face'])}"
                self.server.scene.add_frame(name, axes_length=0.08, axes_radius=0.005, wxyz=hw, position=hp)
                self._draw_handle_shape(name, handle)
            self._draw_gizmos(door_id)
            self.counters["door_sends"] += 1
            self._set_status()

    def _draw_handle_shape(self, frame: str, handle: dict) -> None:
        """The grip in its handle frame H (+x along the grip, +z out of the door, the door's surface at
        z = −standoff): lever and bars a bar with necks to the door, knob a ball on a neck. Drawn so a
        turn of H (a trial's handle) shows."""
        r = float(handle.get("radius") or 0.01)
        standoff = float(handle.get("standoff") or 0.05)
        length = float(handle.get("length") or 0.0)
        scene = self.server.scene
        if handle["type"] == "knob":
            scene.add_icosphere(f"{frame}/grip", radius=r, color=HANDLE_COLOR)
            necks = [0.0]
        else:
            scene.add_box(f"{frame}/grip", color=HANDLE_COLOR, dimensions=(length, 2 * r, 2 * r))
            # a lever hangs on its spindle at the grip's root; a bar stands on a post at each end
            necks = [-length / 2] if handle["type"] == "lever" else [-(length / 2 - r), length / 2 - r]
        for i, x in enumerate(necks):
            scene.add_box(f"{frame}/neck{i}", color=HANDLE_COLOR, dimensions=(r, r, standoff),
                          position=(x, 0.0, -standoff / 2))

    def set_door_state(self, door_id: Any, leaf_angle_rad: float, face: str | None = None,
                       handle_position: float | None = None) -> bool:
        """Show the door open by ``leaf_angle_rad`` (0 closed, > 0 opening; the swing gives the sign of
        the turn about D's z) and the handle on ``face`` turned by ``handle_position`` [rad] (lever,
        knob) or pressed in by it [m] (push bar), as ``handle_pose_D`` draws it. False when the door
        is not in the view."""
        door_id = str(door_id)
        with self._lock:
            entry = self._doors.get(door_id)
            swing = self.server.scene.get_handle_by_name(f"/doors/{door_id}/swing")
            if entry is None or swing is None:
                return False
            sign = 1.0 if entry["spec"].get("swing") == "ccw" else -1.0
            swing.wxyz = rotation_to_quat_wxyz(rot_z(sign * float(leaf_angle_rad)))
            door = entry.get("door")
            handle = door.handle_on(face) if door is not None and face in ("+y", "-y") else None
            node = self.server.scene.get_handle_by_name(f"/doors/{door_id}/swing/handles/{face_key(face or '')}")
            if handle is not None and node is not None and handle_position is not None:
                from pipeline.planning.door_plan import handle_pose_D  # noqa: PLC0415 — planning is heavy

                value = float(handle_position)
                X_DH = (handle_pose_D(handle, depress_m=value) if handle.type == "push_bar"
                        else handle_pose_D(handle, turn_rad=value))
                node.wxyz, node.position = wxyz_pos(X_DH)
        return True

    def remove_door(self, door_id: Any) -> None:
        door_id = str(door_id)
        with self._lock:
            self._doors.pop(door_id, None)
            self._remove(f"/doors/{door_id}")
            self._draw_gizmos(door_id)  # the door is gone: every viewer's controls of it go
            self._set_status()

    # ------------------------------------------------------------------ editing, per viewer
    def _add_editor(self, client) -> None:
        """A new viewer's own "A-priori poses" panel (client-scoped GUI, which only that viewer's
        socket can drive). With a service token (``check_token`` set) the viewer edits only after
        presenting the operator's token in the panel; its edits then carry that token, never one of
        the server's. Without a token the service has open writes (and ``serve`` keeps it on loopback)."""
        gui = client.gui
        with gui.add_folder("A-priori poses"):
            checkbox = gui.add_checkbox("Drag doors / handles", initial_value=False,
                                        disabled=self.check_token is not None)
            status = gui.add_markdown(
                "Edits need the operator's token (DOORKIT_API_TOKEN): enter it below." if self.check_token
                else "Tick to drag; release writes through the API.")
            token_field = unlock = None
            if self.check_token is not None:
                token_field = gui.add_text("Operator token", "", hint="DOORKIT_API_TOKEN; kept by this viewer only")
                unlock = gui.add_button("Unlock editing")
        editor = _Editor(client, checkbox, status, token_field, unlock, authorised=self.check_token is None)
        with self._lock:
            self._editors[client.client_id] = editor

        @checkbox.on_update
        def _(_event) -> None:
            with self._lock:
                if checkbox.value and not editor.authorised:  # a disabled box is no guard: a socket can flip it
                    self.counters["edits_refused"] += 1
                    checkbox.value = False
                    status.content = "**not unlocked** — enter the operator's token first"
                    return
                for door_id in list(self._doors):
                    self._draw_client_gizmos(editor, door_id)

        if unlock is not None:
            @unlock.on_click
            def _(_event) -> None:
                self._present_token(editor, token_field.value.strip())

    def _present_token(self, editor: "_Editor", presented: str) -> bool:
        """Check a token a viewer typed; accepted: that viewer may edit, with that token."""
        if editor.token_field is not None:
            editor.token_field.value = ""  # not left on screen
        ok = bool(presented) and self.check_token is not None and self.check_token(presented)
        with self._lock:
            if not ok:
                self.counters["edits_refused"] += 1
                editor.status.content = "**not unlocked** — that is not the operator's token"
                return False
            editor.token, editor.authorised = presented, True
            editor.checkbox.disabled = False
            for element in (editor.token_field, editor.unlock):
                if element is not None:
                    element.visible = False
            editor.status.content = "Editing unlocked for this viewer: tick to drag; release writes through the API."
        return True

    def _drop_editor(self, client_id: int) -> None:
        with self._lock:
            self._editors.pop(client_id, None)

    def editors(self) -> dict[int, dict]:
        """Per connected viewer: whether it may edit and whether its drag controls are on (for checks)."""
        with self._lock:
            return {cid: {"authorised": e.authorised, "editing": bool(e.checkbox.value), "status": e.status.content}
                    for cid, e in self._editors.items()}

    def _draw_gizmos(self, door_id: str) -> None:
        """Redraw door ``door_id``'s drag controls for every viewer that edits."""
        for editor in list(self._editors.values()):
            self._draw_client_gizmos(editor, door_id)

    def _draw_client_gizmos(self, editor: "_Editor", door_id: str) -> None:
        """The transform controls of one door and its handles, in one viewer's own scene (a gizmo in
        the shared scene would answer any viewer's socket), when that viewer is unlocked and ticked."""
        scene = editor.client.scene
        names = [f"/gizmos/door_{door_id}"] + [f"/gizmos/handle_{door_id}_{f}" for f in ("py", "ny")]
        for name in names:
            handle = scene.get_handle_by_name(name)
            if handle is not None:
                handle.remove()
        entry = self._doors.get(door_id)
        if (entry is None or not entry.get("editable", True) or not editor.authorised
                or not editor.checkbox.value):
            return
        spec = entry["spec"]
        X_WD = np.asarray(spec["X_WD"], dtype=np.float64)
        wxyz, pos = wxyz_pos(X_WD)
        gizmo = scene.add_transform_controls(names[0], scale=0.5, wxyz=wxyz, position=pos, disable_rotations=False)

        def door_released(event) -> None:
            if event.phase == "end":
                X_new = planar_door_pose(pose_from_wxyz_pos(event.target.wxyz, event.target.position))
                self._write_door_pose(door_id, editor, X_WD=X_new)

        gizmo.on_update(door_released)
        for handle in spec.get("handles", []):
            face = handle["face"]
            X_WH = X_WD @ np.asarray(handle["X_DH"], dtype=np.float64)
            hw, hp = wxyz_pos(X_WH)
            hg = scene.add_transform_controls(f"/gizmos/handle_{door_id}_{face_key(face)}", scale=0.2,
                                              wxyz=hw, position=hp)

            def handle_released(event, face=face) -> None:
                if event.phase == "end":
                    X_WH_new = pose_from_wxyz_pos(event.target.wxyz, event.target.position)
                    self._write_door_pose(door_id, editor, face=face, X_WH=X_WH_new)

            hg.on_update(handle_released)

    def _write_door_pose(self, door_id: str, editor: "_Editor", *, X_WD: np.ndarray | None = None,
                         face: str | None = None, X_WH: np.ndarray | None = None) -> dict:
        """Write a pose a viewer dragged through the REST API (see the module docstring for why HTTP),
        with that viewer's credential; refused here when the viewer is not unlocked."""
        with self._lock:
            entry = self._doors.get(door_id)
            if not editor.authorised:
                self.counters["edits_refused"] += 1
                return {"ok": False, "reason": "this viewer has not presented the operator's token", "status": None}
            if entry is None:
                return {"ok": False, "reason": f"door {door_id} unknown to the view", "status": None}
            spec = dict(entry["spec"])
            version = entry["version"]
        if X_WD is not None:
            spec["X_WD"] = np.asarray(X_WD, dtype=np.float64).tolist()
        if face is not None and X_WH is not None:
            X_DH = invert(np.asarray(spec["X_WD"], dtype=np.float64)) @ np.asarray(X_WH, dtype=np.float64)
            spec["handles"] = [dict(h, X_DH=X_DH.tolist()) if h["face"] == face else h
                               for h in spec.get("handles", [])]
        result = self.write_door_spec(door_id, spec, version, editor.token)
        editor.status.content = (f"door {door_id}: saved (version {result.get('version')})" if result["ok"]
                                 else f"door {door_id}: **not saved** — {result['reason']}")
        if not result["ok"]:  # put the gizmos back where the stored door is
            with self._lock:
                self._draw_client_gizmos(editor, door_id)
        return result

    def write_door_spec(self, door_id: str, spec: dict, version: int | None, token: str | None) -> dict:
        """PATCH the door spec (DoorUpdate) to ``{api_base_url}/api/doors/{id}`` with If-Match and the
        editing viewer's ``token`` (None: no Authorization header); returns ``{"ok", "reason", "version",
        "status"}``. The redraw comes with the door.changed event."""
        import httpx  # noqa: PLC0415

        if self.api_base_url is None:
            return {"ok": False, "reason": "no API base URL configured for write-back", "status": None}
        headers = {}
        if version is not None:
            headers["If-Match"] = str(version)
        if token:
            headers["Authorization"] = f"Bearer {token}"
        try:
            response = httpx.patch(f"{self.api_base_url}/api/doors/{door_id}", json={"spec": spec},
                                 headers=headers, timeout=self.config.http_timeout_s)
        except httpx.HTTPError as exc:
            self.counters["writes_failed"] += 1
            self.last_write = {"ok": False, "reason": f"API unreachable: {exc}", "status": None}
            return self.last_write
        body: Any
        try:
            body = response.json()
        except ValueError:
            body = {}
        if response.status_code >= 400:
            reason = body.get("detail", response.text) if isinstance(body, dict) else response.text
            self.counters["writes_failed"] += 1
            self.last_write = {"ok": False, "reason": f"{response.status_code}: {reason}",
                               "status": response.status_code}
            return self.last_write
        self.counters["writes_ok"] += 1
        new_version = body.get("version") if isinstance(body, dict) else None
        with self._lock:
            if door_id in self._doors and new_version is not None:
                self._doors[door_id]["version"] = new_version
        self.last_write = {"ok": True, "reason": "", "version": new_version, "status": response.status_code}
        return self.last_write
