<!-- A planar arm: shoulder, elbow and wrist hinges about y move the hand in the
     x-z plane; a two-finger parallel gripper closes along y. Links are visual
     only (they never collide); the palm and finger pads carry the collision
     geometry that grasps the peg. Loadable on its own or included by scene.xml. -->
<mujoco model="planar_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10">
    <flag warmstart="disable"/>
  </option>

  <default>
    <default class="arm">
      <joint type="hinge" axis="0 1 0" armature="0.02" damping="0.5"/>
      <position dampratio="1" kp="1500" forcerange="-60 60"/>
      <default class="arm_visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0" material="arm_link"/>
      </default>
      <default class="arm_collision">
        <geom type="box" group="3" density="0" friction="1.5 0.02 0.0001" condim="4"
              solref="0.004 1" solimp="0.95 0.99 0.001"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.022" armature="0.01" damping="2"/>
        <position kp="500" dampratio="1" ctrlrange="0 0.022" forcerange="-5 5"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="arm_link" rgba="0.85 0.55 0.15 1"/>
    <material name="arm_joint" rgba="0.2 0.2 0.22 1"/>
    <material name="arm_pad" rgba="0.15 0.15 0.15 1"/>
  </asset>

  <worldbody>
    <body name="base">
      <geom name="pedestal" class="arm_visual" type="cylinder" size="0.05 0.21" pos="0 0 0.21" material="arm_joint"/>
      <body name="upper_arm" pos="0 0 0.45" gravcomp="1">
        <joint name="shoulder" class="arm" range="-2.6 0.5"/>
        <inertial pos="0.175 0 0" mass="1.0" diaginertia="0.0005 0.011 0.011"/>
        <geom name="shoulder_cap" class="arm_visual" type="cylinder" size="0.035 0.03" zaxis="0 1 0" material="arm_joint"/>
        <geom name="upper_arm" class="arm_visual" fromto="0 0 0 0.35 0 0" size="0.025"/>
        <body name="forearm" pos="0.35 0 0" gravcomp="1">
          <joint name="elbow" class="arm" range="0.2 2.9"/>
          <inertial pos="0.175 0 0" mass="0.6" diaginertia="0.0003 0.0065 0.0065"/>
          <geom name="elbow_cap" class="arm_visual" type="cylinder" size="0.03 0.028" zaxis="0 1 0" material="arm_joint"/>
          <geom name="forearm" class="arm_visual" fromto="0 0 0 0.35 0 0" size="0.02"/>
          <body name="wrist" pos="0.35 0 0" gravcomp="1">
            <joint name="wrist" class="arm" range="-2.6 0.8"/>
            <inertial pos="0 0 -0.06" mass="0.3" diaginertia="0.0004 0.0004 0.0001"/>
            <geom name="wrist_cap" class="arm_visual" type="cylinder" size="0.025 0.025" zaxis="0 1 0" material="arm_joint"/>
            <geom name="wrist_link" class="arm_visual" fromto="0 0 0 0 0 -0.08" size="0.015"/>
            <body name="hand" pos="0 0 -0.12" gravcomp="1">
              <inertial pos="0 0 0.03" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
              <!-- The gripper site is the centre between the finger pads. -->
              <site name="gripper" size="0.004" rgba="1 0 0 1"/>
              <geom name="palm" class="arm_collision" size="0.015 0.04 0.01" pos="0 0 0.03"/>
              <geom name="palm_visual" class="arm_visual" type="box" size="0.015 0.04 0.01" pos="0 0 0.03" material="arm_joint"/>
              <body name="left_finger" pos="0 0.03 0" gravcomp="1">
                <joint name="left_finger" class="finger" axis="0 -1 0"/>
                <inertial pos="0 0 0" mass="0.03" diaginertia="0.00001 0.00001 0.00001"/>
                <geom name="left_pad" class="arm_collision" size="0.012 0.005 0.02"/>
                <geom name="left_pad_visual" class="arm_visual" type="box" size="0.012 0.005 0.02" material="arm_pad"/>
              </body>
              <body name="right_finger" pos="0 -0.03 0" gravcomp="1">
                <joint name="right_finger" class="finger" axis="0 1 0"/>
                <inertial pos="0 0 0" mass="0.03" diaginertia="0.00001 0.00001 0.00001"/>
                <geom name="right_pad" class="arm_collision" size="0.012 0.005 0.02"/>
                <geom name="right_pad_visual" class="arm_visual" type="box" size="0.012 0.005 0.02" material="arm_pad"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder" class="arm" joint="shoulder" ctrlrange="-2.6 0.5"/>
    <position name="elbow" class="arm" joint="elbow" ctrlrange="0.2 2.9"/>
    <position name="wrist" class="arm" joint="wrist" ctrlrange="-2.6 0.8" kp="600" forcerange="-20 20"/>
    <position name="left_finger" class="finger" joint="left_finger"/>
    <position name="right_finger" class="finger" joint="right_finger"/>
  </actuator>
</mujoco>
