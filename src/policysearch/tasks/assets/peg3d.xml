<!-- peg3d: a four-joint arm whose last link is a peg of length 0.5, above a square
     hole in a table. A yaw joint at the base turns a vertical plane in which the
     shoulder, elbow and wrist pitch (the chain of peg2d.xml); torque motors; the
     arm is gravity-compensated (gravity off). Only the peg collides, and only with
     the slot. The slot body is placed per condition by policysearch.tasks.peg (its
     pos here is the centre of the slot region); its origin is the centre of the
     hole's bottom. -->
<mujoco model="peg3d">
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
    <!-- One face of the funnel in the slot's frame (the +x side; the others are it turned
         about z): from the hole's edge x = 0.05 at height 0.26 to x = 0.09 at 0.3. -->
    <mesh name="funnel" vertex="0.05 -0.05 0.26  0.05 0.05 0.26  0.09 -0.09 0.26  0.09 0.09 0.26
                                0.09 -0.09 0.3  0.09 0.09 0.3"/>
  </asset>
  <worldbody>
    <light pos="0.5 -1 2" dir="0 0.5 -1"/>
    <camera name="view" pos="1.8 -1.8 0.7" xyaxes="0.779 0.627 0 -0.259 0.322 0.91"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.9" material="grid"/>
    <geom name="base" type="cylinder" size="0.05 0.04" rgba="0.3 0.3 0.3 1"/>
    <body name="turret">
      <joint name="yaw" axis="0 0 1"/>
      <geom name="turret" type="sphere" size="0.045"/>
      <body name="link1">
        <joint name="shoulder"/>
        <geom name="link1" fromto="0 0 0 0.5 0 0"/>
        <body name="link2" pos="0.5 0 0">
          <joint name="elbow"/>
          <geom name="link2" fromto="0 0 0 0.5 0 0"/>
          <body name="peg" pos="0.5 0 0">
            <joint name="wrist"/>
            <!-- The peg runs from the wrist (its top end) to the tip 0.5 further; the
                 capsule's end cap reaches exactly the tip. -->
            <geom name="peg" fromto="0 0 0 0.48 0 0" size="0.02" contype="1" friction="0.2" rgba="0.9 0.6 0.2 1"/>
            <site name="peg_top" pos="0 0 0" size="0.025" rgba="0.2 0.2 0.9 1"/>
            <site name="peg_tip" pos="0.5 0 0" size="0.025" rgba="0.9 0.2 0.2 1"/>
          </body>
        </body>
      </body>
    </body>
    <!-- The slot: a square hole of side 0.1 (the peg is 0.04 thick) and depth 0.3 in a table
         on a floor, its edges chamfered by 0.04 at 45 degrees (a funnel); the body's origin is
         the centre of the hole's bottom. The table is four blocks around an opening of side
         0.18, lined by four thinner blocks (the hole's walls, up to 0.26) and four wedges on
         top of them (the funnel, from side 0.1 at height 0.26 to side 0.18 at 0.3). -->
    <body name="slot" pos="0.55 0 -0.75">
      <geom name="slot_bottom" class="slot" size="0.3 0.3 0.05" pos="0 0 -0.05"/>
      <geom name="slot_east" class="slot" size="0.105 0.195 0.15" pos="0.195 0.105 0.15"/>
      <geom name="slot_north" class="slot" size="0.195 0.105 0.15" pos="-0.105 0.195 0.15"/>
      <geom name="slot_west" class="slot" size="0.105 0.195 0.15" pos="-0.195 -0.105 0.15"/>
      <geom name="slot_south" class="slot" size="0.195 0.105 0.15" pos="0.105 -0.195 0.15"/>
      <geom name="wall_east" class="slot" size="0.02 0.07 0.13" pos="0.07 0.02 0.13"/>
      <geom name="wall_north" class="slot" size="0.07 0.02 0.13" pos="-0.02 0.07 0.13"/>
      <geom name="wall_west" class="slot" size="0.02 0.07 0.13" pos="-0.07 -0.02 0.13"/>
      <geom name="wall_south" class="slot" size="0.07 0.02 0.13" pos="0.02 -0.07 0.13"/>
      <geom name="funnel_east" class="slot" type="mesh" mesh="funnel"/>
      <geom name="funnel_north" class="slot" type="mesh" mesh="funnel" euler="0 0 1.5707963267948966"/>
      <geom name="funnel_west" class="slot" type="mesh" mesh="funnel" euler="0 0 3.141592653589793"/>
      <geom name="funnel_south" class="slot" type="mesh" mesh="funnel" euler="0 0 -1.5707963267948966"/>
      <site name="slot_bottom" pos="0 0 0" size="0.02" rgba="0.2 0.9 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="yaw" joint="yaw" gear="0.2"/>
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
