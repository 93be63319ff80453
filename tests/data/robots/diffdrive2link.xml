<mujoco model="diffdrive2link">
  <!-- The built-in diffdrive2link (mmjax.core.models.diffdrive2link) as an MJCF: the base's mass m0 and yaw
       inertia I0 (about the axle midpoint) are split between the chassis and two wheels of mass 0.5 kg
       (spin inertia Iw, Iw/2 about the other axes) on the axle at +-b; the arm's rods have 1e-12 kg m2
       about their own axis (the model has none; MuJoCo needs some). Use with base = "diffdrive", wheels = ["wheel_r", "wheel_l"], wheel_radius = r. -->
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="chassis">
      <inertial pos="0 0 0" mass="9.0" diaginertia="0.4325 0.4325 0.4325"/>
      <body name="wheel_r_link" pos="0 -0.25 0">
        <joint name="wheel_r" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="0.5" diaginertia="0.0025 0.005 0.0025"/>
      </body>
      <body name="wheel_l_link" pos="0 0.25 0">
        <joint name="wheel_l" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="0.5" diaginertia="0.0025 0.005 0.0025"/>
      </body>
      <body name="link1" pos="0 0 0.2">
        <joint name="theta1" type="hinge" axis="0 -1 0"/>
        <inertial pos="0.25 0 0" mass="2.0" diaginertia="1e-12 0.041666666666666664 0.041666666666666664"/>
        <body name="link2" pos="0.5 0 0">
          <joint name="theta2" type="hinge" axis="0 -1 0"/>
          <inertial pos="0.2 0 0" mass="1.5" diaginertia="1e-12 0.020000000000000004 0.020000000000000004"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
