"""Gross map errors: a share of doors whose map entry is wrong in one way (issue 29, deliverable 3).

Beside the bounded pose error of every map entry (pipeline.execution.errors: X_WD and X_DH off by
up to 3 cm / 3°), ``doorkit trials --map-errors gross`` gives a share of doors (20 % by default)
one gross error, drawn from a stream of its own (the door, its dynamics and every other error of
the trial are the same as with ``--map-errors bounded``). Each kind changes one thing the map says:

- ``handle_type``: the handle is mapped as another type (lever, knob, pull bar; a push bar only
  on a push face) at the same spindle, height and standoff, in that type's canonical grasp frame
  and with its usual dims;
- ``handle_height``: the grasp point ±``handle_height_m`` on the leaf (X_DH's z);
- ``leaf_width``: the leaf ±``leaf_width_m`` wider than the map says, its hinge and its handle
  where the map has them (the latch edge is what is off: the handle's distance to it in the map
  is wrong by the error);
- ``hinge_side``: the door mirrored about the leaf's vertical centre line: hinge and latch edges
  swap, the handle sits as far from the map's (wrong) latch edge as from the true one, on the same
  side of the wall, and the swing is mirrored so that a pull door stays a pull door (the frame D
  turns half round: the robot's side of the door is then the other face label of the map's D);
- ``swing``: push where the map says pull and the other way round (the swing label flipped).

The physics door stays the true one; only the door the robot plans from is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.door_spec import DoorSpec, HandleSpec, make_X_DH

__all__ = ["MAP_ERRORS", "NO_MAP_ENTRY", "GROSS_KINDS", "GrossMapErrorConfig", "GrossMapError", "draw_gross_error",
           "apply_gross_error", "gross_error_rng", "other_face"]

MAP_ERRORS = ("none", "bounded", "gross")
NO_MAP_ENTRY = "no map entry"  # a trial's map_error where the robot had no entry at all (--modes nomap)
GROSS_KINDS = ("handle_type", "handle_height", "leaf_width", "hinge_side", "swing")
_TYPE_DIMS = {"lever": {"length": 0.13, "radius": 0.012}, "knob": {"length": None, "radius": 0.03},
              "pull_bar": {"length": 0.35, "radius": 0.012}, "push_bar": {"length": 0.55, "radius": 0.012}}


@dataclass(frozen=True)
class GrossMapErrorConfig:
    """share: the probability that a door's map entry is grossly wrong [1]; kinds: the kinds drawn
    from, each equally likely; handle_height_m: the grasp point's height error [m] (either sign);
    leaf_width_m: the leaf width error [m] (either sign); seed: mixed into the draw (the trial's
    own seed is too)."""

    share: float = 0.2
    kinds: tuple[str, ...] = GROSS_KINDS
    handle_height_m: float = 0.10
    leaf_width_m: float = 0.10
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"share: must be in [0, 1], got {self.share}")
        if not self.kinds or any(k not in GROSS_KINDS for k in self.kinds):
            raise ValueError(f"kinds: must be a non-empty subset of {GROSS_KINDS}, got {self.kinds}")
        for name in ("handle_height_m", "leaf_width_m"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"{name}: must be a finite length >= 0 [m], got {getattr(self, name)}")


@dataclass(frozen=True)
class GrossMapError:
    """One door's draw. kind: one of GROSS_KINDS, or "" (the map entry is only boundedly off);
    delta_m: the signed size [m] of a height or width error (0 for the others); handle_type: the
    type the map says (handle_type errors)."""

    kind: str = ""
    delta_m: float = 0.0
    handle_type: str = ""

    @property
    def text(self) -> str:
        """The trial line's ``map_error``: e.g. "handle_height +0.10 m", "handle_type knob", "none"."""
        if not self.kind:
            return "none"
        if self.kind in ("handle_height", "leaf_width"):
            return f"{self.kind} {self.delta_m:+.2f} m"
        if self.kind == "handle_type":
            return f"handle_type {self.handle_type}"
        return self.kind


def other_face(face: str) -> str:
    return "-y" if face == "+y" else "+y"


def _is_push(swing: str, face: str) -> bool:
    return (face == "+y") != (swing == "ccw")


def gross_error_rng(seed: int, config_seed: int, gross: GrossMapErrorConfig) -> np.random.Generator:
    """The gross draw's own stream of trial ``seed`` (no other draw of the trial takes from it)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(config_seed), int(gross.seed), 0x6A05]))


def draw_gross_error(rng: np.random.Generator, door: DoorSpec, face: str,
                     config: GrossMapErrorConfig = GrossMapErrorConfig()) -> GrossMapError:
    """Whether door ``door`` (true spec, the robot at ``face``) has a gross map error and which;
    the same number of draws is taken whatever comes out."""
    handle = door.handle_on(face)
    if handle is None:
        raise ValueError(f"face: door {door.name!r} has no handle on face {face!r}")
    u, k, sign, t = rng.uniform(), int(rng.integers(len(config.kinds))), rng.choice((-1.0, 1.0)), rng.uniform()
    if u >= config.share:
        return GrossMapError()
    kind = config.kinds[k]
    if kind == "handle_height":
        return GrossMapError(kind, float(sign * config.handle_height_m))
    if kind == "leaf_width":
        return GrossMapError(kind, float(sign * config.leaf_width_m))
    if kind == "handle_type":
        push = _is_push(door.swing, face)
        others = [h for h in _TYPE_DIMS if h != handle.type and (h != "push_bar" or push)]
        return GrossMapError(kind, 0.0, others[min(int(t * len(others)), len(others) - 1)])
    return GrossMapError(kind)


def _spindle_x(handle: HandleSpec) -> float:
    """The spindle's (or the bar's latch end's) x in D of a canonical handle frame [m]."""
    x = float(handle.X_DH[0, 3])
    return x + 0.5 * float(handle.length or 0.0) if handle.type in ("lever", "push_bar") else x


def _retyped(door: DoorSpec, handle: HandleSpec, new_type: str) -> HandleSpec:
    dims = _TYPE_DIMS[new_type]
    standoff = handle.standoff if handle.standoff is not None else 0.06
    X_DH = make_X_DH(width=door.width, thickness=door.thickness, face=handle.face, handle_type=new_type,
                     height=float(handle.X_DH[2, 3]), latch_offset=door.width - _spindle_x(handle),
                     standoff=float(standoff), length=float(dims["length"] or 0.0))
    return HandleSpec(face=handle.face, type=new_type, X_DH=X_DH, length=dims["length"], radius=dims["radius"],
                      standoff=float(standoff))


def _mirrored(door: DoorSpec) -> DoorSpec:
    """The door mirrored about its leaf's vertical centre line (see the module doc)."""
    X_DDm = make_transform(rot_z(np.pi), [door.width, 0.0, 0.0])  # the mirrored door's frame in D
    S = np.diag([1.0, -1.0, 1.0])
    handles = []
    for h in door.handles:
        X = np.eye(4)
        X[:3, :3] = S @ h.X_DH[:3, :3] @ S
        X[:3, 3] = S @ h.X_DH[:3, 3]
        handles.append(replace(h, face=other_face(h.face), X_DH=X))
    return replace(door, X_WD=door.X_WD @ X_DDm, swing="cw" if door.swing == "ccw" else "ccw", handles=tuple(handles))


def apply_gross_error(prior: DoorSpec, face: str, error: GrossMapError) -> tuple[DoorSpec, str]:
    """The map's door with ``error`` applied to ``prior`` (the boundedly-off map entry) and the
    face label of the robot's side in that door (the other one after a hinge-side error)."""
    handle = prior.handle_on(face)
    if handle is None:
        raise ValueError(f"face: door {prior.name!r} has no handle on face {face!r}")
    if not error.kind:
        return prior, face
    if error.kind == "handle_height":
        X_DH = np.array(handle.X_DH, dtype=float)
        X_DH[2, 3] += error.delta_m
        new = replace(handle, X_DH=X_DH)
    elif error.kind == "handle_type":
        new = _retyped(prior, handle, error.handle_type)
    elif error.kind == "leaf_width":
        return replace(prior, width=float(prior.width + error.delta_m)), face
    elif error.kind == "swing":
        return replace(prior, swing="cw" if prior.swing == "ccw" else "ccw"), face
    elif error.kind == "hinge_side":
        return _mirrored(prior), other_face(face)
    else:
        raise ValueError(f"error.kind: must be one of {GROSS_KINDS} or '', got {error.kind!r}")
    return replace(prior, handles=tuple(new if h is handle else h for h in prior.handles)), face
