"""The planner's world: the map's walls (occupancy grid extruded to a height), the door leaf at any
swing angle, and the robot's own links, checked with coal through pinocchio's GeometryModel.

Two views of the same walls:
- 2D: a distance field over the grid (metres to the nearest obstacle cell) for fast footprint
  checks of the base approach (OMPL validity), with the closed leaf drawn in;
- 3D: one coal BVH mesh of extruded boxes (one per rectangle of occupied cells: row runs merged
  across rows that span the same columns), cropped
  to a window around the door and the start, for arm + base + self collision at every waypoint.
The doorway itself (x in [0, width], |y| <= doorway_clear_depth_m in D) is cleared from the grid:
maps draw a closed door as wall, and the leaf is modelled exactly instead. The door is where the
robot believes it, off by its localisation error (about a centimetre), so the cells cleared stop
doorway_carve_inset_m short of the doorway's half-cell rim: a wall cell just past the frame is not
cleared away because the door was believed a centimetre over.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from scipy import ndimage

from pipeline.geometry.se3 import invert, make_transform, rot_z
from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.robot.model import RobotModel

__all__ = ["WorldConfig", "PlanningWorld", "CollisionChecker", "door_leaf_pose", "wall_rectangles_W", "jamb_boxes_W"]


@dataclass(frozen=True)
class WorldConfig:
    """wall_height_m: extrusion height of occupied cells [m]; unknown_is_obstacle: treat unknown
    cells as walls; doorway_clear_depth_m: half-depth of the doorway band cleared from the grid
    [m]; window_margin_m: 3D walls are kept within this distance of the door and the start [m];
    grid_margin_m: size of the synthetic grid around door and start when there is no map [m];
    grid_resolution_m: its cell size [m]; jamb_width_m [m], jamb_gap_m [m], jamb_depth_m [m]: the
    door frame's jambs on either side of the closed leaf (a gap from its edges, their depth across
    the wall) — too thin for a 5 cm map to show, there on every real door; doorway_carve_inset_m:
    cells within this of the cleared band's ends along the leaf are kept [m] (0 for the world as
    it is, where the door is known exactly)."""

    wall_height_m: float = 2.5
    unknown_is_obstacle: bool = True
    doorway_clear_depth_m: float = 0.15
    window_margin_m: float = 3.0
    grid_margin_m: float = 3.0
    grid_resolution_m: float = 0.05
    jamb_width_m: float = 0.02
    jamb_gap_m: float = 0.003
    jamb_depth_m: float = 0.10
    doorway_carve_inset_m: float = 0.015


def door_leaf_pose(door: DoorSpec, angle_rad: float) -> np.ndarray:
    """X_W<leaf centre> (4, 4) of the leaf box opened by ``angle_rad`` (signed by the swing)."""
    sign = 1.0 if door.swing == "ccw" else -1.0
    return door.X_WD @ make_transform(rot_z(sign * angle_rad)) @ make_transform(
        None, [door.width / 2.0, 0.0, door.height / 2.0])


def _cell_centres_W(shape: tuple[int, int], resolution: float, origin_xyyaw: np.ndarray) -> np.ndarray:
    """(H, W, 2) centres in W of grid cells in image orientation (row 0 = top)."""
    H, W = shape
    cols = (np.arange(W) + 0.5) * resolution
    rows_y = (H - 1 - np.arange(H) + 0.5) * resolution
    gx, gy = np.meshgrid(cols, rows_y)
    c, s = np.cos(origin_xyyaw[2]), np.sin(origin_xyyaw[2])
    x = origin_xyyaw[0] + c * gx - s * gy
    y = origin_xyyaw[1] + s * gx + c * gy
    return np.stack([x, y], axis=-1)


class PlanningWorld:
    """Obstacles for one door-opening problem.

    ``distance_m(p_W (N, 2)) -> (N,)``: clearance [m] to the nearest wall or closed-leaf cell
    (outside the grid: 0). ``walls_bvh``: coal mesh (None when nothing is occupied nearby).
    """

    def __init__(self, door: DoorSpec, occupancy: OccupancyMap | None, start_xy: np.ndarray,
                 config: WorldConfig = WorldConfig()):
        self.door = door
        self.config = config
        self._jambs_D = None
        start_xy = np.asarray(start_xy, dtype=float).reshape(2)
        if occupancy is not None:
            obstacle = occupancy.occupied_mask()
            if config.unknown_is_obstacle:
                obstacle = obstacle | occupancy.unknown_mask()
            res = occupancy.resolution_m
            origin = np.asarray(occupancy.origin_xyyaw, dtype=float)
        else:
            res = config.grid_resolution_m
            pts = np.vstack([door.X_WD[:2, 3], (door.X_WD @ [door.width, 0, 0, 1])[:2], start_xy])
            lo = pts.min(axis=0) - config.grid_margin_m
            hi = pts.max(axis=0) + config.grid_margin_m
            W, H = np.ceil((hi - lo) / res).astype(int)
            obstacle = np.zeros((H, W), dtype=bool)
            origin = np.array([lo[0], lo[1], 0.0])
        self.resolution_m = float(res)
        self.origin_xyyaw = origin
        self.shape = obstacle.shape
        centres_W = _cell_centres_W(obstacle.shape, res, origin)
        X_DW = invert(door.X_WD)
        c_D = centres_W @ X_DW[:2, :2].T + X_DW[:2, 3]  # the door frame's z is vertical
        rim = 0.5 * res - config.doorway_carve_inset_m
        doorway = ((c_D[..., 0] >= -rim) & (c_D[..., 0] <= door.width + rim)
                   & (np.abs(c_D[..., 1]) <= max(config.doorway_clear_depth_m, door.thickness / 2.0)))
        walls = obstacle & ~doorway
        self.walls_mask = walls
        # the closed leaf, for the 2D approach check: cells within the leaf rectangle (grown by half a cell)
        leaf = ((c_D[..., 0] >= -0.5 * res) & (c_D[..., 0] <= door.width + 0.5 * res)
                & (np.abs(c_D[..., 1]) <= door.thickness / 2.0 + 0.5 * res))
        blocked = walls | leaf
        self._edt_m = ndimage.distance_transform_edt(~blocked) * res if blocked.any() else \
            np.full(blocked.shape, 1e9)
        # walls only (the leaf moves): distance and its gradient in grid axes, for IK wall avoidance
        self._wall_edt_m = ndimage.distance_transform_edt(~walls) * res if walls.any() else \
            np.full(walls.shape, 1e9)
        d_row, d_col = np.gradient(self._wall_edt_m)
        self._wall_grad_G = np.stack([d_col, -d_row], axis=-1) / res  # +col is +x_G, +row is -y_G
        self._R_WG = np.array([[np.cos(origin[2]), -np.sin(origin[2])], [np.sin(origin[2]), np.cos(origin[2])]])
        self._labels: dict[float, np.ndarray] = {}

        # 3D walls: runs of occupied cells per row, within a window around door and start
        hinge, latch = door.X_WD[:2, 3], (door.X_WD @ [door.width, 0, 0, 1])[:2]
        lo = np.minimum(np.minimum(hinge, latch), start_xy) - config.window_margin_m
        hi = np.maximum(np.maximum(hinge, latch), start_xy) + config.window_margin_m
        in_window = np.all((centres_W >= lo) & (centres_W <= hi), axis=-1)
        self._walls_3d, self._centres_W = walls & in_window, centres_W
        self.walls_bvh = self._extrude(self._walls_3d, centres_W, res, config.wall_height_m)

    # -- 2D ----------------------------------------------------------------------------------
    def distance_m(self, p_W: np.ndarray) -> np.ndarray:
        """(N,) clearance [m] of points p_W (N, 2) from walls and the closed leaf (cell centres)."""
        p_W = np.asarray(p_W, dtype=float).reshape(-1, 2)
        row, col, inside = self._cells(p_W)
        d = np.zeros(len(p_W))
        d[inside] = self._edt_m[row[inside], col[inside]]
        return d

    def _cells(self, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p_G = (p_W - self.origin_xyyaw[:2]) @ self._R_WG
        col = np.floor(p_G[:, 0] / self.resolution_m).astype(np.int64)
        row = self.shape[0] - 1 - np.floor(p_G[:, 1] / self.resolution_m).astype(np.int64)
        inside = (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        return row, col, inside

    def wall_distance_gradient(self, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) distance [m] of p_W (N, 2) to the nearest wall cell or door jamb (leaf excluded)
        and (N, 2) its gradient in W (unit-ish, pointing away from it); off the grid: the jambs'
        alone, or 0 and 0."""
        p_W = np.asarray(p_W, dtype=float).reshape(-1, 2)
        row, col, inside = self._cells(p_W)
        # the IK's wall term asks every iteration for a dozen points: clipped gathers and selects
        # instead of masked assignments (the same values, a third of the time)
        row = np.minimum(np.maximum(row, 0), self.shape[0] - 1)  # np.clip's values, without its wrapper
        col = np.minimum(np.maximum(col, 0), self.shape[1] - 1)
        d = np.where(inside, self._wall_edt_m[row, col], np.inf)
        g = np.where(inside[:, None], self._wall_grad_G[row, col] @ self._R_WG.T, 0.0)
        d_j, g_j = self._jamb_distance(p_W)
        closer = d_j < d
        d = np.where(closer, d_j, d)
        g = np.where(closer[:, None], g_j, g)
        return np.where(np.isfinite(d), d, 0.0), g

    def _jamb_distance(self, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) planar distance [m] to the nearest jamb rectangle and (N, 2) the unit direction away
        from it in W (the jambs are thinner than a cell, so the grid does not hold them)."""
        if self._jambs_D is None:  # the IK's wall term asks every iteration: the door is fixed
            X_DW = invert(self.door.X_WD)
            boxes = jamb_boxes_W(self.door, self.config)
            self._jambs_D = (X_DW[:2, :2].T.copy(), X_DW[:2, 3].copy(),
                             np.array([(X_DW @ X_WJ)[:2, 3] for _, X_WJ, _ in boxes]),
                             np.array([np.array(size[:2]) / 2.0 for _, _, size in boxes]))
        R_DW_T, t_DW, centres_D, halves = self._jambs_D
        p_D = p_W @ R_DW_T + t_DW
        off = p_D[:, None, :] - centres_D[None]  # (N, jambs, 2)
        outside = np.maximum(np.abs(off) - halves[None], 0.0) * np.sign(off)  # from the box to the point
        dist = np.sqrt((outside * outside).sum(axis=2))
        nearest = np.argmin(dist, axis=1)  # the first jamb on a tie
        rows = np.arange(len(p_W))
        best_d, best_out = dist[rows, nearest], outside[rows, nearest]
        with np.errstate(invalid="ignore", divide="ignore"):
            best_g = np.where(best_d[:, None] > 0.0, best_out / best_d[:, None], 0.0)
        return best_d, best_g @ self.door.X_WD[:2, :2].T

    def same_free_region(self, p_a: np.ndarray, p_b: np.ndarray, radius_m: float) -> bool:
        """Whether a disc of ``radius_m`` [m] can slide from p_a to p_b (2,) without touching an
        obstacle cell: both centres in one connected component of {clearance > radius}. Any
        footprint that contains such a disc needs this to drive between them."""
        key = round(float(radius_m), 4)
        labels = self._labels.get(key)
        if labels is None:
            labels, _ = ndimage.label(self._edt_m > radius_m)
            self._labels[key] = labels
        rc = []
        for p in (p_a, p_b):
            row, col, inside = self._cells(np.asarray(p, dtype=float).reshape(1, 2))
            if not inside[0]:
                return True  # off the grid: let the planner decide
            rc.append(labels[row[0], col[0]])
        return bool(rc[0] != 0 and rc[0] == rc[1])

    def bounds_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (2,), hi (2,)) of the grid in W [m] (axis-aligned box around the grid)."""
        H, W = self.shape
        corners = np.array([[0, 0], [W, 0], [0, H], [W, H]], dtype=float) * self.resolution_m
        corners_W = corners @ self._R_WG.T + self.origin_xyyaw[:2]
        return corners_W.min(axis=0), corners_W.max(axis=0)

    # -- 3D ----------------------------------------------------------------------------------
    @staticmethod
    def _extrude(mask: np.ndarray, centres_W: np.ndarray, res: float, height: float):
        quads = wall_rectangles_W(mask, centres_W, res)
        if len(quads) == 0:
            return None
        n = len(quads)
        verts = np.concatenate([np.concatenate([quads, np.zeros((n, 4, 1))], axis=2),
                                np.concatenate([quads, np.full((n, 4, 1), height)], axis=2)], axis=1)
        box_tris = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1],
                             [1, 5, 6], [1, 6, 2], [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0]])
        tris = (box_tris[None, :, :] + 8 * np.arange(n)[:, None, None]).reshape(-1, 3)
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(len(tris), 8 * n)
        bvh.addVertices(verts.reshape(-1, 3))
        bvh.addTriangles(tris.astype(np.int64))
        bvh.endModel()
        return bvh

    def wall_rectangles(self) -> np.ndarray:
        """(n, 4, 2) corners in W of the walls kept for 3D checks, as rectangles of whole cells."""
        return wall_rectangles_W(self._walls_3d, self._centres_W, self.resolution_m)


def jamb_boxes_W(door: DoorSpec, config: WorldConfig = WorldConfig()) -> list[tuple[str, np.ndarray, tuple]]:
    """The frame's two jambs: [(name, X_W<box centre> (4, 4), (size x, y, z) [m])] in D's axes."""
    w, g, jw = door.width, config.jamb_gap_m, config.jamb_width_m
    depth = max(config.jamb_depth_m, door.thickness + 0.02)
    out = []
    for name, x0 in (("jamb_hinge", -g - jw), ("jamb_latch", w + g)):
        out.append((name, door.X_WD @ make_transform(None, [x0 + jw / 2.0, 0.0, door.height / 2.0]),
                    (jw, depth, door.height)))
    return out


def wall_rectangles_W(mask: np.ndarray, centres_W: np.ndarray, res: float) -> np.ndarray:
    """Occupied cells of ``mask`` (H, W) as rectangles: runs of cells per row, merged with the runs
    of the rows below that span the same columns. Returns (n, 4, 2) corners in W (counter-clockwise
    in the grid's own axes), from the cell centres ``centres_W`` (H, W, 2) of cell size ``res``."""
    if not mask.any():
        return np.zeros((0, 4, 2))
    H, W = mask.shape
    padded = np.zeros((H, W + 2), dtype=np.int8)
    padded[:, 1:-1] = mask
    edges = np.diff(padded, axis=1)
    r0, c0 = np.nonzero(edges == 1)   # run starts (column index of first cell)
    r1, c1 = np.nonzero(edges == -1)  # run ends (one past the last cell)
    order0, order1 = np.lexsort((c0, r0)), np.lexsort((c1, r1))
    rows, c_start, c_end = r0[order0], c0[order0], c1[order1]
    # merge runs with the same columns on consecutive rows into one rectangle
    order = np.lexsort((rows, c_end, c_start))
    rows, c_start, c_end = rows[order], c_start[order], c_end[order]
    new = np.ones(len(rows), dtype=bool)
    new[1:] = (c_start[1:] != c_start[:-1]) | (c_end[1:] != c_end[:-1]) | (rows[1:] != rows[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:] - 1, len(rows) - 1)
    top, bottom, cs, ce = rows[first], rows[last], c_start[first], c_end[first]
    # corners: the first cell's left edge to the last cell's right edge, the top row's upper
    # edge to the bottom row's lower edge (row index grows downward, -y in the grid)
    ux = (centres_W[0, 1] - centres_W[0, 0]) / res if W > 1 else np.array([1.0, 0.0])
    uy = np.array([-ux[1], ux[0]])
    half = 0.5 * res
    a = centres_W[bottom, cs] - ux * half - uy * half
    b = centres_W[bottom, ce - 1] + ux * half - uy * half
    c = centres_W[top, ce - 1] + ux * half + uy * half
    d = centres_W[top, cs] - ux * half + uy * half
    return np.stack([a, b, c, d], axis=1)


class CollisionChecker:
    """Robot (self), robot vs walls, robot vs the door leaf, through pinocchio + coal.

    ``first_collision(base_xytheta, q, door_angle_rad) -> str | None`` names the colliding pair
    ("link4 vs walls"). Neighbouring links and the robot YAML's ignore_pairs are not checked.
    ``margin_m`` [m]: base-vs-walls/leaf pairs closer than this count as colliding, arm links a
    third of it (the planner checks configurations a few cm apart, the base moving furthest; the
    margin covers what happens between them).
    """

    def __init__(self, robot: RobotModel, world: PlanningWorld, margin_m: float = 0.0):
        self.robot = robot
        self.world = world
        gm = robot.geom_model.copy()
        model = robot.model
        n_robot = len(gm.geometryObjects)
        link_of = [model.frames[g.parentFrame].name for g in gm.geometryObjects]
        ignore = {frozenset(p) for p in robot.collision_ignore_pairs}
        parents = list(model.parents)

        def joint_chain_adjacent(ja: int, jb: int) -> bool:
            return ja == jb or parents[ja] == jb or parents[jb] == ja

        for i in range(n_robot):
            for j in range(i + 1, n_robot):
                gi, gj = gm.geometryObjects[i], gm.geometryObjects[j]
                if joint_chain_adjacent(gi.parentJoint, gj.parentJoint):
                    continue
                if frozenset((link_of[i], link_of[j])) in ignore:
                    continue
                gm.addCollisionPair(pin.CollisionPair(i, j))
        door = world.door
        leaf = coal.Box(door.width, door.thickness, door.height)
        self._leaf_id = gm.addGeometryObject(pin.GeometryObject("door_leaf", 0, 0, pin.SE3.Identity(), leaf))
        env_ids = [self._leaf_id]
        for name, X_WJ, size in jamb_boxes_W(door, world.config):
            env_ids.append(gm.addGeometryObject(pin.GeometryObject(name, 0, 0, pin.SE3(X_WJ), coal.Box(*size))))
        if world.walls_bvh is not None:
            env_ids.append(gm.addGeometryObject(pin.GeometryObject("walls", 0, 0, pin.SE3.Identity(),
                                                                   world.walls_bvh)))
        for e in env_ids:
            for i in range(n_robot):
                gm.addCollisionPair(pin.CollisionPair(i, e))
        self.geom_model = gm
        self.geom_data = gm.createData()
        if margin_m > 0.0:
            for k, pair in enumerate(gm.collisionPairs):
                if pair.second in env_ids:
                    on_base = gm.geometryObjects[pair.first].parentJoint <= 1  # the planar root joint
                    self.geom_data.collisionRequests[k].security_margin = float(margin_m if on_base
                                                                                 else margin_m / 3.0)
        self.data = model.createData()
        self._names = link_of + [gm.geometryObjects[e].name for e in env_ids]
        self._leaf_angle = None

    def _set_leaf(self, angle_rad: float) -> None:
        if self._leaf_angle != angle_rad:
            self.geom_model.geometryObjects[self._leaf_id].placement = pin.SE3(door_leaf_pose(self.world.door,
                                                                                               angle_rad))
            self._leaf_angle = angle_rad

    def first_collision(self, base_xytheta: np.ndarray, q: np.ndarray, door_angle_rad: float) -> str | None:
        self._set_leaf(float(door_angle_rad))
        qp = self.robot.to_pin(np.asarray(base_xytheta, dtype=float), np.asarray(q, dtype=float))
        hit = pin.computeCollisions(self.robot.model, self.data, self.geom_model, self.geom_data, qp, True)
        if not hit:
            return None
        for k, pair in enumerate(self.geom_model.collisionPairs):
            if self.geom_data.collisionResults[k].isCollision():
                return f"{self._names[pair.first]} vs {self._names[pair.second]}"
        return "unknown pair"
