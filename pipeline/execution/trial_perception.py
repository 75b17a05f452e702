"""The trial's look–detect–replan step (the paper's loop inside a physics trial): the executor
calls it at the end of the approach; it looks at the handle with the eye-in-hand camera, estimates
it, corrects the door by what the depth shows of the leaf, and replans when that moved more than
ξ; ``refine`` is the close second look at the pre-grasp. Split from pipeline.execution.trial,
which builds it; pipeline.execution.nomap extends it for a door the map has no entry for."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from pipeline.execution.errors import TrialErrors
from pipeline.execution.perceive import estimate_handle, look_configuration, render_capture, render_capture_mujoco
from pipeline.execution.trial_frames import trial_frame
from pipeline.geometry.se3 import invert, make_transform, needs_replan
from pipeline.io.door_spec import DoorSpec
from pipeline.perception.plane.leaf_edge import capture_points_W, latch_edge_distance
from pipeline.planning.look_approach import is_approach_only
from pipeline.planning.replan import corrected_door, door_on_estimate, upright_handle_pose
from pipeline.planning.world import CollisionChecker, PlanningWorld
from pipeline.robot.kinematics import IKConfig, solve_ik
from pipeline.robot.model import RobotModel, planar_to_transform
from pipeline.sim.scene import scene_for_door

if TYPE_CHECKING:
    from pipeline.execution.executor import Executor
    from pipeline.execution.trial import TrialCase, TrialConfig, _PlanSearch

__all__ = ["TrialPerception"]


class TrialPerception:
    """The look–detect–replan step, handed to the executor."""

    def __init__(self, case: TrialCase, prior: DoorSpec, errors: TrialErrors, robot: RobotModel, config: TrialConfig,
                 detector, rng: np.random.Generator, search: _PlanSearch, map_refusal: str = "",
                 face: str | None = None):
        self.case, self.prior, self.errors, self.robot, self.config = case, prior, errors, robot, config
        self.face = face or case.face  # the robot's side as the planned door labels it (a map's hinge may be wrong)
        self.search = search
        self.detector, self.rng = detector, rng
        self.map_refusal = map_refusal  # why the map's door gave no plan (the robot came only to look)
        self.scene = scene_for_door(case.door, case.face, rng, config.perception.sim, wall_thickness_m=0.10)
        self.world = None  # the simulation, set by run_trial: the camera renders from its truth
        self.estimate = None
        self.capture = None  # the last look's frames, for what else they show of the leaf

    def _true_camera(self):
        """X_WC (4, 4) of the camera as it really is (its mount error included): the renderer's."""
        return self.world.camera_pose() @ self.errors.camera_error

    def capture_now(self, ex: Executor):
        """The frames the camera takes from where it is now (true pose, labelled with the believed one)."""
        c = self.config.perception
        X_WC_true = self._true_camera()
        if self.config.renderer == "mujoco":
            return render_capture_mujoco(self.world, self.scene, X_WC_true, ex.believed_camera(), c, self.rng, ex.time_s)
        return render_capture(self.scene, X_WC_true, ex.believed_camera(), c, self.rng, ex.time_s)

    def _look(self, ex: Executor, door: DoorSpec | None, stage: str, wide: bool = False):
        """Capture from where the camera is now, estimate against ``door``, log the entry
        (``wide``: no new capture, the last one searched with the map's handle
        ``wide_prior_uncertainty_m`` uncertain)."""
        c = self.config.perception
        X_WC_true = self._true_camera()
        if wide:
            capture = self.capture
            c = replace(c, detect=replace(c.detect, prior_uncertainty_m=c.wide_prior_uncertainty_m))
        else:
            capture = self.capture_now(ex)
        est = estimate_handle(capture, door, self.detector, c)
        self.capture = capture
        ex.hold(c.latency_s, "observe")
        truth = self.case.door.X_WD @ self.case.door.handle_on(self.case.face).X_DH
        # the robot works in the frame it believes it is in: the estimate's error that matters is
        # against the true handle seen from the robot (W moved by the localisation error)
        X_belief_true = planar_to_transform(ex.base_est) @ invert(planar_to_transform(self.world.base_xytheta()))
        p_true_believed = (X_belief_true @ truth)[:3, 3]
        entry = {"t": ex.time_s, "stage": stage, "found": bool(est.found), "reason": est.reason,
                 "X_WH": None if est.X_WH is None else np.asarray(est.X_WH).tolist(),
                 "sigma_p_m": est.sigma_p_m, "error_mm": None, "error_in_W_mm": None,
                 "camera_distance_m": float(np.linalg.norm(X_WC_true[:3, 3] - truth[:3, 3])),
                 "localisation_error_mm": float(np.linalg.norm(p_true_believed - truth[:3, 3]) * 1e3)}
        if est.found:
            entry["error_mm"] = float(np.linalg.norm(np.asarray(est.p_WH) - p_true_believed) * 1e3)
            entry["error_in_W_mm"] = float(np.linalg.norm(np.asarray(est.p_WH) - truth[:3, 3]) * 1e3)
        ex.record.estimates.append(entry)
        if self.config.record:  # what the robot saw, for the replay (a few kB a look)
            ex.record.frames.append(trial_frame(capture, est, stage=stage, X_WC_true=X_WC_true, X_WH_true=truth,
                                                X_WH_true_believed=X_belief_true @ truth))
        return est

    def refine(self, ex: Executor) -> np.ndarray | None:
        """The close second look at the pre-grasp: a translation (4, 4) in W, or None."""
        c, robot = self.config.perception, self.robot
        sample = ex.ref.sample(ex.tau)
        X_pre = robot.ee_pose(sample.base_xytheta, sample.q)
        X_back = X_pre @ make_transform(None, [0.0, 0.0, -c.refine_backoff_m])
        res = solve_ik(robot, X_back, ex.base_est, ex.q_cmd, IKConfig(max_iters=80, tol_pos_m=1e-4, tol_rot_rad=1e-3,
                                                                      damping=0.01), q_posture=sample.q)
        lo, hi = robot.q_lower + c.joint_margin_rad, robot.q_upper - c.joint_margin_rad
        if not res.success or np.any(res.q < lo) or np.any(res.q > hi):
            ex.record.event(ex.time_s, "refine: no pose to look from; grasping on the first estimate")
            return None
        ex.joint_move(res.q, "observe")
        ex.hold(c.settle_s, "observe")
        door = ex.planned_door
        est = self._look(ex, door, "refine")
        if not est.found:
            ex.record.event(ex.time_s, f"refine: handle not found ({est.reason}); grasping on the first estimate")
            return None
        X_WH_planned = door.X_WD @ door.handle_on(self.face).X_DH
        delta = np.asarray(est.p_WH) - X_WH_planned[:3, 3]
        confirmed = False
        if np.linalg.norm(delta) > c.refine_max_correction_m:
            # the close look disagrees with the far one by more than either should err: a second
            # capture from here decides (the close one is the better measurement when it repeats)
            again = self._look(ex, door, "refine")
            gap = np.linalg.norm(np.asarray(again.p_WH) - np.asarray(est.p_WH)) if again.found else np.inf
            if gap > c.refine_agreement_m:
                ex.record.event(ex.time_s, f"refine: correction of {np.linalg.norm(delta) * 1e3:.0f} mm refused "
                                                 "(larger than the bound, not repeated by a second look); "
                                                 "grasping on the first estimate")
                return None
            p_seen = 0.5 * (np.asarray(est.p_WH) + np.asarray(again.p_WH))
            delta, confirmed = p_seen - X_WH_planned[:3, 3], True
            ex.record.event(ex.time_s, f"refine: two close looks agree within {gap * 1e3:.1f} mm, "
                                             f"{np.linalg.norm(delta) * 1e3:.0f} mm off the first estimate")
        if np.linalg.norm(delta) > c.xi_m:
            # far enough to matter for the clearances the plan was checked with: plan again
            X_WH_new = make_transform(X_WH_planned[:3, :3], X_WH_planned[:3, 3] + delta)  # orientation: the wide look
            # the door moved with the handle; when two close looks overrule the first look, its
            # face as that look measured it goes with it, and the face is taken from the close
            # looks (their latch edge is not: from 15-25 cm the bare strips beside the handle are
            # at the frame's border)
            seen = (self._door_seen(ex, door, X_WH_new, again, latch_edge=False) if confirmed
                    else corrected_door(door, X_WH_planned, X_WH_new))
            new = self.search.replan_door(ex.plan, ex.tau, seen, robot=robot, occupancy=self.case.occupancy,
                                          face=self.face, base_now=ex.base_est, q_now=ex.read_q())
            if new.ok:
                ex.replace_plan(new, seen)
                ex.record.event(ex.time_s, f"refine: the handle is {np.linalg.norm(delta) * 1e3:.1f} mm off "
                                                 f"the plan; replanned ({new.duration_s:.1f} s)")
                return None
        if confirmed:
            ex.record.event(ex.time_s, "refine: no plan on the close looks; grasping on the first estimate")
            return None
        ex.record.event(ex.time_s, f"refine: grasp moved by {np.linalg.norm(delta) * 1e3:.1f} mm")
        return make_transform(None, delta)

    def __call__(self, ex: Executor) -> None:
        c, robot = self.config.perception, self.robot
        door = ex.planned_door
        X_WH_planned = door.X_WD @ door.handle_on(self.face).X_DH
        came_to_look = is_approach_only(ex.plan)
        checker = CollisionChecker(robot, PlanningWorld(door, self.case.occupancy, ex.base_est[:2]),
                                   margin_m=0.01)
        look = look_configuration(robot, X_WH_planned, ex.base_est, ex.read_q(), checker, c)
        if look is None:
            if came_to_look:
                ex.abort(f"no plan: {self.map_refusal}; and no look pose from the standoff", "plan")
            ex.record.event(ex.time_s, "perception: no reachable, collision-free look pose; prior plan kept")
            return
        ex.joint_move(look[0], "observe")
        ex.hold(c.settle_s, "observe")
        est = self.estimate = self._on_leaf(ex, door, self._look(ex, self.prior, "look"))
        if not est.found and c.wide_prior_uncertainty_m > c.detect.prior_uncertainty_m:
            # nothing where the map has the handle: a map grossly off (its height, say) is searched
            # around, on the same frames
            wide = self._on_leaf(ex, door, self._look(ex, self.prior, "look", wide=True))
            ex.record.event(ex.time_s, f"perception: no handle in the map's box ({est.reason}); "
                                       f"searched {c.wide_prior_uncertainty_m * 1e2:.0f} cm around it: "
                                       + ("found" if wide.found else f"none ({wide.reason})"))
            est = self.estimate = wide if wide.found else est
        if not est.found:
            if came_to_look:
                ex.abort(f"no plan: {self.map_refusal}; and the handle was not seen ({est.reason})", "plan")
            ex.record.event(ex.time_s, f"perception: handle not found ({est.reason}); prior plan kept")
            return
        try:  # the door through the seen handle, plumb (see upright_handle_pose)
            X_WH_seen = upright_handle_pose(door, self.face, est.p_WH, est.n_W)
        except ValueError:
            X_WH_seen = np.asarray(est.X_WH, dtype=float)
        seen = self._door_seen(ex, door, X_WH_seen, est)
        if came_to_look:
            self._plan_on_estimate(ex, seen)
            return
        if not (needs_replan(X_WH_planned, X_WH_seen, c.xi_m) or needs_replan(door.X_WD, seen.X_WD, c.xi_m)):
            ex.record.event(ex.time_s, "perception: estimate within ξ of the plan; no replan")
            return
        new = self.search.replan_door(ex.plan, ex.tau, seen, robot=robot, occupancy=self.case.occupancy,
                                      face=self.face, base_now=ex.base_est, q_now=ex.read_q())
        if not new.ok:
            ex.record.event(ex.time_s, f"perception: replan refused ({new.reason}); prior plan kept")
        else:
            ex.replace_plan(new, seen)
            ex.record.event(ex.time_s, f"perception: replanned ({new.duration_s:.1f} s)")

    def _on_leaf(self, ex: Executor, door: DoorSpec, est):
        """``est``, or a not-found one when what it found lies more than ``off_leaf_tolerance_m``
        beyond ``door``'s leaf along it (a jamb, or the casing by the hinge of a door the map has
        the wrong way round, is not the handle); the record's entry says why. The leaf is taken
        to reach at least the map's handle and its box (a map's leaf may be too narrow for it)."""
        if not est.found:
            return est
        c = self.config.perception
        p_D = invert(door.X_WD) @ np.append(np.asarray(est.p_WH, dtype=float), 1.0)
        x_map = float(door.handle_on(self.face).X_DH[0, 3])
        lo, hi = min(0.0, x_map - c.detect.prior_uncertainty_m), max(door.width, x_map + c.detect.prior_uncertainty_m)
        off = max(lo - p_D[0], p_D[0] - hi, 0.0)
        if off <= c.off_leaf_tolerance_m:
            return est
        reason = f"no handle: what was found lies {off * 1e3:.0f} mm beyond the map's leaf"
        ex.record.estimates[-1]["refused"] = reason
        return replace(est, found=False, reason=reason)

    def _door_seen(self, ex: Executor, door: DoorSpec, X_WH_seen: np.ndarray, est,
                   latch_edge: bool = True) -> DoorSpec:
        """The door through the seen handle with the leaf's face and (``latch_edge``) its latch
        edge as measured in the last capture (:func:`door_on_estimate`); the offsets ``door``
        has where they were not."""
        c, handle = self.config.perception, door.handle_on(self.face)
        if not c.leaf_from_depth:
            return corrected_door(door, door.X_WD @ handle.X_DH, X_WH_seen)
        edge = None
        if latch_edge:
            X_WD = X_WH_seen @ invert(handle.X_DH)
            mapped = door.width - handle.X_DH[0, 3]  # the grasp point to latch edge as believed [m]
            edge_config = replace(c.leaf_edge, search_m=max(c.leaf_edge.search_m, mapped + 0.08))
            clear = (handle.radius or 0.0) + 0.01 if handle.type == "pull_bar" else 0.0
            edge = latch_edge_distance(capture_points_W(self.capture, est.frame_index, edge_config.stride_px),
                                       est.plane_W, X_WH_seen[:3, 3], X_WD[:3, 0], edge_config, clear)
        found = edge is not None and edge.found
        seen, note = door_on_estimate(door, self.face, X_WH_seen, est.plane_W,
                                      edge.distance_m if found else None, c.max_leaf_correction_m,
                                      c.max_width_correction_m)
        ex.record.event(ex.time_s, "perception: " + (note or "the handle's offset on the leaf kept")
                        + ("" if edge is None or found else f" (latch edge not measured: {edge.reason})"))
        return seen

    def _plan_on_estimate(self, ex: Executor, seen: DoorSpec) -> None:
        """The whole opening planned on the door as seen, from where the robot stands (it came
        only to look), whatever ξ says; the run stops when none is found."""
        new = self.search.first_plan(seen, self.face, self.robot, self.case.occupancy, ex.base_est, ex.read_q())
        if not new.ok:
            ex.abort(f"no plan: {self.map_refusal}; after looking: {new.reason}", "plan")
        ex.replace_plan(new, seen)
        ex.record.event(ex.time_s, f"perception: planned on the estimate after looking ({new.duration_s:.1f} s)")
