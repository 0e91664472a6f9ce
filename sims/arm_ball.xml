<!-- The arm-ball domain (paper section 3): a four-joint arm in 3-D space above a table, and a
     ball that rolls on the table, slowed by friction. The arm is moved kinematically by
     the task (bounded joint-angle changes) and compensated for gravity, so it never
     touches the ball's physics; the ball's two slide joints carry the rolling friction. -->
<mujoco model="arm_ball">
  <include file="./common/skybox.xml"/>
  <include file="./common/visual.xml"/>
  <include file="./common/materials.xml"/>

  <compiler angle="radian"/>
  <option timestep="0.005"/>

  <default>
    <geom contype="0" conaffinity="0"/>
    <joint limited="true" damping="0"/>
  </default>

  <worldbody>
    <light name="light" pos="0.4 0 3" dir="0 0 -1"/>
    <camera name="side" pos="0.5 -2.0 1.0" xyaxes="1 0 0 0 0.45 0.9"/>
    <camera name="top" pos="0.55 0 2.4" xyaxes="1 0 0 0 1 0"/>
    <geom name="table" type="plane" size="1.2 1.2 0.1" pos="0.5 0 0" material="grid"/>
    <geom name="pedestal" type="cylinder" fromto="0 0 0 0 0 0.5" size="0.05" material="decoration"/>

    <body name="base" pos="0 0 0.5" gravcomp="1">
      <joint name="yaw" type="hinge" axis="0 0 1" range="-1.3 1.3"/>
      <geom name="shoulder" type="sphere" size="0.04" material="self"/>
      <body name="upper_arm" gravcomp="1">
        <joint name="shoulder" type="hinge" axis="0 1 0" range="-0.6 1.4"/>
        <geom name="upper_arm" type="capsule" fromto="0 0 0 0.45 0 0" size="0.03" material="self"/>
        <body name="forearm" pos="0.45 0 0" gravcomp="1">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-0.2 2.4"/>
          <geom name="forearm" type="capsule" fromto="0 0 0 0.4 0 0" size="0.025" material="self"/>
          <body name="hand" pos="0.4 0 0" gravcomp="1">
            <joint name="wrist" type="hinge" axis="0 1 0" range="-1.6 1.6"/>
            <geom name="hand" type="box" pos="0.05 0 0" size="0.05 0.03 0.015" material="effector"/>
            <site name="hand" pos="0.1 0 0" size="0.01"/>
          </body>
        </body>
      </body>
    </body>

    <body name="ball" pos="0 0 0.04">
      <joint name="ball_x" type="slide" axis="1 0 0" range="0.2 0.75" damping="0.05" frictionloss="0.005"/>
      <joint name="ball_y" type="slide" axis="0 1 0" range="-0.4 0.4" damping="0.05" frictionloss="0.005"/>
      <geom name="ball" type="sphere" size="0.04" mass="0.1" material="target"/>
    </body>
  </worldbody>
</mujoco>
