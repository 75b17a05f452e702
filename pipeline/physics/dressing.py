"""What real doors have around them, drawn per trial: a kick plate, signs and posters on the leaf
and the wall, a glass vision panel in the leaf, a floor door stop, a fire-exit sign above the
frame, a light switch beside it, a second door in the same wall, cabinets and racks against the
wall, a dark or a glossy leaf (docs/physics.md#scene-dressing-dressingpy has the table of sizes and sources).

:func:`draw_dressing` draws a :class:`SceneDressing` (frozen: shapes with poses, sizes and
colours) from a generator; :func:`add_dressing` puts it into a world's MjSpec after
:func:`pipeline.physics.render.add_render_assets`; :func:`dressed_occupancy` marks what stands on
the floor tall enough for the base's LiDARs (cabinets, racks) in the occupancy map, as a map of the
place would have them. Nothing here moves a joint, a stop or the latch: the leaf keeps its one
collision box and its mass; its look is split around a vision panel.

Where the items go: geoms on the leaf are children of the ``leaf`` body, in its frame (= D when
closed); the rest are children of the static ``door_frame`` body, in D. Thin decoration (plates,
signs, posters, the switch, the second door's leaf and trim, the lintel) is visual only; the door
stop, the cabinets and the second door's lever collide with the robot (their names start with
``dress_``, which the world reports as ``walls``). Wall items go where the map has wall behind them,
on the face of its cells as the world extrudes them (a wall drawn in 5 cm cells at a slant is a
staircase: an item sits on its most protruding cell, so it floats by at most a cell's corner).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.planning.world import WorldConfig

__all__ = ["DressingConfig", "DressingGeom", "SceneDressing", "ITEM_KINDS", "SCENES", "draw_dressing",
           "add_dressing", "dressed_occupancy", "collidable_footprints_W", "GLASS_PREFIX", "LEAF_FACE_PREFIX"]

SCENES = ("dressed", "plain")
ITEM_KINDS = ("kick_plate", "leaf_sign", "poster", "wall_sign", "glass_panel", "door_stop", "exit_sign",
              "light_switch", "second_door", "cabinet", "rack", "dark_leaf", "glossy_leaf")
GLASS_PREFIX = "dress_glass"  # rendered in colour, not in depth (pipeline.physics.render)
LEAF_FACE_PREFIX = "leaf_face_"  # the leaf's look around a vision panel (labelled leaf)
_HIDDEN_GROUP = 3  # a geom group MuJoCo's default view does not draw


@dataclass(frozen=True)
class DressingConfig:
    """Per-trial probabilities [1] of each item, and its sizes. Lengths [m] as (lo, hi) ranges
    drawn uniformly; heights are above the floor to the item's centre unless named otherwise.
    wall_thickness_m: the wall's depth at the doorway, for the lintel above the frame [m];
    wall_height_m: the extruded walls' height (pipeline.physics.door_mjcf) [m]; seed: mixed into
    the draw by the caller (the trial's own stream comes first)."""

    p_kick_plate: float = 0.5
    p_kick_plate_both_faces: float = 0.4
    kick_plate_height_m: tuple[float, float] = (0.15, 0.30)   # BHMA A156.6: 6-12 in
    kick_plate_thickness_m: float = 0.0013                    # 0.050 in stainless
    kick_plate_bottom_m: tuple[float, float] = (0.005, 0.02)
    kick_plate_side_inset_m: tuple[float, float] = (0.015, 0.03)  # 1-2 in narrower than the leaf
    p_leaf_sign: float = 0.5
    leaf_sign_size_m: tuple[tuple[float, float], tuple[float, float]] = ((0.15, 0.30), (0.05, 0.10))
    leaf_sign_height_m: tuple[float, float] = (1.30, 1.60)
    p_poster: float = 0.35
    p_poster_on_leaf: float = 0.5
    poster_sizes_m: tuple[tuple[float, float], ...] = ((0.210, 0.297), (0.297, 0.420), (0.420, 0.594))  # A4-A2
    poster_height_m: tuple[float, float] = (1.30, 1.65)
    p_wall_sign: float = 0.6
    wall_sign_size_m: tuple[float, float] = (0.12, 0.25)
    wall_sign_height_m: tuple[float, float] = (1.40, 1.60)   # ADA 703.4.1: 48-60 in to the characters
    wall_sign_gap_m: tuple[float, float] = (0.08, 0.30)      # from the frame, latch side (ADA 703.4.2)
    p_glass_panel: float = 0.3
    glass_width_m: tuple[float, float] = (0.15, 0.35)
    glass_bottom_m: tuple[float, float] = (0.80, 1.20)      # ADM 2.21: the zone 500-1500 mm must be seen
    glass_top_m: tuple[float, float] = (1.50, 1.80)
    glass_latch_margin_m: float = 0.25                       # from the latch edge: room for the lock
    p_door_stop: float = 0.5
    door_stop_radius_m: tuple[float, float] = (0.022, 0.035)
    door_stop_height_m: tuple[float, float] = (0.025, 0.040)
    door_stop_reach: tuple[float, float] = (0.60, 0.85)      # of the leaf's width, from the hinge
    door_stop_clear_m: float = 0.015                          # from the leaf at its open stop
    p_exit_sign: float = 0.5
    exit_sign_size_m: tuple[tuple[float, float], tuple[float, float]] = ((0.30, 0.40), (0.15, 0.20))
    exit_sign_depth_m: tuple[float, float] = (0.02, 0.05)
    p_light_switch: float = 0.7
    light_switch_height_m: tuple[float, float] = (0.90, 1.20)  # ADM 8.3: 900-1100; ADA reach 48 in
    light_switch_gap_m: tuple[float, float] = (0.08, 0.25)
    p_second_door: float = 0.3
    second_door_gap_m: tuple[float, float] = (0.30, 1.00)    # frame to frame, never under 0.3
    second_door_width_m: tuple[float, float] = (0.80, 0.95)
    p_cabinet: float = 0.4
    p_rack: float = 0.3
    furniture_gap_m: tuple[float, float] = (0.60, 1.60)      # from the frame, beyond the leaf's swing
    leaf_dark_p: float = 0.15
    leaf_glossy_p: float = 0.15
    wall_thickness_m: float = 0.10
    wall_height_m: float = 2.5
    seed: int = 0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            if name.startswith("p_") or name.endswith("_p"):
                p = getattr(self, name)
                if not 0.0 <= p <= 1.0:
                    raise ValueError(f"{name}: a probability in [0, 1], got {p}")
        if self.second_door_gap_m[0] < 0.3:
            raise ValueError(f"second_door_gap_m: at least 0.3 m clear of the door's frame, "
                             f"got {self.second_door_gap_m}")


@dataclass(frozen=True)
class DressingGeom:
    """One shape. parent: "leaf" (moves with it) or "frame" (static); shape: box | cylinder;
    pos_P (3,) [m] and yaw_P [rad] about z in the parent's frame (D); size: MuJoCo's half sizes
    [m]; rgba in [0, 1]; specular, shininess [1]; texture: None or (builtin, rgb2) for a patterned
    face; collide: with the robot (False: visual only); hidden: collides but is not drawn."""

    name: str
    parent: str
    shape: str
    pos_P: tuple[float, float, float]
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    yaw_P: float = 0.0
    specular: float = 0.2
    shininess: float = 0.3
    texture: tuple[str, tuple[float, float, float]] | None = None
    collide: bool = False
    hidden: bool = False


@dataclass(frozen=True)
class SceneDressing:
    """items: the kinds drawn, in ITEM_KINDS order (what the trial's line names); geoms: their
    shapes; leaf_rgba / leaf_specular / leaf_shininess: the leaf's finish when dark or glossy (None:
    the scene's colour); glossy: the leaf's lacquer (the sensor's specular hole on it);
    glass_D: (x0, z0, x1, z1) [m] of the vision panel's opening in D, or None; floor_boxes_D:
    (n, 4) [x0, y0, x1, y1] [m] in D of what stands on the floor and collides (cabinets, racks, the
    stop); mapped: how many of them (the first) a LiDAR map shows (cabinets, racks)."""

    items: tuple[str, ...]
    geoms: tuple[DressingGeom, ...] = ()
    leaf_rgba: tuple[float, float, float, float] | None = None
    leaf_specular: float = 0.2
    leaf_shininess: float = 0.3
    glossy: bool = False
    glass_D: tuple[float, float, float, float] | None = None
    floor_boxes_D: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    mapped: int = 0

    @property
    def label(self) -> str:
        """The trial line's ``scene``: the items joined by commas ("none" when nothing was drawn)."""
        return ",".join(self.items) or "none"


# --------------------------------------------------------------------------------------------
# the draw
# --------------------------------------------------------------------------------------------
def _u(rng: np.random.Generator, lo_hi) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _wall_face_m(occupancy: OccupancyMap | None, X_WD: np.ndarray, x0: float, x1: float, side: float) -> float | None:
    """|y| in D [m] of the wall's face on ``side`` (±1) over x ∈ [x0, x1] in D: the most
    protruding occupied cell near y = 0; None when the map has no wall along the whole range."""
    if occupancy is None:
        return None
    xs = np.linspace(x0, x1, max(3, int(np.ceil((x1 - x0) / 0.01)) + 1))
    ys = np.arange(0.0, 0.30, 0.0025)
    gx, gy = np.meshgrid(xs, side * ys)
    p_D = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size), np.ones(gx.size)])
    p_W = (X_WD @ p_D)[:2].T
    occ = occupancy.is_occupied_W(p_W, outside=False).reshape(gx.shape)
    if not occ[0].all():  # a gap (a doorway, the map's end) under the item: no wall to hang it on
        return None
    # the face: the first free sample outward from y = 0 in each column, the largest over the columns
    first_free = np.argmax(~occ, axis=0)
    if np.any(~(~occ).any(axis=0)):
        return None  # wall as far as we looked: not a wall face near the door's plane
    return float(ys[first_free].max())


def _free(occupancy: OccupancyMap | None, X_WD: np.ndarray, box_D) -> bool:
    """Whether the map is free (not occupied) everywhere inside box_D (x0, y0, x1, y1) in D."""
    if occupancy is None:
        return True
    x0, y0, x1, y1 = box_D
    gx, gy = np.meshgrid(np.linspace(x0, x1, 12), np.linspace(y0, y1, 8))
    p_D = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size), np.ones(gx.size)])
    return not occupancy.is_occupied_W((X_WD @ p_D)[:2].T, outside=True).any()


def _colour(rng: np.random.Generator, palette) -> tuple[float, float, float, float]:
    c = np.asarray(palette[int(rng.integers(len(palette)))], dtype=float)
    return tuple(float(v) for v in np.clip(c + rng.uniform(-0.03, 0.03, 3), 0, 1)) + (1.0,)


def _bright(rng: np.random.Generator) -> tuple[float, float, float]:
    """A saturated poster colour (HSV with high S and V)."""
    h, s, v = rng.uniform(0, 1), rng.uniform(0.6, 1.0), rng.uniform(0.6, 1.0)
    k = (np.array([5.0, 3.0, 1.0]) + 6 * h) % 6
    return tuple(float(x) for x in v - v * s * np.clip(np.minimum(k, 4 - k), 0, 1))


_METALS = ((0.72, 0.72, 0.74), (0.70, 0.58, 0.30), (0.12, 0.12, 0.13))  # stainless, brass, black anodised
_SIGN_COLOURS = ((0.95, 0.95, 0.93), (0.75, 0.76, 0.78), (0.10, 0.25, 0.60), (0.75, 0.10, 0.10), (0.12, 0.12, 0.12))
_DARK_LEAVES = ((0.10, 0.07, 0.05), (0.08, 0.08, 0.09), (0.16, 0.10, 0.06), (0.05, 0.12, 0.10))
_GLOSSY_LEAVES = ((0.92, 0.92, 0.90), (0.60, 0.08, 0.08), (0.08, 0.20, 0.45), (0.10, 0.07, 0.05))
_FURNITURE = ((0.55, 0.57, 0.60), (0.80, 0.80, 0.78), (0.25, 0.27, 0.30), (0.60, 0.45, 0.30))


def draw_dressing(door: DoorSpec, occupancy: OccupancyMap | None, open_stop_rad: float, rng: np.random.Generator,
                  config: DressingConfig = DressingConfig(),
                  start_xy: np.ndarray | None = None, robot_radius_m: float = 0.40) -> SceneDressing:
    """Draw the dressing of ``door`` in ``occupancy`` (its walls; None: no wall items) from ``rng``.
    ``open_stop_rad``: the leaf's open stop (the door stop goes just beyond it); ``start_xy`` (2,):
    the robot's start, which furniture keeps ``robot_radius_m`` + 0.2 m from."""
    X_WD = np.asarray(door.X_WD, dtype=float)
    w, t, h = door.width, door.thickness, door.height
    wc = WorldConfig()
    frame_out = wc.jamb_gap_m + wc.jamb_width_m  # the frame's outer edge beyond the leaf's edges
    swing_side = 1.0 if door.swing == "ccw" else -1.0  # the face the leaf swings toward
    push_face = -swing_side
    items: list[str] = []
    geoms: list[DressingGeom] = []
    floor: list[tuple[float, float, float, float]] = []
    n_mapped = 0
    # every draw below is made whether or not its item is kept, so one item's fate never shifts the next's
    r = {name: float(rng.random()) for name in ("kick", "kick2", "lsign", "poster", "poster_leaf", "wsign", "glass",
                                                  "stop", "exit", "switch", "door2", "cab", "rack", "dark", "gloss")}
    side_draw = rng.choice([-1.0, 1.0], size=8)

    def on_leaf(name, face, x, z, sx, sz, thick, rgba, **kw):
        y = face * (t / 2 + thick / 2 + 2e-4)
        geoms.append(DressingGeom(name, "leaf", "box", (x, y, z), (sx / 2, thick / 2, sz / 2), rgba, **kw))

    def on_wall(name, face, x, z, sx, sz, thick, rgba, **kw) -> bool:
        y_face = _wall_face_m(occupancy, X_WD, x - sx / 2, x + sx / 2, face)
        if y_face is None:
            return False
        geoms.append(DressingGeom(name, "frame", "box", (x, face * (y_face + thick / 2 + 1e-3), z),
                                  (sx / 2, thick / 2, sz / 2), rgba, **kw))
        return True

    latch_x = lambda gap, size: w + frame_out + gap + size / 2  # noqa: E731 - beside the latch jamb
    hinge_x = lambda gap, size: -frame_out - gap - size / 2  # noqa: E731

    # kick plate: on the push face, sometimes both; metal, across the leaf's bottom
    kp_h, kp_bottom, kp_inset = _u(rng, config.kick_plate_height_m), _u(rng, config.kick_plate_bottom_m), \
        _u(rng, config.kick_plate_side_inset_m)
    kp_rgba = _colour(rng, _METALS)
    if r["kick"] < config.p_kick_plate:
        faces = (push_face, -push_face) if r["kick2"] < config.p_kick_plate_both_faces else (push_face,)
        for k, face in enumerate(faces):
            on_leaf(f"dress_kick_plate_{k}", face, w / 2, kp_bottom + kp_h / 2, w - 2 * kp_inset, kp_h,
                    config.kick_plate_thickness_m, kp_rgba, specular=0.8, shininess=0.8)
        items.append("kick_plate")

    # glass vision panel: an opening in the leaf on the hinge side of the handle, glazed
    g_w, g_b, g_t = _u(rng, config.glass_width_m), _u(rng, config.glass_bottom_m), _u(rng, config.glass_top_m)
    g_x1 = w - config.glass_latch_margin_m - float(rng.uniform(0.0, 0.15))
    g_x0 = g_x1 - g_w
    glass = None
    if r["glass"] < config.p_glass_panel and g_x0 > 0.12 and g_t < h - 0.2:
        glass = (g_x0, g_b, g_x1, g_t)
        geoms.append(DressingGeom(GLASS_PREFIX, "leaf", "box", ((g_x0 + g_x1) / 2, 0.0, (g_b + g_t) / 2),
                                  (g_w / 2, 0.003, (g_t - g_b) / 2), (0.75, 0.88, 0.85, 0.18), specular=1.0,
                                  shininess=1.0))
        bead, proud = 0.015, 0.004
        for face in (-1.0, 1.0):  # the glazing beads round the opening, on both faces
            y = face * (t / 2 + proud / 2)
            for k, (cx, cz, sx, sz) in enumerate((((g_x0 + g_x1) / 2, g_b - bead / 2, g_w + 2 * bead, bead),
                                                  ((g_x0 + g_x1) / 2, g_t + bead / 2, g_w + 2 * bead, bead),
                                                  (g_x0 - bead / 2, (g_b + g_t) / 2, bead, g_t - g_b),
                                                  (g_x1 + bead / 2, (g_b + g_t) / 2, bead, g_t - g_b))):
                geoms.append(DressingGeom(f"dress_bead_{'p' if face > 0 else 'n'}{k}", "leaf", "box",
                                          (cx, y, cz), (sx / 2, proud / 2, sz / 2), (0.55, 0.55, 0.57, 1.0),
                                          specular=0.6, shininess=0.6))
        items.append("glass_panel")

    # a sign on the leaf (PUSH / PULL, a room plate), above the handle, clear of the glass
    ls_w, ls_h = _u(rng, config.leaf_sign_size_m[0]), _u(rng, config.leaf_sign_size_m[1])
    ls_z, ls_face, ls_rgba = _u(rng, config.leaf_sign_height_m), side_draw[0], _colour(rng, _SIGN_COLOURS)
    ls_x = w - 0.05 - ls_w / 2 - float(rng.uniform(0.0, 0.15))
    if glass is not None and ls_x - ls_w / 2 < glass[2] + 0.03:
        ls_x = w - 0.04 - ls_w / 2  # beside the panel, toward the latch edge
    if r["lsign"] < config.p_leaf_sign and ls_x - ls_w / 2 > (glass[2] + 0.02 if glass else 0.05):
        on_leaf("dress_leaf_sign", ls_face, ls_x, ls_z, ls_w, ls_h, 0.003, ls_rgba, specular=0.4)
        items.append("leaf_sign")

    # a poster: on the leaf (centred, below the glass or without it) or on the wall further out
    pw, ph = config.poster_sizes_m[int(rng.integers(len(config.poster_sizes_m)))]
    p_z, p_face, p_gap = _u(rng, config.poster_height_m), side_draw[1], float(rng.uniform(0.4, 1.2))
    p_tex = ("checker" if rng.random() < 0.5 else "gradient", _bright(rng))
    p_rgba = _bright(rng) + (1.0,)
    if r["poster"] < config.p_poster:
        if r["poster_leaf"] < config.p_poster_on_leaf and glass is None and pw < w - 0.2:
            on_leaf("dress_poster", p_face, w / 2, p_z, pw, ph, 0.001, p_rgba, texture=p_tex, specular=0.1)
            items.append("poster")
        elif on_wall("dress_poster", p_face, (latch_x if side_draw[2] > 0 else hinge_x)(p_gap, pw), p_z, pw, ph, 0.001,
                     p_rgba, texture=p_tex, specular=0.1):
            items.append("poster")

    # a room sign on the wall, latch side (ADA), sometimes the hinge side
    ws = _u(rng, config.wall_sign_size_m)
    ws_z, ws_gap, ws_face, ws_rgba = _u(rng, config.wall_sign_height_m), _u(rng, config.wall_sign_gap_m), \
        side_draw[3], _colour(rng, _SIGN_COLOURS)
    ws_x = (latch_x if rng.random() < 0.8 else hinge_x)(ws_gap, ws)
    if r["wsign"] < config.p_wall_sign and on_wall("dress_wall_sign", ws_face, ws_x, ws_z, ws, ws * 0.8, 0.004,
                                                   ws_rgba, specular=0.4):
        items.append("wall_sign")

    # door stop: on the floor of the swing side, just beyond the leaf at its open stop
    st_r, st_h, st_reach = _u(rng, config.door_stop_radius_m), _u(rng, config.door_stop_height_m), \
        _u(rng, config.door_stop_reach) * w
    st_phi = open_stop_rad + np.deg2rad(1.0) + np.arcsin(min(1.0, (t / 2 + st_r + config.door_stop_clear_m) / st_reach))
    st_xy = st_reach * np.array([np.cos(st_phi), swing_side * np.sin(st_phi)])
    st_box = (st_xy[0] - st_r, st_xy[1] - st_r, st_xy[0] + st_r, st_xy[1] + st_r)
    st_rgba = _colour(rng, _METALS)
    if r["stop"] < config.p_door_stop and st_phi < np.deg2rad(170.0) and _free(occupancy, X_WD, st_box):
        geoms.append(DressingGeom("dress_door_stop", "frame", "cylinder", (st_xy[0], st_xy[1], st_h / 2),
                                  (st_r, st_h / 2), st_rgba, specular=0.6, shininess=0.6, collide=True))
        floor.append(st_box)
        items.append("door_stop")

    # the lintel (wall above the frame; visual) and the fire-exit sign on it
    head_top = h + wc.jamb_gap_m + wc.jamb_width_m
    has_lintel = occupancy is not None and all(
        _wall_face_m(occupancy, X_WD, x - 0.05, x + 0.05, 1.0) is not None for x in (-0.25, w + 0.25))
    if has_lintel and config.wall_height_m > head_top + 0.05:
        lz = (config.wall_height_m - head_top) / 2
        geoms.append(DressingGeom("wall_dress_lintel", "frame", "box", (w / 2, 0.0, head_top + lz),
                                  (w / 2 + frame_out + 0.03, config.wall_thickness_m / 2, lz), (0.85, 0.85, 0.8, 1.0),
                                  specular=0.05))
    ex_w, ex_h, ex_d = _u(rng, config.exit_sign_size_m[0]), _u(rng, config.exit_sign_size_m[1]), \
        _u(rng, config.exit_sign_depth_m)
    ex_face, ex_green = side_draw[4], bool(rng.random() < 0.7)
    ex_z = head_top + 0.05 + float(rng.uniform(0.0, 0.1)) + ex_h / 2
    if r["exit"] < config.p_exit_sign and has_lintel and ex_z + ex_h / 2 < config.wall_height_m - 0.02:
        y0 = ex_face * config.wall_thickness_m / 2
        body, mark = ((0.0, 0.60, 0.30, 1.0), (0.97, 0.97, 0.95, 1.0)) if ex_green else \
            ((0.97, 0.97, 0.95, 1.0), (0.85, 0.08, 0.08, 1.0))  # ISO 7010 E001 green; the US red EXIT
        geoms.append(DressingGeom("dress_exit_sign", "frame", "box", (w / 2, y0 + ex_face * ex_d / 2, ex_z),
                                  (ex_w / 2, ex_d / 2, ex_h / 2), body, specular=0.3))
        geoms.append(DressingGeom("dress_exit_sign_mark", "frame", "box",
                                  (w / 2, y0 + ex_face * (ex_d + 5e-4), ex_z), (0.3 * ex_w, 5e-4, 0.3 * ex_h), mark))
        items.append("exit_sign")

    # a light switch beside the frame, latch side mostly, at hand height
    sw_z, sw_gap, sw_face = _u(rng, config.light_switch_height_m), _u(rng, config.light_switch_gap_m), side_draw[5]
    sw_us = bool(rng.random() < 0.4)
    sw_w, sw_h = (0.070, 0.115) if sw_us else (0.086, 0.086)  # NEMA single gang; BS/DIN 86 mm
    sw_x = (latch_x if rng.random() < 0.8 else hinge_x)(sw_gap, sw_w)
    sw_rgba = _colour(rng, ((0.96, 0.96, 0.94), (0.92, 0.90, 0.84), (0.70, 0.70, 0.72)))
    if r["switch"] < config.p_light_switch and on_wall("dress_light_switch", sw_face, sw_x, sw_z, sw_w, sw_h, 0.008,
                                                       sw_rgba, specular=0.4):
        g = geoms[-1]
        rocker = (g.pos_P[0], g.pos_P[1] + sw_face * 0.006, g.pos_P[2])  # the rocker, 4 mm proud of the plate
        geoms.append(DressingGeom("dress_light_switch_rocker", "frame", "box", rocker, (0.012, 0.002, 0.02), sw_rgba))
        items.append("light_switch")

    # a second door: a closed leaf and its trim on the wall's faces, >= 0.3 m clear of this frame
    d2_w, d2_gap = _u(rng, config.second_door_width_m), _u(rng, config.second_door_gap_m)
    d2_h = float(rng.uniform(2.0, 2.1))
    d2_side, d2_latch_near = side_draw[6], bool(rng.random() < 0.5)
    d2_rgba = _colour(rng, ((0.60, 0.45, 0.30), (0.85, 0.85, 0.82), (0.35, 0.40, 0.50), (0.45, 0.30, 0.20)))
    trim = 0.06
    d2_x = (latch_x if d2_side > 0 else hinge_x)(d2_gap + trim, d2_w)
    if r["door2"] < config.p_second_door:
        placed = []
        for face in (-1.0, 1.0):
            y_face = _wall_face_m(occupancy, X_WD, d2_x - d2_w / 2 - trim, d2_x + d2_w / 2 + trim, face)
            if y_face is None:
                continue
            tag = "p" if face > 0 else "n"
            y = face * (y_face + 0.004)
            placed.append(DressingGeom(f"dress_door2_leaf_{tag}", "frame", "box", (d2_x, y, d2_h / 2),
                                       (d2_w / 2, 0.004, d2_h / 2), d2_rgba, specular=0.3))
            for k, (cx, cz, sx, sz) in enumerate(((d2_x - d2_w / 2 - trim / 2, (d2_h + trim) / 2, trim, d2_h + trim),
                                                  (d2_x + d2_w / 2 + trim / 2, (d2_h + trim) / 2, trim, d2_h + trim),
                                                  (d2_x, d2_h + trim / 2, d2_w, trim))):
                placed.append(DressingGeom(f"dress_door2_trim_{tag}{k}", "frame", "box",
                                           (cx, face * (y_face + 0.008), cz), (sx / 2, 0.008, sz / 2),
                                           (0.90, 0.90, 0.88, 1.0)))
            # its lever, on the latch side: toward this door or away from it
            toward = -d2_side if d2_latch_near else d2_side
            lx = d2_x + toward * (d2_w / 2 - 0.07)
            placed.append(DressingGeom(f"dress_door2_lever_{tag}", "frame", "box",
                                       (lx - toward * 0.06, face * (y_face + 0.06), 1.0), (0.065, 0.01, 0.01),
                                       (0.75, 0.75, 0.78, 1.0), specular=0.8, shininess=0.8, collide=True))
            placed.append(DressingGeom(f"dress_door2_neck_{tag}", "frame", "box",
                                       (lx, face * (y_face + 0.03), 1.0), (0.01, 0.03, 0.01),
                                       (0.75, 0.75, 0.78, 1.0), specular=0.8, shininess=0.8, collide=True))
        if placed:
            geoms.extend(placed)
            items.append("second_door")

    # furniture against the wall: a filing cabinet and a shelving rack, clear of the leaf's swing
    swing_reach = max(0.0, -np.cos(open_stop_rad)) * w + 0.15  # how far a fully open leaf reaches past the hinge

    def furniture(kind: str, sx: float, sy: float, sz: float, rgba, face: float, latch_side: bool, gap: float,
                  n_shelf: int) -> None:
        nonlocal n_mapped
        if not latch_side and face == swing_side:
            gap += swing_reach
        x = (latch_x if latch_side else hinge_x)(gap, sx)
        y_face = _wall_face_m(occupancy, X_WD, x - sx / 2, x + sx / 2, face)
        if y_face is None:
            return
        y = face * (y_face + 0.01 + sy / 2)
        box = (x - sx / 2, min(y - sy / 2, y + sy / 2), x + sx / 2, max(y - sy / 2, y + sy / 2))
        if not _free(occupancy, X_WD, box):
            return
        if start_xy is not None:
            p_D = np.linalg.solve(X_WD, np.array([start_xy[0], start_xy[1], 0.0, 1.0]))[:2]
            dx = max(box[0] - p_D[0], 0.0, p_D[0] - box[2])
            dy = max(box[1] - p_D[1], 0.0, p_D[1] - box[3])
            if np.hypot(dx, dy) < robot_radius_m + 0.2:
                return
        if any(not (box[2] < b[0] or b[2] < box[0] or box[3] < b[1] or b[3] < box[1]) for b in floor):
            return  # on another piece
        if kind == "cabinet":
            geoms.append(DressingGeom("dress_cabinet", "frame", "box", (x, y, sz / 2), (sx / 2, sy / 2, sz / 2), rgba,
                                      specular=0.4, collide=True))
            for k in range(int(round(sz / 0.33))):  # drawer fronts: dark gaps between them
                geoms.append(DressingGeom(f"dress_cabinet_gap{k}", "frame", "box",
                                          (x, y - face * (sy / 2 + 5e-4), 0.33 * (k + 1)), (sx / 2 - 0.02, 5e-4, 0.004),
                                          (0.1, 0.1, 0.1, 1.0)))
        else:  # a rack: one collision box, drawn as four posts and its shelves
            geoms.append(DressingGeom("dress_rack", "frame", "box", (x, y, sz / 2), (sx / 2, sy / 2, sz / 2), rgba,
                                      collide=True, hidden=True))
            px, py = sx / 2 - 0.015, sy / 2 - 0.015
            for k, (cx, cy) in enumerate(((x - px, y - py), (x + px, y - py), (x - px, y + py), (x + px, y + py))):
                geoms.append(DressingGeom(f"dress_rack_post{k}", "frame", "box", (cx, cy, sz / 2),
                                          (0.015, 0.015, sz / 2),
                                          rgba, specular=0.6))
            for k in range(n_shelf):
                geoms.append(DressingGeom(f"dress_rack_shelf{k}", "frame", "box",
                                          (x, y, 0.1 + k * (sz - 0.15) / (n_shelf - 1)), (sx / 2, sy / 2, 0.01), rgba,
                                          specular=0.6))
        floor.insert(n_mapped, box)
        n_mapped += 1
        items.append(kind)

    def where() -> tuple[float, bool, float, int]:  # the wall's face, the side of the door, the gap, shelves
        return float(rng.choice([-1.0, 1.0])), bool(rng.random() < 0.5), _u(rng, config.furniture_gap_m), \
            int(rng.integers(4, 7))

    cab = (0.47, 0.62, float(rng.choice([0.72, 1.02, 1.32])), _colour(rng, _FURNITURE), *where())
    rack = (_u(rng, (0.9, 1.2)), 0.45, _u(rng, (1.8, 2.0)), _colour(rng, _FURNITURE), *where())
    if r["cab"] < config.p_cabinet:
        furniture("cabinet", *cab)
    if r["rack"] < config.p_rack:
        furniture("rack", *rack)

    # the leaf's finish
    dark_rgba, gloss_rgba = _colour(rng, _DARK_LEAVES), _colour(rng, _GLOSSY_LEAVES)
    leaf_rgba, spec, shin, glossy = None, 0.2, 0.3, False
    if r["dark"] < config.leaf_dark_p:
        leaf_rgba, spec, shin = dark_rgba, 0.1, 0.2
        items.append("dark_leaf")
    elif r["gloss"] < config.leaf_glossy_p:
        leaf_rgba, spec, shin, glossy = gloss_rgba, 0.9, 0.9, True
        items.append("glossy_leaf")
    order = {k: i for i, k in enumerate(ITEM_KINDS)}
    return SceneDressing(items=tuple(sorted(items, key=order.__getitem__)), geoms=tuple(geoms), leaf_rgba=leaf_rgba,
                         leaf_specular=spec, leaf_shininess=shin, glossy=glossy, glass_D=glass,
                         floor_boxes_D=np.array(floor, dtype=float).reshape(-1, 4), mapped=n_mapped)


# --------------------------------------------------------------------------------------------
# into the map and the world
# --------------------------------------------------------------------------------------------
def collidable_footprints_W(door: DoorSpec, dressing: SceneDressing) -> np.ndarray:
    """(n, 4, 2) corners in W [m] of what stands on the floor and collides (cabinets, racks, stop)."""
    X_WD = np.asarray(door.X_WD, dtype=float)
    b = dressing.floor_boxes_D
    corners = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], axis=1)  # (n, 4, 2)
    return corners @ X_WD[:2, :2].T + X_WD[:2, 3]


def dressed_occupancy(occupancy: OccupancyMap, door: DoorSpec, dressing: SceneDressing | None) -> OccupancyMap:
    """``occupancy`` with the cells under the cabinets and racks marked occupied (a LiDAR map of
    the place shows them; a 3 cm door stop it does not)."""
    if dressing is None or dressing.mapped == 0:
        return occupancy
    from dataclasses import replace

    H, W = occupancy.occupancy.shape
    rc = np.stack(np.meshgrid(np.arange(H), np.arange(W), indexing="ij"), axis=-1).reshape(-1, 2)
    centres = occupancy.grid_to_world(rc)
    X_DW = np.linalg.inv(np.asarray(door.X_WD, dtype=float))
    p_D = centres @ X_DW[:2, :2].T + X_DW[:2, 3]
    grid = occupancy.occupancy.copy().reshape(-1)
    half = occupancy.resolution_m / 2  # a cell the box touches is marked
    for x0, y0, x1, y1 in dressing.floor_boxes_D[:dressing.mapped]:
        inside = ((p_D[:, 0] >= x0 - half) & (p_D[:, 0] <= x1 + half)
                  & (p_D[:, 1] >= y0 - half) & (p_D[:, 1] <= y1 + half))
        grid[inside] = 1.0
    return replace(occupancy, occupancy=grid.reshape(H, W), image_path=None)


def add_dressing(spec, door: DoorSpec, dressing: SceneDressing) -> None:
    """Add ``dressing``'s shapes, their materials and the leaf's finish to a world's MjSpec (after
    pipeline.physics.render.add_render_assets). A vision panel splits the leaf's look into four
    visual boxes round the opening; its collision box stays as it was, undrawn."""
    import mujoco

    from pipeline.physics.robot_mjcf import ENV_CONTYPE, ROBOT_CONTYPE

    bodies = {"leaf": spec.body("leaf"), "frame": spec.body("door_frame")}
    leaf_material = "leaf"
    if dressing.leaf_rgba is not None:
        leaf_material = "dress_leaf"
        spec.add_material(name=leaf_material, rgba=list(dressing.leaf_rgba), specular=dressing.leaf_specular,
                          shininess=dressing.leaf_shininess, reflectance=0.1 if dressing.glossy else 0.0)
        spec.geom("leaf_panel").material = leaf_material
    if dressing.glass_D is not None:
        panel = spec.geom("leaf_panel")
        panel.group = _HIDDEN_GROUP
        w, t, h = door.width, door.thickness, door.height
        x0, z0, x1, z1 = dressing.glass_D
        for k, (a, b, c, d) in enumerate(((0.0, 0.0, x0, h), (x1, 0.0, w, h), (x0, 0.0, x1, z0), (x0, z1, x1, h))):
            g = bodies["leaf"].add_geom(name=f"{LEAF_FACE_PREFIX}{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                        size=[(c - a) / 2, t / 2, (d - b) / 2], pos=[(a + c) / 2, 0.0, (b + d) / 2],
                                        material=leaf_material, density=0.0)
            g.contype, g.conaffinity = 0, 0
    for k, item in enumerate(dressing.geoms):
        material = f"dress_mat_{k}"
        textured = item.texture is not None
        m = spec.add_material(name=material, rgba=[1.0, 1.0, 1.0, 1.0] if textured else list(item.rgba),
                              specular=item.specular, shininess=item.shininess)
        if textured:  # the texture carries both colours; the material's white leaves them as they are
            kind, rgb2 = item.texture
            builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER if kind == "checker" else mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
            spec.add_texture(name=f"dress_tex_{k}", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=builtin,
                             rgb1=list(item.rgba[:3]), rgb2=list(rgb2), mark=mujoco.mjtMark.mjMARK_RANDOM,
                             random=0.05, markrgb=[0.1, 0.1, 0.1], width=64, height=64)
            m.textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = f"dress_tex_{k}"
            m.texrepeat = [3.0, 4.0]
            m.texuniform = False
        if item.name.startswith("wall_"):
            material = "wall"  # the lintel: the wall's own look
        gtype = mujoco.mjtGeom.mjGEOM_BOX if item.shape == "box" else mujoco.mjtGeom.mjGEOM_CYLINDER
        yaw = item.yaw_P
        g = bodies[item.parent].add_geom(name=item.name, type=gtype, size=list(item.size), pos=list(item.pos_P),
                                         quat=[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], material=material,
                                         density=0.0)  # no mass: the leaf's dynamics stay the door's
        if item.collide:
            g.contype, g.conaffinity = ENV_CONTYPE, ROBOT_CONTYPE
            g.friction = [0.8, 0.005, 0.0001]
        else:
            g.contype, g.conaffinity = 0, 0
        if item.hidden:
            g.group = _HIDDEN_GROUP
