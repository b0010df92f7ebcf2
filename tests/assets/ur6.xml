<!-- A stand-in for a public 6-joint collaborative arm as a model collection ships it (tests only;
     approximate numbers, not any maker's). What it reproduces: a position-servo actuator default in
     the main class (biastype affine: a motor inheriting it pushes -q), joint damping that is servo
     tuning (200 N m s/rad on the big joints), +-2 pi joint ranges, visual meshes whose files are
     absent, collision capsules in a hidden group, a home key, no speed or acceleration limits. -->
<mujoco model="ur6">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <default>
    <joint axis="0 1 0" range="-6.28319 6.28319"/>
    <position ctrlrange="-6.2831 6.2831"/>
    <default class="visual">
      <geom type="mesh" contype="0" conaffinity="0" group="2"/>
    </default>
    <default class="collision">
      <geom type="capsule" group="3"/>
    </default>
    <default class="big">
      <joint armature="0.1" damping="200"/>
      <position kp="3000" forcerange="-150 150"/>
      <default class="big_limited">
        <joint range="-3.1415 3.1415"/>
        <position ctrlrange="-3.1415 3.1415"/>
      </default>
    </default>
    <default class="small">
      <joint armature="0.1" damping="15"/>
      <position kp="2500" forcerange="-28 28"/>
    </default>
  </default>
  <asset>
    <mesh file="base_visual.obj"/>
    <mesh file="shoulder_visual.obj"/>
    <mesh file="upperarm_visual.obj"/>
    <mesh file="forearm_visual.obj"/>
    <mesh file="wrist_visual.obj"/>
  </asset>
  <worldbody>
    <body name="base" quat="1 0 0 1">
      <inertial mass="4.0" pos="0 0 0" diaginertia="0.0044 0.0044 0.0072"/>
      <geom mesh="base_visual" class="visual"/>
      <body name="shoulder_link" pos="0 0 0.16">
        <inertial mass="3.7" pos="0 0 0" diaginertia="0.0103 0.0103 0.0067"/>
        <joint name="shoulder_pan_joint" class="big" axis="0 0 1"/>
        <geom mesh="shoulder_visual" class="visual"/>
        <geom class="collision" size="0.06 0.06" pos="0 0 -0.04"/>
        <body name="upper_arm_link" pos="0 0.14 0" quat="1 0 1 0">
          <inertial mass="8.4" pos="0 0 0.21" diaginertia="0.134 0.134 0.0151"/>
          <joint name="shoulder_lift_joint" class="big"/>
          <geom mesh="upperarm_visual" class="visual"/>
          <geom class="collision" size="0.05 0.2" pos="0 0 0.2"/>
          <body name="forearm_link" pos="0 -0.13 0.425">
            <inertial mass="2.3" pos="0 0 0.2" diaginertia="0.0312 0.0312 0.0041"/>
            <joint name="elbow_joint" class="big_limited"/>
            <geom mesh="forearm_visual" class="visual"/>
            <geom class="collision" size="0.038 0.19" pos="0 0 0.2"/>
            <body name="wrist_1_link" pos="0 0 0.39" quat="1 0 1 0">
              <inertial mass="1.2" pos="0 0.127 0" diaginertia="0.0026 0.0026 0.0022"/>
              <joint name="wrist_1_joint" class="small"/>
              <geom mesh="wrist_visual" class="visual"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <inertial mass="1.2" pos="0 0 0.1" diaginertia="0.0026 0.0026 0.0022"/>
                <joint name="wrist_2_joint" axis="0 0 1" class="small"/>
                <geom mesh="wrist_visual" class="visual"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <inertial mass="0.19" pos="0 0.077 0" diaginertia="0.00013 0.0001 0.0001"/>
                  <joint name="wrist_3_joint" class="small"/>
                  <geom mesh="wrist_visual" class="visual"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position class="big" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <position class="big" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <position class="big_limited" name="elbow" joint="elbow_joint"/>
    <position class="small" name="wrist_1" joint="wrist_1_joint"/>
    <position class="small" name="wrist_2" joint="wrist_2_joint"/>
    <position class="small" name="wrist_3" joint="wrist_3_joint"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0" ctrl="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0"/>
  </keyframe>
</mujoco>
