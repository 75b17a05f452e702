<?xml version="1.0"?>
<!--
  doorkit reference robot: UFactory xArm 7 on an omnidirectional mecanum base, with a RealSense
  D435i on the arm's last link (eye-in-hand, as in the paper) and a parallel gripper whose tool
  centre point is the frame "tcp" (E).

  Sources (public specifications, written by hand, no vendor meshes):
  - xArm 7 joints from UFactory's modified D-H table (docs.ufactory.cc, "Kinematic and Dynamic
    Parameters of xArm 7"): d1 267, d3 293, a4 52.5, d5 342.5, a5 77.5, d7 97, a7 76 mm;
    alpha(i-1) = 0, -pi/2, pi/2, pi/2, pi/2, pi/2, -pi/2; offsets 0. A modified-DH row
    Rx(alpha) Tx(a) Rz(theta) Tz(d) becomes a URDF joint with xyz = (a, -sin(alpha) d, cos(alpha) d),
    rpy = (alpha, 0, 0), axis z. At q = 0 the flange (link7) sits at (0.206, 0, 0.1205) m in link_base.
  - Joint ranges as published for the xArm 7 (J2 -118..120 deg, J4 -11..225 deg, J6 -97..180 deg,
    J1/J3/J5/J7 +-360 deg) and the maximum joint speed 180 deg/s = 3.14 rad/s.
  - Link masses: UFactory's "xArm 7 - Model 1" table (centres of mass in mm in the DH link frames).
  - D435i: 90 x 25 x 25 mm body; the colour optical frame follows the camera optical convention
    (+z forward, +x right, +y down).
  Collision geometry: primitives (boxes, cylinders, spheres) that enclose each link.
  The base's planar joint (x, y, theta) is added by the loader; base_footprint is the M frame.
-->
<robot name="doorkit_xarm7_mecanum">

  <!-- ===================== mecanum base ===================== -->
  <link name="base_footprint"/>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.2" rpy="0 0 0"/>
      <mass value="40.0"/>
      <inertia ixx="1.2" ixy="0" ixz="0" iyy="1.6" iyz="0" izz="2.0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.23" rpy="0 0 0"/>
      <geometry><box size="0.60 0.50 0.34"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.23" rpy="0 0 0"/>
      <geometry><box size="0.60 0.50 0.34"/></geometry>
    </collision>
    <!-- pedestal under the arm: lifts the shoulder so the wrist stays bent at handle height -->
    <visual>
      <origin xyz="0.15 0 0.45" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.10"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0.45" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.10"/></geometry>
    </collision>
  </link>
  <joint name="base_link_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- wheels: 152 mm mecanum wheels, centres at (+-lx, +-ly) = (+-0.20, +-0.20) m -->
  <link name="wheel_front_left">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.076" length="0.05"/></geometry></visual>
  </link>
  <joint name="wheel_front_left_joint" type="fixed">
    <parent link="base_link"/><child link="wheel_front_left"/><origin xyz="0.20 0.20 0.076" rpy="0 0 0"/>
  </joint>
  <link name="wheel_front_right">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.076" length="0.05"/></geometry></visual>
  </link>
  <joint name="wheel_front_right_joint" type="fixed">
    <parent link="base_link"/><child link="wheel_front_right"/><origin xyz="0.20 -0.20 0.076" rpy="0 0 0"/>
  </joint>
  <link name="wheel_rear_left">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.076" length="0.05"/></geometry></visual>
  </link>
  <joint name="wheel_rear_left_joint" type="fixed">
    <parent link="base_link"/><child link="wheel_rear_left"/><origin xyz="-0.20 0.20 0.076" rpy="0 0 0"/>
  </joint>
  <link name="wheel_rear_right">
    <visual><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.076" length="0.05"/></geometry></visual>
  </link>
  <joint name="wheel_rear_right_joint" type="fixed">
    <parent link="base_link"/><child link="wheel_rear_right"/><origin xyz="-0.20 -0.20 0.076" rpy="0 0 0"/>
  </joint>

  <!-- four 2D LiDARs 0.20 m above the floor at the corners, looking outward -->
  <link name="lidar_front_left"/>
  <joint name="lidar_front_left_joint" type="fixed">
    <parent link="base_link"/><child link="lidar_front_left"/><origin xyz="0.30 0.25 0.20" rpy="0 0 0.7853982"/>
  </joint>
  <link name="lidar_front_right"/>
  <joint name="lidar_front_right_joint" type="fixed">
    <parent link="base_link"/><child link="lidar_front_right"/><origin xyz="0.30 -0.25 0.20" rpy="0 0 -0.7853982"/>
  </joint>
  <link name="lidar_rear_left"/>
  <joint name="lidar_rear_left_joint" type="fixed">
    <parent link="base_link"/><child link="lidar_rear_left"/><origin xyz="-0.30 0.25 0.20" rpy="0 0 2.3561945"/>
  </joint>
  <link name="lidar_rear_right"/>
  <joint name="lidar_rear_right_joint" type="fixed">
    <parent link="base_link"/><child link="lidar_rear_right"/><origin xyz="-0.30 -0.25 0.20" rpy="0 0 -2.3561945"/>
  </joint>

  <!-- ===================== xArm 7 ===================== -->
  <!-- arm mount: on a 0.10 m pedestal on the base's top plate (z 0.40 m), 0.15 m ahead of the centre -->
  <link name="link_base">
    <inertial>
      <origin xyz="-0.021131 -0.0016302 0.056488" rpy="0 0 0"/>
      <mass value="0.88556"/>
      <inertia ixx="0.0030595" ixy="0" ixz="0" iyy="0.0037783" iyz="0" izz="0.0020125"/>
    </inertial>
    <visual><origin xyz="0 0 0.08" rpy="0 0 0"/><geometry><cylinder radius="0.065" length="0.16"/></geometry></visual>
    <collision><origin xyz="0 0 0.08" rpy="0 0 0"/><geometry><cylinder radius="0.065" length="0.16"/></geometry></collision>
  </link>
  <joint name="arm_mount_joint" type="fixed">
    <parent link="base_link"/><child link="link_base"/><origin xyz="0.15 0 0.50" rpy="0 0 0"/>
  </joint>

  <link name="link1">
    <inertial><origin xyz="0.00015 0.02724 -0.01375" rpy="0 0 0"/><mass value="2.177"/>
      <inertia ixx="0.0057" ixy="0" ixz="0" iyy="0.0053" iyz="0" izz="0.0029"/></inertial>
    <visual><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.15"/></geometry></visual>
    <collision><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.15"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="link_base"/><child link="link1"/>
    <origin xyz="0 0 0.267" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="50" velocity="3.14"/>
  </joint>

  <link name="link2">
    <inertial><origin xyz="0.00022 -0.1247 0.0189" rpy="0 0 0"/><mass value="1.716"/>
      <inertia ixx="0.0096" ixy="0" ixz="0" iyy="0.0094" iyz="0" izz="0.0020"/></inertial>
    <visual><origin xyz="0 -0.15 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.055" length="0.22"/></geometry></visual>
    <collision><origin xyz="0 -0.15 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.055" length="0.22"/></geometry></collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.059" upper="2.0944" effort="50" velocity="3.14"/>
  </joint>

  <link name="link3">
    <inertial><origin xyz="0.046 -0.0223 -0.00847" rpy="0 0 0"/><mass value="1.485"/>
      <inertia ixx="0.0035" ixy="0" ixz="0" iyy="0.0029" iyz="0" izz="0.0020"/></inertial>
    <visual><origin xyz="0.03 0 0" rpy="0 0 0"/><geometry><sphere radius="0.065"/></geometry></visual>
    <collision><origin xyz="0.03 0 0" rpy="0 0 0"/><geometry><sphere radius="0.065"/></geometry></collision>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 -0.293 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="30" velocity="3.14"/>
  </joint>

  <link name="link4">
    <inertial><origin xyz="-0.06975 -0.1125 0.0132" rpy="0 0 0"/><mass value="1.574"/>
      <inertia ixx="0.0066" ixy="0" ixz="0" iyy="0.0065" iyz="0" izz="0.0019"/></inertial>
    <visual><origin xyz="0.0775 -0.155 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.19"/></geometry></visual>
    <collision><origin xyz="0.0775 -0.155 0" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.19"/></geometry></collision>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.0525 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.19198" upper="3.927" effort="30" velocity="3.14"/>
  </joint>

  <link name="link5">
    <inertial><origin xyz="-0.00035 0.0176 -0.0284" rpy="0 0 0"/><mass value="1.209"/>
      <inertia ixx="0.0053" ixy="0" ixz="0" iyy="0.0050" iyz="0" izz="0.0013"/></inertial>
    <visual><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.10"/></geometry></visual>
    <collision><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.10"/></geometry></collision>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.0775 -0.3425 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="30" velocity="3.14"/>
  </joint>

  <link name="link6">
    <inertial><origin xyz="0.06365 0.03084 0.0217" rpy="0 0 0"/><mass value="1.214"/>
      <inertia ixx="0.0025" ixy="0" ixz="0" iyy="0.0022" iyz="0" izz="0.0011"/></inertial>
    <visual><origin xyz="0.05 0.03 0" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></visual>
    <collision><origin xyz="0.05 0.03 0" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.69297" upper="3.14159" effort="20" velocity="3.14"/>
  </joint>

  <link name="link7">
    <inertial><origin xyz="0 -0.00677 -0.01098" rpy="0 0 0"/><mass value="0.17"/>
      <inertia ixx="0.00013" ixy="0" ixz="0" iyy="0.000093" iyz="0" izz="0.000059"/></inertial>
    <visual><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.04"/></geometry></visual>
    <collision><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.04"/></geometry></collision>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0.076 0.097 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="20" velocity="3.14"/>
  </joint>

  <!-- ===================== parallel gripper on the flange ===================== -->
  <!-- fingers close along the flange's +-y; a handle's grip axis lies along E's x -->
  <link name="gripper_base">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="0.8"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0003"/></inertial>
    <visual><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><box size="0.06 0.13 0.10"/></geometry></visual>
    <collision><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><box size="0.06 0.13 0.10"/></geometry></collision>
  </link>
  <joint name="gripper_mount_joint" type="fixed">
    <parent link="link7"/><child link="gripper_base"/><origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="finger_left">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.07"/></geometry></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.07"/></geometry></collision>
  </link>
  <joint name="finger_left_joint" type="fixed">
    <parent link="gripper_base"/><child link="finger_left"/><origin xyz="0 0.045 0.135" rpy="0 0 0"/>
  </joint>
  <link name="finger_right">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.07"/></geometry></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.07"/></geometry></collision>
  </link>
  <joint name="finger_right_joint" type="fixed">
    <parent link="gripper_base"/><child link="finger_right"/><origin xyz="0 -0.045 0.135" rpy="0 0 0"/>
  </joint>
  <!-- E: between the finger pads, 0.015 m short of the finger tips (which end at z 0.17) -->
  <link name="tcp"/>
  <joint name="tcp_joint" type="fixed">
    <parent link="gripper_base"/><child link="tcp"/><origin xyz="0 0 0.155" rpy="0 0 0"/>
  </joint>

  <!-- ===================== RealSense D435i on the flange, beside the gripper ===================== -->
  <link name="camera_link">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.025 0.09 0.025"/></geometry></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.025 0.09 0.025"/></geometry></collision>
  </link>
  <joint name="camera_mount_joint" type="fixed">
    <parent link="link7"/><child link="camera_link"/><origin xyz="0.075 0 0.03" rpy="0 0 0"/>
  </joint>
  <!-- optical frame: +z along the tool axis, +x along the flange's +y, +y (image down) toward the tool axis -->
  <link name="camera_color_optical_frame"/>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/><child link="camera_color_optical_frame"/>
    <origin xyz="0 0 0.0125" rpy="0 0 1.5707963267948966"/>
  </joint>
</robot>
