# What the planner needs to know about a URDF, beyond the URDF itself. Any other robot works the
# same way: write its URDF and a file like this beside it (names must exist in the URDF).
urdf: xarm7_mecanum.urdf
base_frame: base_footprint        # M: on the floor, +x forward; the loader adds a planar joint
arm_joints: [joint1, joint2, joint3, joint4, joint5, joint6, joint7]
arm_base_frame: link_base
flange_frame: link7
ee_frame: tcp                     # E
camera_frame: camera_color_optical_frame   # C (D435i colour optical frame)
camera_mount: link7               # the camera rides on the arm's last link (eye-in-hand)

base:
  footprint_m: [0.60, 0.50]       # length (x), width (y), centred on M
  wheel_radius_m: 0.076
  lx_m: 0.20                      # half wheelbase (x)
  ly_m: 0.20                      # half track (y)
  max_linear_speed_mps: 0.5
  max_angular_speed_radps: 1.0
  max_linear_accel_mps2: 0.5      # of the planar speed; gentle for a mecanum base carrying an arm
  max_angular_accel_radps2: 1.0

arm:
  # joint speed limits come from the URDF <limit velocity>; this caps them (rad/s)
  max_joint_speed_radps: 3.14
  # joint acceleration cap (rad/s^2) the time parametrisation keeps to; conservative, set on
  # purpose well below what the controller accepts, since the hand may be holding a door
  max_joint_accel_radps2: 6.0
  # ready posture [rad]: the null-space target, and where the hand sits in M when the planner
  # places the base in front of a handle (E at (0.70, 0, 1.0) m in M, approach along +x_M,
  # wrist bent ~36 deg away from its singularity)
  posture_q: [0.0, -0.2586, 0.0, 0.6805, 0.0, -0.6316, 0.0]
  # driving posture [rad]: hand forward at (0.40, 0, 1.20) m, camera looking ahead
  tuck_q: [0.0, -1.3021, 0.0, 0.7551, 0.0, 0.4864, 0.0]
  # posture [rad] while the base pushes a leaf (a pass): every link behind the base's front edge
  # (hand at (-0.11, 0, 1.04) m), so the leaf resting on the base's front touches the base only
  pass_tuck_q: [0.0, -1.6, 0.0, 2.0, 0.0, 2.5, 0.0]

gripper:
  max_opening_m: 0.085
  # E in H at the grasp: E's x along the grip axis, E's z into the face (-z_H); the planner
  # also tries this rotated by pi about E's z (the gripper is symmetric)
  X_HE_rpy: [3.141592653589793, 0.0, 0.0]
  X_HE_xyz: [0.0, 0.0, 0.0]
  pre_grasp_distance_m: 0.10

collision:
  # link pairs never checked against each other (besides parent/child neighbours, skipped always)
  ignore_pairs:
    - [link5, link7]
    - [link5, gripper_base]
    - [link6, gripper_base]
    - [link6, camera_link]
    - [link7, camera_link]
    - [gripper_base, camera_link]
    - [gripper_base, finger_left]
    - [gripper_base, finger_right]
    - [link_base, link2]
    - [base_link, link1]
