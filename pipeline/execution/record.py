"""A trial's time series: what happened, sampled at the telemetry rate, for plots, replay in the
viser view and MCAP export. Saved as one ``.npz`` of arrays plus a JSON summary beside it."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.execution.trial_frames import TrialFrame

__all__ = ["TrialRecord", "RecordBuilder", "save_record", "load_record", "read_frame_jpeg", "SERIES",
           "FRAME_JPEG_KEY"]

FRAME_JPEG_KEY = "frame_jpeg_{}"  # the npz member holding frame i's JPEG bytes (uint8)

# name -> trailing shape of one sample
SERIES = {
    "t_s": (), "base_xytheta": (3,), "base_estimate_xytheta": (3,), "q": (7,), "q_command": (7,),
    "leaf_angle_rad": (), "handle_position": (), "force_W": (3,), "torque_W": (3,), "gripper_width_m": (),
    "plan_time_s": (), "latched": (),
}


@dataclass
class TrialRecord:
    """Arrays of K samples (see SERIES): t_s (K,) sim time [s]; base_xytheta (K, 3) true base
    pose; base_estimate_xytheta (K, 3) the localiser's; q (K, n) true joint angles [rad] (as the
    physics arm is, offsets included) and q_command (K, n) the servo targets in the controller's
    joint coordinates; leaf_angle_rad (K,); handle_position (K,) [rad or m]; force_W (K, 3) [N] and
    torque_W (K, 3) [N·m] the contact wrench at the TCP as the controller estimates it;
    gripper_width_m (K,); plan_time_s (K,); latched (K,) 0/1. phase (K,) str. events: [(t, text)];
    estimates: handle estimates [{t, found, X_WH, sigma_p_m, ...}]; frames: what the robot saw at
    each look (:class:`pipeline.execution.trial_frames.TrialFrame`: a small JPEG, the camera poses,
    the box, the estimate beside the truth; empty in records made before them and without looks);
    meta: door, plans, outcome."""

    arrays: dict[str, np.ndarray]
    phase: list[str]
    events: list[tuple[float, str]] = field(default_factory=list)
    estimates: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    frames: list[TrialFrame] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.arrays["t_s"])

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)


class RecordBuilder:
    """Appends samples; ``build()`` stacks them into a :class:`TrialRecord`."""

    def __init__(self, n_arm: int = 7):
        self._cols: dict[str, list] = {k: [] for k in SERIES}
        self._phase: list[str] = []
        self.events: list[tuple[float, str]] = []
        self.estimates: list[dict] = []
        self.frames: list[TrialFrame] = []
        self.n_arm = n_arm

    def add(self, phase: str, **values) -> None:
        for k in SERIES:
            self._cols[k].append(values[k])
        self._phase.append(phase)

    def event(self, t: float, text: str) -> None:
        self.events.append((float(t), str(text)))

    def build(self, meta: dict | None = None) -> TrialRecord:
        arrays = {}
        for k, shape in SERIES.items():
            trailing = (self.n_arm,) if shape == (7,) else shape
            col = self._cols[k]
            arrays[k] = np.asarray(col, dtype=float).reshape((len(col), *trailing)) if col else np.zeros((0, *trailing))
        return TrialRecord(arrays=arrays, phase=list(self._phase), events=list(self.events),
                           estimates=list(self.estimates), meta=dict(meta or {}), frames=list(self.frames))


def save_record(record: TrialRecord, directory: str | Path, stem: str = "trial") -> tuple[Path, Path]:
    """Write ``<stem>.npz`` (arrays, phases, each frame's JPEG as ``frame_jpeg_<i>`` uint8) and
    ``<stem>.json`` (events, estimates, frames without their images, meta)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    npz = directory / f"{stem}.npz"
    images = {FRAME_JPEG_KEY.format(i): np.frombuffer(f.jpeg, dtype=np.uint8) for i, f in enumerate(record.frames)}
    # the JPEGs are compressed already: savez_compressed only deflates the series around them
    np.savez_compressed(npz, phase=np.asarray(record.phase, dtype="U16"), **record.arrays, **images)
    js = directory / f"{stem}.json"
    js.write_text(json.dumps({"events": record.events, "estimates": record.estimates,
                              "frames": [f.to_json() for f in record.frames], "meta": record.meta},
                             default=_json_default))
    return npz, js


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def load_record(directory: str | Path, stem: str = "trial") -> TrialRecord:
    """Read a record written by :func:`save_record` (ValueError naming what is missing)."""
    directory = Path(directory)
    npz, js = directory / f"{stem}.npz", directory / f"{stem}.json"
    if not npz.is_file() or not js.is_file():
        raise ValueError(f"record: need {npz.name} and {js.name} in {directory}")
    extra = json.loads(js.read_text())
    frames_json = list(extra.get("frames", []))  # absent from records made before frames were kept
    with np.load(npz) as data:
        missing = [k for k in (*SERIES, "phase") if k not in data.files]
        missing += [FRAME_JPEG_KEY.format(i) for i in range(len(frames_json))
                    if FRAME_JPEG_KEY.format(i) not in data.files]
        if missing:
            raise ValueError(f"record: {npz.name} lacks {missing}")
        arrays = {k: data[k] for k in SERIES}
        phase = [str(p) for p in data["phase"]]
        frames = [TrialFrame.from_json(d, data[FRAME_JPEG_KEY.format(i)].tobytes()) for i, d in enumerate(frames_json)]
    return TrialRecord(arrays=arrays, phase=phase, events=[tuple(e) for e in extra.get("events", [])],
                       estimates=list(extra.get("estimates", [])), meta=dict(extra.get("meta", {})), frames=frames)


def read_frame_jpeg(npz_file, index: int) -> bytes:
    """Frame ``index``'s JPEG from a record's ``.npz`` (a path or a binary file), reading that
    member alone; ValueError when the record holds no such frame."""
    with np.load(npz_file) as data:
        key = FRAME_JPEG_KEY.format(int(index))
        if index < 0 or key not in data.files:
            n = sum(1 for k in data.files if k.startswith(FRAME_JPEG_KEY.format("")))
            raise ValueError(f"index: the record holds {n} frame(s)" + (f" (0..{n - 1})" if n else "")
                             + f", not frame {index}")
        return data[key].tobytes()
