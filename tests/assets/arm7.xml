<!-- A 7-joint test arm: a serial chain of hinges with explicit inertials (tests only). -->
<mujoco model="arm7">
  <compiler angle="degree"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link1" pos="0 0 0.100">
      <joint name="j1" type="hinge" axis="0 0 1" range="-170 170" armature="0.0500" damping="0"/>
      <inertial pos="0 0 0.150" mass="6.0" diaginertia="0.04600 0.04600 0.01600"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.300" size="0.04" contype="0" conaffinity="0"/>
      <body name="link2" pos="0 0 0.300">
        <joint name="j2" type="hinge" axis="0 1 0" range="-170 170" armature="0.0250" damping="0"/>
        <inertial pos="0 0 0.200" mass="5.0" diaginertia="0.06767 0.06767 0.01350"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.400" size="0.04" contype="0" conaffinity="0"/>
        <body name="link3" pos="0 0 0.400">
          <joint name="j3" type="hinge" axis="0 0 1" range="-170 170" armature="0.0167" damping="0"/>
          <inertial pos="0 0 0.050" mass="3.0" diaginertia="0.00350 0.00350 0.00525"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.100" size="0.04" contype="0" conaffinity="0"/>
          <body name="link4" pos="0 0 0.100">
            <joint name="j4" type="hinge" axis="0 1 0" range="-170 170" armature="0.0125" damping="0"/>
            <inertial pos="0 0 0.175" mass="3.0" diaginertia="0.03162 0.03162 0.00850"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.350" size="0.04" contype="0" conaffinity="0"/>
            <body name="link5" pos="0 0 0.350">
              <joint name="j5" type="hinge" axis="0 0 1" range="-170 170" armature="0.0100" damping="0"/>
              <inertial pos="0 0 0.050" mass="1.5" diaginertia="0.00225 0.00225 0.00337"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.100" size="0.04" contype="0" conaffinity="0"/>
              <body name="link6" pos="0 0 0.100">
                <joint name="j6" type="hinge" axis="0 1 0" range="-170 170" armature="0.0083" damping="0"/>
                <inertial pos="0 0 0.050" mass="1.0" diaginertia="0.00183 0.00183 0.00275"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.100" size="0.04" contype="0" conaffinity="0"/>
                <body name="link7" pos="0 0 0.100">
                  <joint name="j7" type="hinge" axis="0 0 1" range="-170 170" armature="0.0071" damping="0"/>
                  <inertial pos="0 0 0.040" mass="0.5" diaginertia="0.00127 0.00127 0.00191"/>
                  <geom type="capsule" fromto="0 0 0 0 0 0.080" size="0.04" contype="0" conaffinity="0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" ctrlrange="-300 300"/>
    <motor joint="j2" ctrlrange="-300 300"/>
    <motor joint="j3" ctrlrange="-300 300"/>
    <motor joint="j4" ctrlrange="-300 300"/>
    <motor joint="j5" ctrlrange="-300 300"/>
    <motor joint="j6" ctrlrange="-300 300"/>
    <motor joint="j7" ctrlrange="-300 300"/>
  </actuator>
</mujoco>
