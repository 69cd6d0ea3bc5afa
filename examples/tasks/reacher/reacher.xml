<!-- A two-link planar arm that reaches for a red target: reed's example of a task from a file
     (docs/your-own-task.md). Written for reed; not one of dm_control's or Meta-World's models.
     The target rides on two unactuated slide joints, so a reset can place it at random. -->
<mujoco model="two-link-reacher">
  <compiler angle="radian"/>
  <option timestep="0.01" gravity="0 0 0"/>
  <default>
    <joint damping="0.05"/>
    <geom contype="0" conaffinity="0" rgba="0.75 0.55 0.3 1"/>
  </default>
  <worldbody>
    <light pos="0 0 1" dir="0 0 -1"/>
    <geom name="ground" type="plane" pos="0 0 -0.02" size="0.3 0.3 0.01" rgba="0.25 0.3 0.38 1"/>
    <geom name="root" type="cylinder" fromto="0 0 -0.01 0 0 0.01" size="0.015" rgba="0.5 0.5 0.55 1"/>
    <body name="upper_arm">
      <joint name="shoulder" type="hinge" axis="0 0 1"/>
      <geom name="upper_arm" type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
      <body name="forearm" pos="0.1 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" range="-2.6 2.6" limited="true"/>
        <geom name="forearm" type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
        <geom name="finger" type="sphere" pos="0.11 0 0" size="0.012" rgba="0.95 0.85 0.3 1"/>
        <site name="fingertip" pos="0.11 0 0" size="0.01"/>
      </body>
    </body>
    <body name="target">
      <joint name="target_x" type="slide" axis="1 0 0" range="-0.15 0.15" limited="true" damping="0"/>
      <joint name="target_y" type="slide" axis="0 1 0" range="-0.15 0.15" limited="true" damping="0"/>
      <geom name="target" type="sphere" size="0.015" rgba="0.9 0.2 0.2 1"/>
      <site name="target" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" gear="0.05" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="elbow" joint="elbow" gear="0.05" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
  <sensor>
    <!-- The fingertip in the target's frame: the vector still to go. -->
    <framepos name="to_target" objtype="site" objname="fingertip" reftype="site" refname="target"/>
  </sensor>
</mujoco>
