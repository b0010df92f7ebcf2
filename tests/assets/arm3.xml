<!-- A 3-joint test arm: a serial chain of hinges with explicit inertials (tests only). -->
<mujoco model="arm3">
  <compiler angle="degree"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link1" pos="0 0 0.100">
      <joint name="j1" type="hinge" axis="1 0 0" range="-170 170" armature="0.0500" damping="0"/>
      <inertial pos="0 0 0.150" mass="4.0" diaginertia="0.03100 0.03100 0.01100"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.300" size="0.04" contype="0" conaffinity="0"/>
      <body name="link2" pos="0 0 0.300">
        <joint name="j2" type="hinge" axis="0 1 0" range="-170 170" armature="0.0250" damping="0"/>
        <inertial pos="0 0 0.200" mass="3.0" diaginertia="0.04100 0.04100 0.00850"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.400" size="0.04" contype="0" conaffinity="0"/>
        <body name="link3" pos="0 0 0.400">
          <joint name="j3" type="hinge" axis="0 1 0" range="-170 170" armature="0.0167" damping="0"/>
          <inertial pos="0 0 0.150" mass="1.5" diaginertia="0.01225 0.01225 0.00475"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.300" size="0.04" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" ctrlrange="-300 300"/>
    <motor joint="j2" ctrlrange="-300 300"/>
    <motor joint="j3" ctrlrange="-300 300"/>
  </actuator>
</mujoco>
