<!-- The task props: a vertical board with three horizontal slots (lower,
     middle, upper), a stand holding the peg, and the free peg itself.

     Board: a 4 cm thick wall, front face at x = 0.60 m. Each slot is a
     rectangular hole through it, 2.6 cm high and 2.6 cm wide (3 mm clearance
     around the 2 cm square peg), centred at z = 0.18 / 0.30 / 0.42 m, with a
     5 mm 45-degree lead-in chamfer above and below each opening.
     Slot sites mark the centre of each opening on the front face.
     Stand: two posts under the peg's ends leave a gap in the middle for the
     fingers. Peg: 12 cm long along x, 2 cm square, 50 g, at rest its centre
     is at (0.30, 0, 0.20) m (site "peg_rest").

     Friction combines by maximum, so the peg and the board are slippery
     (0.3) and the finger pads grip (1.5). -->
<mujoco model="peg_board">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10">
    <flag warmstart="disable"/>
  </option>

  <default>
    <default class="board">
      <geom type="box" friction="0.3 0.005 0.0001" solref="0.004 1"/>
      <default class="board_visual">
        <geom contype="0" conaffinity="0" group="2" density="0" material="board"/>
      </default>
      <default class="board_collision">
        <geom group="3"/>
      </default>
      <default class="stand_visual">
        <geom contype="0" conaffinity="0" group="2" density="0" material="stand"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="board" rgba="0.55 0.6 0.7 1"/>
    <material name="stand" rgba="0.35 0.35 0.4 1"/>
    <material name="peg" rgba="0.1 0.45 0.85 1"/>
  </asset>

  <worldbody>
    <body name="board" pos="0.62 0 0">
      <geom name="wall_left" class="board_collision" pos="0 0.0815 0.275" size="0.02 0.0685 0.275"/>
      <geom name="wall_left_visual" class="board_visual" pos="0 0.0815 0.275" size="0.02 0.0685 0.275"/>
      <geom name="wall_right" class="board_collision" pos="0 -0.0815 0.275" size="0.02 0.0685 0.275"/>
      <geom name="wall_right_visual" class="board_visual" pos="0 -0.0815 0.275" size="0.02 0.0685 0.275"/>
      <geom name="bar_below_lower" class="board_collision" pos="0 0 0.0835" size="0.02 0.013 0.0835"/>
      <geom name="bar_below_lower_visual" class="board_visual" pos="0 0 0.0835" size="0.02 0.013 0.0835"/>
      <geom name="bar_lower_middle" class="board_collision" pos="0 0 0.24" size="0.02 0.013 0.047"/>
      <geom name="bar_lower_middle_visual" class="board_visual" pos="0 0 0.24" size="0.02 0.013 0.047"/>
      <geom name="bar_middle_upper" class="board_collision" pos="0 0 0.36" size="0.02 0.013 0.047"/>
      <geom name="bar_middle_upper_visual" class="board_visual" pos="0 0 0.36" size="0.02 0.013 0.047"/>
      <geom name="bar_above_upper" class="board_collision" pos="0 0 0.4915" size="0.02 0.013 0.0585"/>
      <geom name="bar_above_upper_visual" class="board_visual" pos="0 0 0.4915" size="0.02 0.013 0.0585"/>
      <!-- Lead-in chamfers at each opening: 45-degree lips that widen it by 5 mm at the face,
           as real peg-in-hole fixtures have, so a peg up to ~8 mm off centre is guided in. -->
      <geom name="chamfer_lower_top" class="board_collision" pos="-0.02144 0 0.19656" euler="0 0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_lower_top_visual" class="board_visual" pos="-0.02144 0 0.19656" euler="0 0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_lower_bottom" class="board_collision" pos="-0.02144 0 0.16344" euler="0 -0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_lower_bottom_visual" class="board_visual" pos="-0.02144 0 0.16344" euler="0 -0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_middle_top" class="board_collision" pos="-0.02144 0 0.31656" euler="0 0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_middle_top_visual" class="board_visual" pos="-0.02144 0 0.31656" euler="0 0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_middle_bottom" class="board_collision" pos="-0.02144 0 0.28344" euler="0 -0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_middle_bottom_visual" class="board_visual" pos="-0.02144 0 0.28344" euler="0 -0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_upper_top" class="board_collision" pos="-0.02144 0 0.43656" euler="0 0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_upper_top_visual" class="board_visual" pos="-0.02144 0 0.43656" euler="0 0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_upper_bottom" class="board_collision" pos="-0.02144 0 0.40344" euler="0 -0.785398 0" size="0.00354 0.013 0.0015"/>
      <geom name="chamfer_upper_bottom_visual" class="board_visual" pos="-0.02144 0 0.40344" euler="0 -0.785398 0" size="0.00354 0.013 0.0015"/>
      <site name="slot_lower" pos="-0.02 0 0.18" size="0.004" rgba="0 0.8 0 1"/>
      <site name="slot_middle" pos="-0.02 0 0.3" size="0.004" rgba="0 0.8 0 1"/>
      <site name="slot_upper" pos="-0.02 0 0.42" size="0.004" rgba="0 0.8 0 1"/>
    </body>

    <body name="stand" pos="0.30 0 0">
      <geom name="stand_column" class="board_collision" pos="0 0 0.08" size="0.07 0.03 0.08"/>
      <geom name="stand_column_visual" class="stand_visual" pos="0 0 0.08" size="0.07 0.03 0.08"/>
      <geom name="stand_post_back" class="board_collision" pos="-0.04 0 0.175" size="0.01 0.02 0.015"/>
      <geom name="stand_post_back_visual" class="stand_visual" pos="-0.04 0 0.175" size="0.01 0.02 0.015"/>
      <geom name="stand_post_front" class="board_collision" pos="0.04 0 0.175" size="0.01 0.02 0.015"/>
      <geom name="stand_post_front_visual" class="stand_visual" pos="0.04 0 0.175" size="0.01 0.02 0.015"/>
      <site name="peg_rest" pos="0 0 0.2" size="0.004" rgba="1 1 0 1"/>
    </body>

    <body name="peg" pos="0.30 0 0.2">
      <freejoint name="peg"/>
      <geom name="peg" type="box" size="0.06 0.01 0.01" mass="0.05" material="peg"
            friction="0.3 0.005 0.0001" condim="4" solref="0.004 1"/>
      <site name="peg_tip" pos="0.06 0 0" size="0.003" rgba="1 0 1 1"/>
    </body>
  </worldbody>
</mujoco>
