<!-- peg2d-v1 and v2: peg2d.xml (v0) with a table 1.6 wide instead of 0.8, so that the slot
     can lie anywhere along it and the peg still starts above the table.
     peg2d: a planar three-link arm (side view, the x-z plane) whose last link is a
     peg of length 0.5, above a slot in a table. Three hinge joints about -y driven
     by torque motors; the arm is gravity-compensated (gravity off). Only the peg
     collides, and only with the slot. The slot body is placed per condition by
     policysearch.tasks.peg (its pos here is the centre of the slot region); its
     origin is the centre of the slot's bottom. -->
<mujoco model="peg2d">
  <compiler angle="radian"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 0"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.5" armature="0.1"/>
    <geom type="capsule" size="0.03" density="300" contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>
    <motor ctrllimited="false"/>
    <default class="slot">
      <geom type="box" contype="0" conaffinity="1" friction="0.2" rgba="0.55 0.4 0.3 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
    <!-- The slot's walls in the slot's frame: x from the gap's edge (0.05) out to 0.8, z from
         the bottom (0) up to 0.3, the inner top edge cut from (0.05, 0.26) to (0.09, 0.3). -->
    <mesh name="wall_right" vertex="0.05 -0.1 0  0.8 -0.1 0  0.8 -0.1 0.3  0.09 -0.1 0.3  0.05 -0.1 0.26
                                    0.05 0.1 0  0.8 0.1 0  0.8 0.1 0.3  0.09 0.1 0.3  0.05 0.1 0.26"/>
    <mesh name="wall_left" vertex="-0.05 -0.1 0  -0.8 -0.1 0  -0.8 -0.1 0.3  -0.09 -0.1 0.3  -0.05 -0.1 0.26
                                   -0.05 0.1 0  -0.8 0.1 0  -0.8 0.1 0.3  -0.09 0.1 0.3  -0.05 0.1 0.26"/>
  </asset>
  <worldbody>
    <light pos="0.5 -2 1" dir="0 1 -0.5"/>
    <camera name="side" pos="0.45 -2.6 -0.2" xyaxes="1 0 0 0 0 1"/>
    <geom name="backdrop" type="plane" size="2 2 0.1" pos="0 0.3 0" zaxis="0 -1 0" material="grid"/>
    <geom name="base" type="cylinder" size="0.05 0.04" zaxis="0 1 0" rgba="0.3 0.3 0.3 1"/>
    <body name="link1">
      <joint name="shoulder"/>
      <geom name="link1" fromto="0 0 0 0.5 0 0"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="elbow"/>
        <geom name="link2" fromto="0 0 0 0.5 0 0"/>
        <body name="peg" pos="0.5 0 0">
          <joint name="wrist"/>
          <!-- The peg runs from the wrist (its top end) to the tip 0.5 further; the capsule's
               end cap reaches exactly the tip. -->
          <geom name="peg" fromto="0 0 0 0.48 0 0" size="0.02" contype="1" friction="0.2" rgba="0.9 0.6 0.2 1"/>
          <site name="peg_top" pos="0 0 0" size="0.025" rgba="0.2 0.2 0.9 1"/>
          <site name="peg_tip" pos="0.5 0 0" size="0.025" rgba="0.9 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    <!-- The slot: a gap of width 0.1 (the peg is 0.04 thick) and depth 0.3 between two blocks
         on a floor, its edges chamfered by 0.04 at 45 degrees; the body's origin is the centre
         of the slot's bottom. -->
    <body name="slot" pos="0.55 0 -0.75">
      <geom name="slot_bottom" class="slot" size="0.8 0.1 0.05" pos="0 0 -0.05"/>
      <geom name="slot_left" class="slot" type="mesh" mesh="wall_left"/>
      <geom name="slot_right" class="slot" type="mesh" mesh="wall_right"/>
      <site name="slot_bottom" pos="0 0 0" size="0.02" rgba="0.2 0.9 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" gear="0.3"/>
    <motor name="elbow" joint="elbow" gear="0.2"/>
    <motor name="wrist" joint="wrist" gear="0.1"/>
  </actuator>
  <sensor>
    <framepos name="tip_pos" objtype="site" objname="peg_tip"/>
    <framepos name="top_pos" objtype="site" objname="peg_top"/>
    <framelinvel name="tip_vel" objtype="site" objname="peg_tip"/>
    <framelinvel name="top_vel" objtype="site" objname="peg_top"/>
  </sensor>
</mujoco>
