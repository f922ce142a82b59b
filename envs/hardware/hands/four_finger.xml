<!-- A 4-finger x 4-DoF fingertip-sensing hand (an Allegro-like layout) written for
     torchrl-energy: kinematics only (no actuators), the description a hardware driver
     of such a hand pairs with (recipes/env/hardware.yaml, hand: four_finger).
     Palm frame ("palm"): x out of the palm, y across the fingers, z along them. -->
<mujoco model="four_finger_hand">
  <compiler angle="radian"/>
  <worldbody>
    <body name="palm" pos="0 0 0">
      <geom type="box" size="0.01 0.065 0.05" pos="0 0 0.045" rgba="0.2 0.2 0.2 1"/>
      <body name="index_base" pos="0.0 0.045 0.095" quat="1 0 0 0">
        <joint name="index_j0" type="hinge" axis="1 0 0" range="-0.47 0.47"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.016" size="0.012"/>
        <body name="index_proximal" pos="0 0 0.016">
          <joint name="index_j1" type="hinge" axis="0 1 0" range="-0.2 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.011"/>
          <body name="index_medial" pos="0 0 0.054">
            <joint name="index_j2" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.038" size="0.011"/>
            <body name="index_distal" pos="0 0 0.038">
              <joint name="index_j3" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.027" size="0.011"/>
              <site name="index_pad" pos="0.011 0 0.02" size="0.003"/>
            </body>
          </body>
        </body>
      </body>
      <body name="middle_base" pos="0.0 0.0 0.1" quat="1 0 0 0">
        <joint name="middle_j0" type="hinge" axis="1 0 0" range="-0.47 0.47"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.016" size="0.012"/>
        <body name="middle_proximal" pos="0 0 0.016">
          <joint name="middle_j1" type="hinge" axis="0 1 0" range="-0.2 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.011"/>
          <body name="middle_medial" pos="0 0 0.054">
            <joint name="middle_j2" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.038" size="0.011"/>
            <body name="middle_distal" pos="0 0 0.038">
              <joint name="middle_j3" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.027" size="0.011"/>
              <site name="middle_pad" pos="0.011 0 0.02" size="0.003"/>
            </body>
          </body>
        </body>
      </body>
      <body name="ring_base" pos="0.0 -0.045 0.095" quat="1 0 0 0">
        <joint name="ring_j0" type="hinge" axis="1 0 0" range="-0.47 0.47"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.016" size="0.012"/>
        <body name="ring_proximal" pos="0 0 0.016">
          <joint name="ring_j1" type="hinge" axis="0 1 0" range="-0.2 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.011"/>
          <body name="ring_medial" pos="0 0 0.054">
            <joint name="ring_j2" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.038" size="0.011"/>
            <body name="ring_distal" pos="0 0 0.038">
              <joint name="ring_j3" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.027" size="0.011"/>
              <site name="ring_pad" pos="0.011 0 0.02" size="0.003"/>
            </body>
          </body>
        </body>
      </body>
      <body name="thumb_base" pos="-0.02 0.05 0.015" quat="0.7071068 0 0.7071068 0">
        <joint name="thumb_j0" type="hinge" axis="1 0 0" range="-0.47 0.47"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.016" size="0.012"/>
        <body name="thumb_proximal" pos="0 0 0.016">
          <joint name="thumb_j1" type="hinge" axis="0 1 0" range="-0.2 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.011"/>
          <body name="thumb_medial" pos="0 0 0.054">
            <joint name="thumb_j2" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.038" size="0.011"/>
            <body name="thumb_distal" pos="0 0 0.038">
              <joint name="thumb_j3" type="hinge" axis="0 1 0" range="-0.2 1.7"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.027" size="0.011"/>
              <site name="thumb_pad" pos="0.011 0 0.02" size="0.003"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
