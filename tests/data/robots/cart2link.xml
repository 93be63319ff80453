<mujoco model="cart2link">
  <!-- The paper's cart2link (mmjax.core.models.cart2link) as an MJCF: a cart on a slide along x carrying a
       2-link arm in the x-z plane; theta1 from the horizontal, theta2 relative to link 1 (both about -y, so
       positive angles raise the arm). Values at full precision (repr of the built-in parameters). -->
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="cart">
      <joint name="x" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="10.0" diaginertia="1 1 1"/>
      <body name="link1">
        <joint name="theta1" type="hinge" axis="0 -1 0"/>
        <inertial pos="0.25 0 0" mass="2.0" diaginertia="0.001 0.041666666666666664 0.041666666666666664"/>
        <body name="link2" pos="0.5 0 0">
          <joint name="theta2" type="hinge" axis="0 -1 0"/>
          <inertial pos="0.2 0 0" mass="1.5" diaginertia="0.001 0.020000000000000004 0.020000000000000004"/>
          <body name="tip" pos="0.4 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
