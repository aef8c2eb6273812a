<!-- The peg-insertion world: the planar arm (arm.xml) and the board, stand and
     peg (board.xml) on a floor. The arm's base is at the origin; its shoulder
     is 0.45 m up. Keyframe "home": gripper level at (x, z) = (0.20, 0.42) m,
     fingers open, peg resting on its stand at (0.30, 0, 0.20) m. -->
<mujoco model="peg_insertion_scene">
  <include file="arm.xml"/>
  <include file="board.xml"/>

  <statistic center="0.3 0 0.3" extent="0.6"/>
  <!-- Warm-starting the solver from the last step's accelerations costs more
       than it saves here: with it the Newton line search needs 8.9 cost
       evaluations per step, without it 5.7 (the same 1.35 iterations), and
       mj_step is ~8 % faster. Every peg figure in the README was re-measured. -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10">
    <flag warmstart="disable"/>
  </option>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="90" elevation="-15" offwidth="1280" offheight="960"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="0.3 -1 1.5" dir="0 0.6 -0.8" directional="true"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>
    <!-- Looks along +y at the arm's plane of motion. -->
    <camera name="side" pos="0.32 -1.4 0.35" xyaxes="1 0 0 0 0 1" fovy="40"/>
  </worldbody>

  <keyframe>
    <key name="home"
         qpos="-1.675 2.5042 -0.8292 0 0  0.3 0 0.2 1 0 0 0"
         ctrl="-1.675 2.5042 -0.8292 0 0"/>
  </keyframe>
</mujoco>
