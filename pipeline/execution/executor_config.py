"""The executor's settings (:class:`ExecutorConfig`) and what a run returns
(:class:`ExecutionOutcome`); see :mod:`pipeline.execution.executor`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.execution.compliance import ComplianceConfig
from pipeline.execution.door_model import DoorModelConfig
from pipeline.planning.door_plan import PlanResult

__all__ = ["ExecutorConfig", "ExecutionOutcome"]


@dataclass(frozen=True)
class ExecutorConfig:
    """control_rate_hz [Hz]; telemetry_every: record every n-th control period; compliance: the
    admittance in contact (False: stiff tracking, the ablation); online_door_model: re-target the
    swing onto the hinge estimated from the hand's path; hand_force_limit_n [N]: the hand force's
    mean over force_limit_hold_s [s] above it stops the robot; slow_force_n [N] / pause_force_n [N]: the plan's clock
    slows above the first and stops at the second; grip_force_n [N]: the fingers' force while
    holding (a handle the plan lets pivot turns between the pads at the same force); grip_close_s / grip_open_s: time allowed to close / open [s];
    min_grip_fraction: fingers closed below this share of the handle's diameter mean nothing is
    held [1]; overturn_rad [rad], overdepress_m [m]: beyond the plan's turn / depression, so the
    handle reaches its stop; knob_overturn_rad [rad]: the same for a knob (none: the plan's knob
    turn, 85°, already passes the deepest release, and a knob held turned through the swing keeps
    the gripper upright, clear of the latch jamb, only at the plan's angle: 10° further tilted the
    gripper's body onto the jamb, v8 doors 88 and 172); retry_overturn_rad [rad], retry_overdepress_m [m]: added on the retry;
    unlatch_open_rad: the leaf must have opened this much by the end of the unlatch phase [rad];
    latched_force_n [N], latched_hold_s [s], latched_check_until_rad [rad]: with the handle
    held (a lever or knob turned, a bar pressed or pulled), in the unlatch and in the swing until
    the hand's path reads this leaf angle, the hand force above latched_force_n for latched_hold_s means the bolt is still in the
    strike, which the retry answers by a regrasp and a further turn (a leaf that has given needs
    less: the unlatch peaks of opened lever and knob doors measure 21-41 N; a pinched handle pushed
    or pulled harder slides between the pads, so the hand's own path cannot tell; a bar pressed
    on a locked door moves the hand in the same way; a hand slipping off there says the same);
    latched_cap_force_n [N]: there, a hand force above it is at once the same verdict, so the
    tries on a locked door stay bounded (the guarded clock stops at pause_force_n already: more
    force gains no progress, only overshoot; the cap sits above it as a hinge 3 cm off its belief
    loads a stiffly held hand to 56 N for a moment without any latch, test_executor.py's stiff
    ablation; a bar pressed on a locked door reads as a leaf that opened a few degrees and is
    caught in the swing);
    locked_leaf_rad [rad]: a turn that stalls or slips, a stall or a leaf not given at the end of the
    unlatch, with the leaf read below this angle (the still-latched check's span), is the bolt
    still in the strike (the regrasp retry), and after the retries the robot's verdict "locked"
    (it stops and says so rather than force the door);
    stall_s: the clock stopped this long is a stall [s]; pass_blocked_m: in a pass, the base
    this far behind its path stops the robot (the leaf does not give) [m]; push_blocked_m: where
    the base pushes the closed leaf open (a body push), the base this far behind its path is the
    leaf not giving, beside the hand's still-latched check [m]; push_pace_m: there
    the plan's clock waits while the base is this far behind its path (the hand rides on the
    handle where the base has put the leaf; a clock stopped for stall_s is a stall) [m]; lag_limit_rad: the leaf behind the plan
    by more is a stall [rad]; torque_saturation_s: a joint at its torque limit this long stops [s];
    blend_s: joint offsets at a switch to free motion decay over this [s]; backoff_m: hand
    retreat before a regrasp [m]; retries: how many; time_limit_factor [1], time_limit_extra_s
    [s]: the trial's time limit is factor · plan duration + extra; ik_iters: IK steps per period;
    ik_damping: the damped least-squares factor of those steps [m] (near an aligned-axes
    posture of the arm — joints 1/3 and 5/7 — a small one lets an error the arm cannot remove
    drive the joints along the singular direction by tens of degrees in a fraction of a second);
    feedforward_filter_s: low-pass time constant of the servos' velocity feed-forward [s] (the
    simulated servo's, handed to MujocoRobot by the trial);
    arrive_settle_s: the base settles this long after the approach before the hand works [s];
    grasp_settle_s [s], grasp_settle_m [m]: before closing, wait up to this long for the hand to
    come within this distance of its target; grasp_depth_m: the hand closes this much deeper than
    the plan's grasp along its approach axis (the fingers reach past the TCP only 15 mm) [m];
    knob_grasp_depth_m: the same for a knob [m] (its pinch closes on the knob's ball at the plan's
    depth; 12 mm deeper took the gripper's body into the latch jamb on push doors, where the
    plan had checked it 12–14 mm clear at its own depth);
    let_go_at_aim: on a plan whose swing runs past its aim (a push door's margin), let go and
    retreat once the leaf is within let_go_before_aim_rad [rad] of the aim (the aim keeps 5 cm
    each side of the base, the success angle 2 cm: some 5° more);
    swing_probe: after the handle is turned (a bar pressed) and before the leaf is opened, find
    the swing by touch (pipeline.execution.phases.probe): a guarded push into the leaf along its
    closed normal, then, if the leaf did not give, a guarded pull; a swing found other than the
    plan's stops the plan with "swing: found pull by touch, the map says push" (or the other way
    round), and the trial replans with the swing flipped (pipeline.execution.swing_replan);
    probe_distance_m [m]: how far the hand reference goes each way; probe_speed_m_s [m/s]: its
    pace (not slowed under load); probe_force_n [N]: the probe's hand force cap, on the wrist
    force's component against the probed direction beyond the hand's load when the probe
    began (a lever held turned onto its stop loads the hand 20-40 N across it, a pressed push
    bar 15-25 N along it): above it the direction ends at once (below the force at which the wheeled base starts to creep under a
    steady push, some 20-25 N in the world's base; far below hand_force_limit_n, so a push on a
    pull door, the leaf on its stop, stays far from the limit); probe_gives_m [m]: the hand moved
    this far along the probed direction before the cap is the leaf giving that way (on the stop
    the arm, the pinch and the base's creep give 2-5 mm); probe_total_force_n [N]: a total hand
    force above it ends a direction as well; probe_reseat_rad [rad]: before the
    second direction a lever is turned this much further (it slides back in the pinch while the
    first presses the leaf, and its bolt would drop back into the strike); probe_settle_s [s]: the hand held still before the probe, so the handle's load
    it subtracts is read settled;
    swing_follows_filter: during the swing the frozen belief drifts slowly towards the particle
    filter's (Localiser.follow_filter_slowly; False: odometry alone until the release);
    turn_hold_torque_nm [N·m]: in the unlatch the hand holds a lever or knob turned stiffly about
    its spindle while the wrist's torque about it stays below this, and yields above it (a lever
    return spring is 1-3 N·m; the couple measured on free levers stays under 1.6 N·m, a lever
    locked against the turn puts 4-9 N·m on the pads);
    pull_pass_yield_m [m], pull_pass_closer_force_n [N]: before a pull door's pass, which leaves
    the leaf standing open (pipeline.planning.pull_pass), the hand holding it yields this far
    towards closed and a leaf pulling it that way harder than this would close: the robot lets go,
    retreats and stops instead (phases.swing.closing_pull_n; the weakest EN 1154 closer's 3 N·m at
    90° pulls 3.5 N at a handle 0.85 m from the hinge, less the hinges' friction);
    compliance_config, door_model: their settings."""

    control_rate_hz: float = 100.0
    telemetry_every: int = 2
    compliance: bool = True
    online_door_model: bool = True
    hand_force_limit_n: float = 80.0
    force_limit_hold_s: float = 0.05
    slow_force_n: float = 30.0
    pause_force_n: float = 55.0
    grip_force_n: float = 30.0
    grip_close_s: float = 0.8
    grip_open_s: float = 0.3
    min_grip_fraction: float = 0.6
    overturn_rad: float = float(np.deg2rad(10.0))
    knob_overturn_rad: float = 0.0
    overdepress_m: float = 0.004
    retry_overturn_rad: float = float(np.deg2rad(10.0))
    retry_overdepress_m: float = 0.004
    unlatch_open_rad: float = float(np.deg2rad(1.0))
    latched_force_n: float = 45.0
    latched_hold_s: float = 0.3
    latched_check_until_rad: float = float(np.deg2rad(10.0))
    latched_cap_force_n: float = 62.0
    locked_leaf_rad: float = float(np.deg2rad(10.0))
    stall_s: float = 2.0
    lag_limit_rad: float = float(np.deg2rad(15.0))
    pass_blocked_m: float = 0.15
    push_blocked_m: float = 0.08
    push_pace_m: float = 0.02
    torque_saturation_s: float = 0.2
    blend_s: float = 1.0
    backoff_m: float = 0.08
    retries: int = 1
    swing_follows_filter: bool = True
    swing_probe: bool = False
    probe_distance_m: float = 0.025
    probe_speed_m_s: float = 0.02
    probe_force_n: float = 25.0
    probe_gives_m: float = 0.012
    probe_total_force_n: float = 60.0
    probe_reseat_rad: float = float(np.deg2rad(10.0))
    probe_settle_s: float = 0.3
    let_go_at_aim: bool = True
    let_go_before_aim_rad: float = float(np.deg2rad(2.0))
    time_limit_factor: float = 1.6
    time_limit_extra_s: float = 15.0
    ik_iters: int = 1
    ik_damping: float = 0.05
    feedforward_filter_s: float = 0.03
    arrive_settle_s: float = 0.6
    grasp_settle_s: float = 0.6
    grasp_settle_m: float = 0.002
    grasp_depth_m: float = 0.012
    knob_grasp_depth_m: float = 0.0
    turn_hold_torque_nm: float = 2.0
    pull_pass_yield_m: float = 0.015
    pull_pass_closer_force_n: float = 1.0
    compliance_config: ComplianceConfig = field(default_factory=ComplianceConfig)
    door_model: DoorModelConfig = field(default_factory=DoorModelConfig)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz


@dataclass(frozen=True)
class ExecutionOutcome:
    """ok: the plan ran to its end without a stop; cause: why it stopped ("" when ok);
    stopped_phase: where; retries: [(phase, why)]; peak_force_n: the largest filtered hand force
    [N], peak_force_phase: in which phase; phase_peaks_n: the largest per phase [N];
    wall_contact, leaf_contact: parts that touched; replans: how many plans were executed after the
    first; sim_time_s: simulated time [s]; planned_duration_s: what the executed plans planned,
    each up to where it was replaced [s]; plan: the last plan executed; swing_found: what the
    swing probe read, "push", "pull" or "neither" ("" where it did not run); probe_peak_force_n:
    the largest filtered hand force in the probe [N]; probe_readings: its readings
    (:class:`pipeline.execution.phases.probe.ProbeReading`, one per direction probed)."""

    ok: bool
    cause: str
    stopped_phase: str
    retries: tuple[tuple[str, str], ...]
    peak_force_n: float
    peak_force_phase: str
    phase_peaks_n: dict
    wall_contact: tuple[str, ...]
    leaf_contact: tuple[str, ...]
    replans: int
    sim_time_s: float
    planned_duration_s: float
    plan: PlanResult
    swing_found: str = ""
    probe_peak_force_n: float = 0.0
    probe_readings: tuple = ()
