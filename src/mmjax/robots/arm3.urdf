<?xml version="1.0"?>
<!-- mmjax's own test robot: a wheeled base (two drive wheels) carrying a 3-joint arm (shoulder yaw,
     shoulder pitch, elbow) and a hand. Inertias are those of boxes, cylinders and rods of the stated
     sizes (SI). The upper arm's inertial frame is rotated (rpy != 0) on purpose. The meshes named
     below are not shipped: the dynamics need none, and mmjax loads the file without them. -->
<robot name="arm3">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="25.0"/>
      <inertia ixx="0.708333" iyy="0.9375" izz="1.270833" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual><geometry><mesh filename="package://mmjax_robots/meshes/base.stl"/></geometry></visual>
    <collision><origin xyz="0 0 0.15"/><geometry><box size="0.6 0.5 0.3"/></geometry></collision>
  </link>
  <link name="wheel_right_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.00395" iyy="0.0075" izz="0.00395" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.1" length="0.04"/></geometry></collision>
  </link>
  <link name="wheel_left_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.00395" iyy="0.0075" izz="0.00395" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.1" length="0.04"/></geometry></collision>
  </link>
  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_right_link"/>
    <origin xyz="0 -0.25 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="20" velocity="20"/>
  </joint>
  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_left_link"/>
    <origin xyz="0 0.25 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="20" velocity="20"/>
  </joint>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="3.0"/>
      <inertia ixx="0.0100" iyy="0.0100" izz="0.0060" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual><geometry><mesh filename="package://mmjax_robots/meshes/shoulder.dae"/></geometry></visual>
  </link>
  <joint name="shoulder_yaw" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0.1 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="60" velocity="2"/>
  </joint>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0.2 0.005 -0.003" rpy="0.1 0.2 0.3"/>
      <mass value="2.5"/>
      <inertia ixx="0.0040" iyy="0.0352" izz="0.0341" ixy="0.0002" ixz="-0.0003" iyz="0.0001"/>
    </inertial>
    <visual><geometry><mesh filename="package://mmjax_robots/meshes/upper_arm.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://mmjax_robots/meshes/upper_arm_collision.stl"/></geometry></collision>
  </link>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1.8" upper="1.8" effort="80" velocity="2"/>
  </joint>
  <link name="forearm_link">
    <inertial>
      <origin xyz="0.175 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0020" iyy="0.0163" izz="0.0163" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2.5" upper="2.5" effort="40" velocity="3"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>
  <link name="hand">
    <inertial>
      <origin xyz="0.04 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0004" iyy="0.0004" izz="0.0004" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <joint name="wrist_fixed" type="fixed">
    <parent link="forearm_link"/><child link="hand"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>
</robot>
