<!-- reacher2d: a planar two-link arm (top view, no gravity in the plane) whose
     fingertip must reach a target. Two hinge joints driven by torque motors. -->
<mujoco model="reacher2d">
  <compiler angle="radian"/>
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0.05" armature="0.002"/>
    <geom type="capsule" size="0.02" density="1000" contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>
    <motor gear="0.05" ctrllimited="false"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <camera name="top" pos="0 0 1.6" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" size="1 1 0.1" pos="0 0 -0.05" material="grid"/>
    <geom name="base" type="cylinder" size="0.04 0.02" rgba="0.3 0.3 0.3 1"/>
    <body name="link1" pos="0 0 0">
      <joint name="shoulder"/>
      <geom name="link1" fromto="0 0 0 0.3 0 0"/>
      <body name="link2" pos="0.3 0 0">
        <joint name="elbow"/>
        <geom name="link2" fromto="0 0 0 0.3 0 0"/>
        <site name="fingertip" pos="0.3 0 0" size="0.025" rgba="0.9 0.2 0.2 1"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.3 0.3 0">
      <geom name="target" type="sphere" size="0.025" rgba="0.2 0.9 0.2 0.6"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
  </actuator>
  <sensor>
    <framepos name="fingertip_pos" objtype="site" objname="fingertip"/>
    <framelinvel name="fingertip_vel" objtype="site" objname="fingertip"/>
  </sensor>
</mujoco>
