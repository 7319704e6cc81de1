<!--
  bges/Quadruped-v0: a four-legged ant (torso + 4 three-segment legs, 8 hinge motors,
  gear 50) with a U-shaped wall trap between its start and the goal at (15, 0).

  14 bodies including the world body (world, torso, 4 x [hip, thigh, shin]); the
  observation's contact-force block is data.cfrc_ext of all 14 bodies = 84 numbers.
  The walls are static geoms of the world body, not bodies.
-->
<mujoco model="bges_quadruped">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="RK4"/>
  <visual>
    <global offwidth="480" offheight="480"/>
  </visual>
  <default>
    <joint limited="true" armature="1" damping="1"/>
    <geom contype="1" conaffinity="0" condim="3" density="5" friction="1 0.5 0.5"
          margin="0.01" rgba="0.8 0.6 0.4 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="50"/>
    <default class="limb">
      <geom type="capsule" size="0.08"/>
    </default>
    <default class="wall">
      <geom type="box" conaffinity="1" rgba="0.55 0.55 0.6 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.15 0.2 0.25" rgb2="0.3 0.35 0.4"
             width="256" height="256"/>
    <material name="floor_mat" texture="grid" texrepeat="40 40" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 20" dir="0 0 -1" diffuse="0.9 0.9 0.9"/>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" material="floor_mat"
          conaffinity="1"/>

    <!-- the trap, opening towards the start (-x) -->
    <geom name="wall_back" class="wall" pos="5 0 3" size="0.3 2 3"/>
    <geom name="wall_left" class="wall" pos="4.5 1.7 3" size="0.5 0.3 3"/>
    <geom name="wall_right" class="wall" pos="4.5 -1.7 3" size="0.5 0.3 3"/>

    <!-- goal marker, never collides -->
    <geom name="goal" type="cylinder" pos="15 0 0.02" size="0.5 0.02" rgba="0.2 0.8 0.2 1"
          contype="0" conaffinity="0"/>

    <body name="torso" pos="0 0 0.75">
      <camera name="track" mode="trackcom" pos="0 -4 1" xyaxes="1 0 0 0 0.25 1"/>
      <joint name="root" type="free" limited="false" armature="0" damping="0" margin="0.01"/>
      <geom name="torso_geom" type="sphere" size="0.25"/>

      <!-- legs: hip segment fixed to the torso, thigh on a vertical hip hinge, shin on a
           knee ("ankle") hinge perpendicular to the leg direction -->
      <body name="fl_hip" pos="0 0 0">
        <geom name="fl_hip_geom" class="limb" fromto="0 0 0 0.2 0.2 0"/>
        <body name="fl_thigh" pos="0.2 0.2 0">
          <joint name="fl_hip_joint" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="fl_thigh_geom" class="limb" fromto="0 0 0 0.2 0.2 0"/>
          <body name="fl_shin" pos="0.2 0.2 0">
            <joint name="fl_knee_joint" type="hinge" axis="-1 1 0" range="30 70"/>
            <geom name="fl_shin_geom" class="limb" fromto="0 0 0 0.4 0.4 0"/>
          </body>
        </body>
      </body>
      <body name="fr_hip" pos="0 0 0">
        <geom name="fr_hip_geom" class="limb" fromto="0 0 0 -0.2 0.2 0"/>
        <body name="fr_thigh" pos="-0.2 0.2 0">
          <joint name="fr_hip_joint" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="fr_thigh_geom" class="limb" fromto="0 0 0 -0.2 0.2 0"/>
          <body name="fr_shin" pos="-0.2 0.2 0">
            <joint name="fr_knee_joint" type="hinge" axis="1 1 0" range="-70 -30"/>
            <geom name="fr_shin_geom" class="limb" fromto="0 0 0 -0.4 0.4 0"/>
          </body>
        </body>
      </body>
      <body name="bl_hip" pos="0 0 0">
        <geom name="bl_hip_geom" class="limb" fromto="0 0 0 -0.2 -0.2 0"/>
        <body name="bl_thigh" pos="-0.2 -0.2 0">
          <joint name="bl_hip_joint" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="bl_thigh_geom" class="limb" fromto="0 0 0 -0.2 -0.2 0"/>
          <body name="bl_shin" pos="-0.2 -0.2 0">
            <joint name="bl_knee_joint" type="hinge" axis="-1 1 0" range="-70 -30"/>
            <geom name="bl_shin_geom" class="limb" fromto="0 0 0 -0.4 -0.4 0"/>
          </body>
        </body>
      </body>
      <body name="br_hip" pos="0 0 0">
        <geom name="br_hip_geom" class="limb" fromto="0 0 0 0.2 -0.2 0"/>
        <body name="br_thigh" pos="0.2 -0.2 0">
          <joint name="br_hip_joint" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="br_thigh_geom" class="limb" fromto="0 0 0 0.2 -0.2 0"/>
          <body name="br_shin" pos="0.2 -0.2 0">
            <joint name="br_knee_joint" type="hinge" axis="1 1 0" range="30 70"/>
            <geom name="br_shin_geom" class="limb" fromto="0 0 0 0.4 -0.4 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="fl_hip_motor" joint="fl_hip_joint"/>
    <motor name="fl_knee_motor" joint="fl_knee_joint"/>
    <motor name="fr_hip_motor" joint="fr_hip_joint"/>
    <motor name="fr_knee_motor" joint="fr_knee_joint"/>
    <motor name="bl_hip_motor" joint="bl_hip_joint"/>
    <motor name="bl_knee_motor" joint="bl_knee_joint"/>
    <motor name="br_hip_motor" joint="br_hip_joint"/>
    <motor name="br_knee_motor" joint="br_knee_joint"/>
  </actuator>
</mujoco>
