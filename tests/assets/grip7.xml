<!-- A stand-in for a public 7-joint arm with a parallel gripper as a model collection ships it
     (tests only; approximate numbers, not any maker's). What it reproduces: two slide finger joints
     coupled by a tendon and an equality constraint, a tendon actuator, position-servo actuators of
     a childclass (gain, affine bias, forcerange: the torque limits), joint damping 1, armature 0.1,
     visual and collision meshes whose files are absent, a link with no inertial and no geom, a home
     key over all nine joints, an implicit integrator. -->
<mujoco model="grip7">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <option integrator="implicit"/>
  <default>
    <default class="arm">
      <joint armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <general dyntype="none" biastype="affine" ctrlrange="-2.8973 2.8973" forcerange="-87 87"/>
      <default class="finger">
        <joint axis="0 1 0" type="slide" range="0 0.04"/>
      </default>
      <default class="visual">
        <geom type="mesh" contype="0" conaffinity="0" group="2"/>
      </default>
      <default class="collision">
        <geom type="mesh" group="3"/>
      </default>
    </default>
  </default>
  <asset>
    <mesh name="link_c" file="link.stl"/>
    <mesh file="link_v.obj"/>
    <mesh file="hand_v.obj"/>
    <mesh file="finger_v.obj"/>
  </asset>
  <worldbody>
    <body name="link0" childclass="arm">
      <inertial mass="0.63" pos="-0.041 0 0.05" diaginertia="0.0031 0.0039 0.0043"/>
      <geom mesh="link_v" class="visual"/>
      <geom mesh="link_c" class="collision"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.97" pos="0.0039 0.0021 -0.0476" diaginertia="0.703 0.707 0.0091"/>
        <joint name="joint1"/>
        <geom mesh="link_v" class="visual"/>
        <geom mesh="link_c" class="collision"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.65" pos="-0.0031 -0.0287 0.0035" diaginertia="0.008 0.028 0.026"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom mesh="link_v" class="visual"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial mass="3.23" pos="0.0275 0.0393 -0.0665" diaginertia="0.037 0.036 0.011"/>
            <joint name="joint3"/>
            <geom mesh="link_v" class="visual"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.59" pos="-0.0532 0.1044 0.0275" diaginertia="0.026 0.02 0.028"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom mesh="link_v" class="visual"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial mass="1.23" pos="-0.012 0.041 -0.038" diaginertia="0.036 0.029 0.0086"/>
                <joint name="joint5"/>
                <geom mesh="link_v" class="visual"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial mass="1.67" pos="0.06 -0.014 -0.0105" diaginertia="0.002 0.0044 0.0054"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom mesh="link_v" class="visual"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial mass="0.74" pos="0.0105 -0.0043 0.0616" diaginertia="0.0125 0.01 0.0048"/>
                    <joint name="joint7"/>
                    <geom mesh="link_v" class="visual"/>
                    <body name="link8" pos="0 0 0.107">
                      <body name="hand" quat="0.9238795 0 0 -0.3826834">
                        <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                        <geom mesh="hand_v" class="visual"/>
                        <body name="left_finger" pos="0 0 0.0584">
                          <inertial mass="0.015" pos="0 0 0" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
                          <joint name="finger_joint1" class="finger"/>
                          <geom mesh="finger_v" class="visual"/>
                          <geom type="box" size="0.0085 0.004 0.0085" pos="0 0.0055 0.0445" group="3"/>
                        </body>
                        <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                          <inertial mass="0.015" pos="0 0 0" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
                          <joint name="finger_joint2" class="finger"/>
                          <geom mesh="finger_v" class="visual"/>
                          <geom type="box" size="0.0085 0.004 0.0085" pos="0 0.0055 0.0445" group="3"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="split">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    <joint joint1="finger_joint1" joint2="finger_joint2" solimp="0.95 0.99 0.001" solref="0.005 1"/>
  </equality>
  <actuator>
    <general class="arm" name="actuator1" joint="joint1" gainprm="4500" biasprm="0 -4500 -450"/>
    <general class="arm" name="actuator2" joint="joint2" gainprm="4500" biasprm="0 -4500 -450" ctrlrange="-1.7628 1.7628"/>
    <general class="arm" name="actuator3" joint="joint3" gainprm="3500" biasprm="0 -3500 -350"/>
    <general class="arm" name="actuator4" joint="joint4" gainprm="3500" biasprm="0 -3500 -350" ctrlrange="-3.0718 -0.0698"/>
    <general class="arm" name="actuator5" joint="joint5" gainprm="2000" biasprm="0 -2000 -200" forcerange="-12 12"/>
    <general class="arm" name="actuator6" joint="joint6" gainprm="2000" biasprm="0 -2000 -200" forcerange="-12 12" ctrlrange="-0.0175 3.7525"/>
    <general class="arm" name="actuator7" joint="joint7" gainprm="2000" biasprm="0 -2000 -200" forcerange="-12 12"/>
    <general class="arm" name="actuator8" tendon="split" forcerange="-100 100" ctrlrange="0 255" gainprm="0.0157 0 0" biasprm="0 -100 -10"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853 0.04 0.04" ctrl="0 0 0 -1.57079 0 1.57079 -0.7853 255"/>
  </keyframe>
</mujoco>
