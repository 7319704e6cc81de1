<!--
  bges/Point-v0: a point mass on a plane with a U-shaped trap between it and the goal.

  Written for predictable motion under MuJoCo >= 3 (see bges/envs/point.py), with side
  walls longer than the demo's (x 6 ... 14) so that a valley separates the trap from the
  way around it:
  * only the agent sphere and the three walls collide; the floor, the heading arrow and
    the goal marker are visual (contype = conaffinity = 0);
  * agent/wall contacts are frictionless (condim 1), so a contact force always points
    through the sphere centre, which lies on the rotation hinge: nothing can torque "rot";
  * the arrow is massless, so the hinge is decoupled from the slides, and the hinge is
    heavily damped: rotation can neither happen nor slow the body down;
  * viscous damping on the slides turns the motors into velocity control:
    mass 25, gear 2000, damping 125 => top speed 16 per second, time constant 0.2 s.
-->
<mujoco model="bges_point">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.02" integrator="RK4" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="480" offheight="480"/>
  </visual>
  <default>
    <joint limited="false" armature="0"/>
    <geom condim="1" contype="1" conaffinity="1" rgba="0.8 0.6 0.4 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.15 0.2 0.25" rgb2="0.3 0.35 0.4"
             width="256" height="256"/>
    <material name="floor_mat" texture="grid" texrepeat="20 20" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="12 0 30" dir="0 0 -1" diffuse="0.9 0.9 0.9"/>
    <geom name="floor" type="plane" pos="12 0 0" size="40 40 0.1" material="floor_mat"
          contype="0" conaffinity="0"/>

    <!-- the trap: back wall and two long side walls (x 6 ... 14), opening towards the start (-x) -->
    <geom name="wall_back" type="box" pos="14 0 1" size="0.3 2 2" rgba="0.55 0.55 0.6 1"/>
    <geom name="wall_left" type="box" pos="10 2 1" size="4 0.3 2" rgba="0.55 0.55 0.6 1"/>
    <geom name="wall_right" type="box" pos="10 -2 1" size="4 0.3 2" rgba="0.55 0.55 0.6 1"/>

    <!-- goal marker, never collides -->
    <geom name="goal" type="cylinder" pos="25 0 0.02" size="0.6 0.02" rgba="0.2 0.8 0.2 1"
          contype="0" conaffinity="0"/>

    <body name="agent" pos="0 0 0.5">
      <camera name="track" mode="trackcom" pos="0 -12 14" xyaxes="1 0 0 0 0.76 0.65"/>
      <joint name="slide_x" type="slide" axis="1 0 0" damping="125"/>
      <joint name="slide_y" type="slide" axis="0 1 0" damping="125"/>
      <joint name="rot" type="hinge" axis="0 0 1" damping="1000" armature="10"/>
      <geom name="agent_sphere" type="sphere" size="0.5" mass="25"/>
      <geom name="agent_arrow" type="box" pos="0.9 0 0" size="0.5 0.1 0.1" mass="0"
            contype="0" conaffinity="0" rgba="0.9 0.3 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="force_x" joint="slide_x" gear="2000" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="force_y" joint="slide_y" gear="2000" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
