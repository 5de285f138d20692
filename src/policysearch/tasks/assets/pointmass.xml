<!-- pointmass: a 1 kg ball sliding on a plane (two slide joints with damping), pushed by
     two motors along x and y. The smallest task: its optimal controller is nearly
     stationary and linear, so one network policy can serve every start. -->
<mujoco model="pointmass">
  <compiler angle="radian"/>
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <camera name="top" pos="0 0 2.2" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" size="1 1 0.1" pos="0 0 -0.05" material="grid" contype="0" conaffinity="0"/>
    <site name="goal" pos="0 0 0" size="0.03" rgba="0.2 0.9 0.2 1"/>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0" damping="0.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.5"/>
      <geom type="sphere" size="0.05" mass="1" contype="0" conaffinity="0" rgba="0.9 0.3 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="x" ctrllimited="false"/>
    <motor joint="y" ctrllimited="false"/>
  </actuator>
</mujoco>
