<!--
  Holybro X500 V2 class PX4 quadrotor (quad X), one free rigid body.
  Every number is sourced line by line in README.md (same folder).
  Frame: body x forward, y left, z up (FLU); the body origin is the centre of mass.
  Rotor thrust and torque are NOT actuators: lpac_physics.physics applies them as world-frame
  wrenches through data.xfrc_applied, vectorised over a swarm. The rotor sites only mark where the
  rotors are (rotor_0 front-right CCW, rotor_1 rear-left CCW, rotor_2 front-left CW,
  rotor_3 rear-right CW, PX4 numbering).
-->
<mujoco model="x500">
  <default>
    <default class="x500">
      <default class="x500_visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0" rgba="0.15 0.15 0.15 1"/>
        <default class="x500_prop">
          <geom type="cylinder" size="0.14 0.002" rgba="0.3 0.3 0.35 0.5"/>
        </default>
      </default>
      <default class="x500_collision">
        <geom type="box" contype="1" conaffinity="1" group="3" density="0" friction="0.8 0.005 0.0001"
              condim="3"/>
      </default>
      <site group="4" size="0.01"/>
    </default>
  </default>

  <worldbody>
    <body name="x500" pos="0 0 0.229" childclass="x500">
      <freejoint name="x500_free"/>
      <inertial pos="0 0 0" mass="2.0643077" diaginertia="0.02389094 0.02389094 0.04399995"/>
      <!-- Collision hull: one box enclosing frame, prop disks and landing gear (cheap contacts). -->
      <geom name="hull" class="x500_collision" size="0.315 0.315 0.1445" pos="0 0 -0.0845"/>
      <!-- Visuals: central plate, arms, motors, prop disks, landing gear. -->
      <geom name="plate" type="box" class="x500_visual" size="0.07 0.07 0.025" pos="0 0 0.005"/>
      <geom name="arm_0" class="x500_visual" size="0.009" fromto="0 0 0.03 0.174 -0.174 0.03"/>
      <geom name="arm_1" class="x500_visual" size="0.009" fromto="0 0 0.03 -0.174 0.174 0.03"/>
      <geom name="arm_2" class="x500_visual" size="0.009" fromto="0 0 0.03 0.174 0.174 0.03"/>
      <geom name="arm_3" class="x500_visual" size="0.009" fromto="0 0 0.03 -0.174 -0.174 0.03"/>
      <geom name="prop_0" class="x500_prop" pos="0.174 -0.174 0.058" rgba="0.8 0.2 0.2 0.5"/>
      <geom name="prop_1" class="x500_prop" pos="-0.174 0.174 0.058"/>
      <geom name="prop_2" class="x500_prop" pos="0.174 0.174 0.058" rgba="0.8 0.2 0.2 0.5"/>
      <geom name="prop_3" class="x500_prop" pos="-0.174 -0.174 0.058"/>
      <geom name="leg_l" class="x500_visual" size="0.0075" fromto="0 0.098 -0.02 0 0.132 -0.221"/>
      <geom name="leg_r" class="x500_visual" size="0.0075" fromto="0 -0.098 -0.02 0 -0.132 -0.221"/>
      <geom name="skid_l" class="x500_visual" size="0.0075" fromto="-0.125 0.132 -0.221 0.125 0.132 -0.221"/>
      <geom name="skid_r" class="x500_visual" size="0.0075" fromto="-0.125 -0.132 -0.221 0.125 -0.132 -0.221"/>
      <site name="imu" pos="0 0 0"/>
      <site name="rotor_0" pos="0.174 -0.174 0.058"/>
      <site name="rotor_1" pos="-0.174 0.174 0.058"/>
      <site name="rotor_2" pos="0.174 0.174 0.058"/>
      <site name="rotor_3" pos="-0.174 -0.174 0.058"/>
      <!-- Downward camera: a MuJoCo camera looks along its -z axis, so the identity orientation
           looks straight down; image right = body x, image up = body y. fovy = 2 atan(1.6). -->
      <site name="camera" pos="0 0 0"/>
      <camera name="down" pos="0 0 0" fovy="115.989" resolution="256 256"/>
    </body>
  </worldbody>
</mujoco>
