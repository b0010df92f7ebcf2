<!-- A stand-in for a public 7-joint arm as a model collection ships it (tests only; approximate
     numbers, not any maker's). What it reproduces: no rotor inertia (no armature) and no damping,
     no torque, speed or acceleration limits (the datasheet's go in the sweep config), position-servo
     actuators of a default class (gain and affine bias), visual meshes whose files are absent,
     collision spheres in a hidden group, an implicit integrator. -->
<mujoco model="lbr7">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <option integrator="implicitfast"/>
  <default>
    <default class="lbr">
      <joint axis="0 0 1"/>
      <general gaintype="fixed" biastype="affine" gainprm="2000" biasprm="0 -2000 -200"/>
      <default class="wide">
        <joint range="-2.96 2.96"/>
        <general ctrlrange="-2.96 2.96"/>
      </default>
      <default class="narrow">
        <joint range="-2.09 2.09"/>
        <general ctrlrange="-2.09 2.09"/>
      </default>
      <default class="visual">
        <geom type="mesh" contype="0" conaffinity="0" group="2"/>
      </default>
      <default class="collision">
        <geom group="3"/>
      </default>
    </default>
  </default>
  <asset>
    <mesh file="link_0.obj"/>
    <mesh file="link_1.obj"/>
    <mesh file="link_2.obj"/>
  </asset>
  <worldbody>
    <body name="base" childclass="lbr">
      <inertial mass="5" pos="-0.1 0 0.07" diaginertia="0.05 0.06 0.03"/>
      <geom class="visual" mesh="link_0"/>
      <geom class="collision" size="0.12" pos="0 0 0.03"/>
      <body name="link1" pos="0 0 0.1575">
        <inertial mass="5.8" pos="0 -0.03 0.12" diaginertia="0.033 0.033 0.012"/>
        <joint name="joint1" class="wide"/>
        <geom class="visual" mesh="link_1"/>
        <geom class="collision" size="0.08"/>
        <body name="link2" pos="0 0 0.2025" quat="0 0 1 1">
          <inertial mass="6.3" pos="0 0.06 0.04" diaginertia="0.03 0.03 0.011"/>
          <joint name="joint2" class="narrow"/>
          <geom class="visual" mesh="link_2"/>
          <geom class="collision" size="0.09" pos="0 0 0.045"/>
          <body name="link3" pos="0 0.2045 0" quat="0 0 1 1">
            <inertial mass="3.5" pos="0 0.03 0.13" diaginertia="0.025 0.024 0.0076"/>
            <joint name="joint3" class="wide"/>
            <geom class="visual" mesh="link_1"/>
            <geom class="collision" size="0.075" pos="0 0 0.0355"/>
            <body name="link4" pos="0 0 0.2155" quat="1 1 0 0">
              <inertial mass="3.5" pos="0 0.067 0.034" diaginertia="0.017 0.016 0.006"/>
              <joint name="joint4" class="narrow"/>
              <geom class="visual" mesh="link_2"/>
              <geom class="collision" size="0.078" pos="0 0.01 0.046"/>
              <body name="link5" pos="0 0.1845 0" quat="0 0 1 1">
                <inertial mass="3.5" pos="0 0.021 0.076" diaginertia="0.01 0.0087 0.0045"/>
                <joint name="joint5" class="wide"/>
                <geom class="visual" mesh="link_1"/>
                <geom class="collision" size="0.075" pos="0 0 0.0335"/>
                <body name="link6" pos="0 0 0.2155" quat="1 1 0 0">
                  <inertial mass="1.8" pos="0 0.0006 0.0004" diaginertia="0.0049 0.0047 0.0036"/>
                  <joint name="joint6" class="narrow"/>
                  <geom class="visual" mesh="link_2"/>
                  <geom class="collision" size="0.065" pos="0 -0.03 0.011"/>
                  <body name="link7" pos="0 0.081 0" quat="0 0 1 1">
                    <inertial mass="1.2" pos="0 0 0.02" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" range="-3.05 3.05"/>
                    <geom class="visual" mesh="link_1"/>
                    <geom class="collision" size="0.06" pos="0 0 0.001"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general name="actuator1" joint="joint1" class="wide"/>
    <general name="actuator2" joint="joint2" class="narrow"/>
    <general name="actuator3" joint="joint3" class="wide"/>
    <general name="actuator4" joint="joint4" class="narrow"/>
    <general name="actuator5" joint="joint5" class="wide"/>
    <general name="actuator6" joint="joint6" class="narrow"/>
    <general name="actuator7" joint="joint7" class="wide"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.785 0 -1.57 0 0 0" ctrl="0 0.785 0 -1.57 0 0 0"/>
  </keyframe>
</mujoco>
