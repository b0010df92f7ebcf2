<!--
  Comau Racer-5-0.80, a 6-axis industrial arm, for dynamics studies.

  Every number below has a source, named in a comment and listed in assets/README.md:
    DS   Comau datasheet          LMS  Comau/LMS CAD URDF (ROS1)
    C2   Comau official ROS2 URDF MDH  RoboDK modified-DH table
  Values marked "chosen" are ours (no public source measures them); assets/README.md says why.

  Conventions: SI units, radians. At q = 0 the arm stands vertical ("candle") and every link
  frame is parallel to the base frame (LMS). Home: q = (0, 0, -90deg, 0, +90deg, 0).
  Geoms are visual only (no mass, no collisions): the dynamics come from <inertial> alone.
-->
<mujoco model="racer5">
  <compiler angle="radian" autolimits="true"/>

  <!-- Semi-implicit Euler at the C5G servo period (2 ms): qacc after mj_step is exactly the
       acceleration that maps this step's state to the next one, so mj_inverse reproduces the
       applied torque. No joint damping or frictionloss here: friction is modelled in sim/. -->
  <option timestep="0.002" integrator="Euler"/>

  <default>
    <default class="racer5">
      <joint type="hinge" limited="true"/>
      <motor ctrllimited="true"/>
      <geom type="capsule" contype="0" conaffinity="0" group="2" density="0" material="racer5_grey"/>
      <site size="0.005" group="4"/>
      <!-- Axis groups. armature = reflected rotor inertia J_rotor * N^2 (chosen).
           actuatorfrcrange and ctrlrange = joint effort limits (C2). -->
      <default class="axis_big">
        <joint armature="0.35" actuatorfrcrange="-216 216"/>
        <motor ctrlrange="-216 216"/>
      </default>
      <default class="axis_elbow">
        <joint armature="0.15" actuatorfrcrange="-82 82"/>
        <motor ctrlrange="-82 82"/>
      </default>
      <default class="axis_wrist">
        <joint armature="0.04" actuatorfrcrange="-34 34"/>
        <motor ctrlrange="-34 34"/>
      </default>
      <default class="geom_link">
        <geom material="racer5_white"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="racer5_white" rgba="0.93 0.93 0.9 1"/>
    <material name="racer5_grey" rgba="0.25 0.25 0.27 1"/>
    <material name="racer5_flange" rgba="0.6 0.6 0.62 1"/>
  </asset>

  <custom>
    <!-- Joint speed limits, rad/s: DS = C2 = LMS MoveIt (360 300 330 500 500 800 deg/s). -->
    <numeric name="racer5/max_joint_speed" data="6.283185 5.235988 5.759587 8.726646 8.726646 13.962634"/>
    <!-- Joint acceleration limits, rad/s^2: chosen (full speed in about 0.25 s; assets/README.md). -->
    <numeric name="racer5/max_joint_acceleration" data="25 20 25 35 35 55"/>
  </custom>

  <worldbody>
    <body name="base_link" childclass="racer5">
      <!-- Inertials: CAD solid (LMS) + motors and gearboxes (chosen), merged by
           assets/derive_inertials.py. The fixed base only counts towards the 32 kg total. -->
      <inertial mass="8.845" pos="-0.0121412 0.000548136 0.131563" fullinertia="0.0583432 0.0668368 0.0449081 4.47873e-05 -0.00292424 -5.92852e-05"/>
      <geom type="cylinder" size="0.11 0.09" pos="0 0 0.09" material="racer5_grey"/>
      <body name="link_1" pos="0 0 0.1895">
        <inertial mass="8.46814" pos="0.0419445 -0.0349405 0.139635" fullinertia="0.0779281 0.0414073 0.0606028 0.00215726 -0.00551783 0.00918796"/>
        <!-- J1: axis -z (MDH = LMS = C2); range +-170 deg (DS). -->
        <joint name="joint_1" class="axis_big" axis="0 0 -1" range="-2.967060 2.967060"/>
        <geom class="geom_link" type="cylinder" size="0.095 0.05" pos="0 0 0.05"/>
        <geom class="geom_link" size="0.07" fromto="0.05 -0.09 0.1755 0.05 0.09 0.1755"/>
        <geom class="geom_link" size="0.06" fromto="0.02 0 0.08 0.05 0 0.17"/>
        <body name="link_2" pos="0.05 0 0.1755">
          <inertial mass="4.49704" pos="-0.0148388 -0.00602664 0.237789" fullinertia="0.0909638 0.0910022 0.0173979 0.00026594 -0.00337862 0.000643668"/>
          <!-- J2: axis +y; range -95/+135 deg (DS; MDH, C2 and LMS are narrower). Effort 178 N m (C2). -->
          <joint name="joint_2" class="axis_big" axis="0 1 0" range="-1.658063 2.356194" actuatorfrcrange="-178 178"/>
          <geom class="geom_link" size="0.055" fromto="0 -0.13 0 0 -0.13 0.37"/>
          <geom class="geom_link" size="0.05" fromto="0 -0.08 0 0 -0.08 0.37"/>
          <body name="link_3" pos="0 0 0.37">
            <inertial mass="6.68332" pos="-0.0219767 0.023503 0.0145565" fullinertia="0.0244982 0.0189804 0.0198463 -0.00339047 0.00533466 0.00215006"/>
            <!-- J3: axis -y; range -155/+90 deg (DS, all agree). -->
            <joint name="joint_3" class="axis_elbow" axis="0 -1 0" range="-2.705260 1.570796"/>
            <geom class="geom_link" size="0.065" fromto="0 -0.07 0 0 0.09 0"/>
            <geom class="geom_link" size="0.06" fromto="-0.05 0 -0.02 -0.05 0 0.12"/>
            <body name="link_4" pos="-0.05 0 0.121">
              <inertial mass="2.42984" pos="-0.00152799 -0.000827719 0.107719" fullinertia="0.0170373 0.0176754 0.0033532 -4.32643e-06 -0.000244463 -0.00012959"/>
              <!-- J4: axis -z; range +-210 deg (DS; C2 and LMS +-200). -->
              <joint name="joint_4" class="axis_wrist" axis="0 0 -1" range="-3.665191 3.665191"/>
              <geom class="geom_link" size="0.045" fromto="0 0 0 0 0 0.22"/>
              <body name="link_5" pos="0 0 0.26494">
                <inertial mass="1.00534" pos="6.74494e-06 0.000350865 0.0371322" fullinertia="0.000580964 0.000612183 0.000659811 -1.63591e-07 5.96294e-08 2.54122e-06"/>
                <!-- J5: axis +y; range +-125 deg (DS; LMS +-105). Effort 23 N m (C2). -->
                <joint name="joint_5" class="axis_wrist" axis="0 1 0" range="-2.181662 2.181662" armature="0.04" actuatorfrcrange="-23 23"/>
                <geom size="0.04" fromto="0 -0.045 0 0 0.045 0"/>
                <geom class="geom_link" size="0.035" fromto="0 0 0 0 0 0.05"/>
                <body name="link_6" pos="0 0 0.0665">
                  <inertial mass="0.073" pos="5.64e-05 -4.3e-07 0.003656" fullinertia="6.94e-06 6.89e-06 9.67e-06 -4e-10 -3.16e-08 3e-10"/>
                  <!-- J6: axis -z; range +-2700 deg (DS; MDH +-720). Effort 18 N m (C2).
                       armature 0.02 (chosen, smaller motor). -->
                  <joint name="joint_6" class="axis_wrist" axis="0 0 -1" range="-47.12389 47.12389" armature="0.02" actuatorfrcrange="-18 18"/>
                  <geom type="cylinder" size="0.031 0.00675" pos="0 0 0.00675" material="racer5_flange"/>
                  <!-- Flange face: 0.0135 m above the J6 frame (LMS); 0.080 m from the wrist centre (DS d6). -->
                  <site name="attachment_site" pos="0 0 0.0135"/>
                  <!-- Payload: a point mass at the flange, 0 kg here; sim.load_model(payload_kg=...) sets it. -->
                  <body name="payload" pos="0 0 0.0135">
                    <inertial mass="0" pos="0 0 0" diaginertia="0 0 0"/>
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
    <!-- Direct joint torque (gear 1): the sim's controller writes the torque the drive delivers. -->
    <motor name="motor_1" class="axis_big" joint="joint_1"/>
    <motor name="motor_2" class="axis_big" joint="joint_2" ctrlrange="-178 178"/>
    <motor name="motor_3" class="axis_elbow" joint="joint_3"/>
    <motor name="motor_4" class="axis_wrist" joint="joint_4"/>
    <motor name="motor_5" class="axis_wrist" joint="joint_5" ctrlrange="-23 23"/>
    <motor name="motor_6" class="axis_wrist" joint="joint_6" ctrlrange="-18 18"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 -1.570796 0 1.570796 0"/>
  </keyframe>
</mujoco>
