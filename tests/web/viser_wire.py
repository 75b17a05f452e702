"""A viewer of the viser port over its websocket protocol: what the browser sends and receives, minus
drawing (zstd-compressed msgpack from the server; plain msgpack messages to it). Lets a test act as an
anonymous or an authorised viewer: tick GUI controls, type into them, drag transform controls."""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

import msgspec
import viser
import zstandard
from viser import _messages as messages
from websockets.sync.client import connect


class ViserWireClient:
    """One viewer of a viser server on ``port``; ``messages`` holds every message it received (dicts)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.ws = connect(f"ws://{host}:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                          open_timeout=20)
        self.messages: list[dict] = []
        self._lock = threading.RLock()
        self._thread = threading.Thread(target=self._receive, name="viser-wire", daemon=True)
        self._thread.start()
        # viser counts a viewer as connected (and runs on_client_connect) at its first camera report
        self.send(messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(3.0, 3.0, 3.0), fov=1.0,
                                               near=0.01, far=100.0, image_height=480, image_width=640,
                                               look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))

    def _receive(self) -> None:
        dctx = zstandard.ZstdDecompressor()
        while True:
            try:
                raw = self.ws.recv()
            except Exception:  # noqa: BLE001 — closed
                return
            if not isinstance(raw, bytes) or len(raw) < 16:
                continue
            inner, compressed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            meta = msgspec.msgpack.decode(dctx.decompress(raw[16:16 + compressed], max_output_size=inner))
            with self._lock:
                self.messages.extend(meta["messages"])

    def send(self, message: messages.Message) -> None:
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def wait_for(self, predicate: Callable[[dict], bool], timeout_s: float = 15.0) -> dict | None:
        """The newest received message ``predicate`` accepts, polling until ``timeout_s`` [s]."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                found = [m for m in self.messages if predicate(m)]
            if found:
                return found[-1]
            time.sleep(0.05)
        return None

    def gui(self, label: str, timeout_s: float = 15.0) -> dict:
        """The GUI element labelled ``label`` (its creation message)."""
        found = self.wait_for(lambda m: m["type"].startswith("Gui") and m["type"].endswith("Message")
                              and (m.get("props") or {}).get("label") == label, timeout_s)
        assert found is not None, f"no GUI element {label!r} reached this viewer"
        return found

    def gui_updates(self, uuid: str) -> dict:
        """Every property update the server sent for GUI element ``uuid``, merged in order."""
        merged: dict = {}
        with self._lock:
            for m in self.messages:
                if m["type"] == "GuiUpdateMessage" and m["uuid"] == uuid:
                    merged.update(m["updates"])
        return merged

    def set_gui(self, label: str, **updates: Any) -> None:
        """What the browser sends when the user changes a control (any property: a socket can send them all)."""
        self.send(messages.GuiUpdateMessage(self.gui(label)["uuid"], updates))

    def click(self, label: str) -> None:
        self.set_gui(label, value=True)

    def transform_controls(self, name: str, timeout_s: float = 15.0) -> dict | None:
        """The transform controls ``name`` the server drew for this viewer, or None."""
        return self.wait_for(lambda m: m["type"] == "TransformControlsMessage" and m["name"] == name, timeout_s)

    def drag(self, name: str, wxyz, position, owner: str) -> None:
        """Grab the transform controls ``name`` (of scope ``owner``: "" the shared scene, else a viewer's
        id), move them to (wxyz, position) and let go."""
        wxyz, position = tuple(float(v) for v in wxyz), tuple(float(v) for v in position)
        self.send(messages.TransformControlsDragStartMessage(name=name, owner=owner))
        self.send(messages.TransformControlsUpdateMessage(name=name, wxyz=wxyz, position=position, owner=owner))
        self.send(messages.TransformControlsDragEndMessage(name=name, owner=owner))

    def close(self) -> None:
        self.ws.close()
        self._thread.join(timeout=5)
