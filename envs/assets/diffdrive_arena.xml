<!--
  Differential-drive robot of TurtleBot3-Burger scale in a walled arena.

  Robot numbers (TurtleBot3 Burger datasheet): wheel radius 0.033 m, track (wheel separation)
  0.160 m, top speed 0.22 m/s and 2.84 rad/s, mass about 1 kg, footprint about 0.18 m.

  Walls, static pillars, moving obstacles and the goal marker are added by envs/scene.py
  (with mujoco.MjSpec) from the scene configuration, so their number and size are config.

  Geom groups (the lidar casts against group 1 only):
    0 floor, 1 walls and obstacles, 2 robot, 3 goal marker.
  Collision filtering (contype/conaffinity): floor 0/1, wheels and caster 1/0, chassis sphere 2/0,
  walls and obstacles 0/2.  So wheels and caster touch only the floor and the chassis only the
  walls and obstacles; nothing else is even a candidate pair. envs/scene.py sets the chassis
  sphere's contype to 0 unless the scene's obstacle_contacts is on: collisions are then
  detected from distances alone (envs.nav_env.chassis_clearance).
-->
<mujoco model="diffdrive_arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.02" integrator="implicitfast" cone="pyramidal" iterations="4" ls_iterations="4">
    <flag eulerdamp="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <!-- mjx.ray indexes mat_rgba, which must not be empty: keep at least one material. -->
    <texture name="grid" type="2d" builtin="checker" rgb1="0.86 0.86 0.82" rgb2="0.78 0.78 0.74"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>
  <default>
    <geom solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <camera name="overhead" pos="0 0 6.5" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <geom name="floor" type="plane" size="10 10 0.1" material="floor"
          group="0" contype="0" conaffinity="1" condim="3" friction="1.0 0.005 0.0001"/>

    <body name="chassis" pos="0 0 0.033">
      <freejoint name="root"/>
      <!-- Body frame origin: mid-point of the wheel axle. The chassis sits behind the axle so
           the centre of mass lies between the wheels and the rear caster. -->
      <geom name="chassis_shell" type="capsule" size="0.09 0.03" pos="-0.032 0 0.09" mass="0.8"
            rgba="0.15 0.15 0.15 1" group="2" contype="0" conaffinity="0"/>
      <!-- Collision proxy of the chassis: one sphere, so each wall or obstacle adds one contact. -->
      <geom name="chassis" type="sphere" size="0.09" pos="-0.032 0 0.09" mass="0.02"
            rgba="0.15 0.15 0.15 0.2" group="2" contype="2" conaffinity="0" condim="3"/>
      <geom name="caster" type="sphere" size="0.015" pos="-0.1 0 -0.018" mass="0.01"
            rgba="0.5 0.5 0.5 1" group="2" contype="1" conaffinity="0" condim="1" priority="1"/>
      <site name="lidar" pos="-0.032 0 0.17" size="0.02" group="2"/>
      <body name="wheel_left" pos="0 0.08 0">
        <joint name="wheel_left" type="hinge" axis="0 1 0" damping="0.001" armature="0.005"/>
        <geom name="wheel_left" type="sphere" size="0.033" mass="0.05" rgba="0.1 0.1 0.6 1"
              group="2" contype="1" conaffinity="0" condim="3" priority="1" friction="1.0 0.005 0.0001"/>
      </body>
      <body name="wheel_right" pos="0 -0.08 0">
        <joint name="wheel_right" type="hinge" axis="0 1 0" damping="0.001" armature="0.005"/>
        <geom name="wheel_right" type="sphere" size="0.033" mass="0.05" rgba="0.1 0.1 0.6 1"
              group="2" contype="1" conaffinity="0" condim="3" priority="1" friction="1.0 0.005 0.0001"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="wheel_left" joint="wheel_left" kv="0.5" ctrlrange="-14 14"/>
    <velocity name="wheel_right" joint="wheel_right" kv="0.5" ctrlrange="-14 14"/>
  </actuator>
</mujoco>
