<!--
  The HSR lab scene: floor, four corridor walls (planes), the HSR base and a mocap human.

  Collisions happen only through the explicit pairs below (every geom has contype = conaffinity = 0),
  because MJX computes every contact slot at every step: floor-wheel (x2, with friction),
  floor-caster (x2, frictionless), base-human (frictionless) and base-wall (x4, frictionless), all
  plane-sphere or sphere-capsule, the cheapest pairs MJX has.

  Corridor defaults: x in [-1, 6], y in [-1.5, 1.5]; cbfkit_mj.hsr.scene.build_model moves the
  walls, resizes the humans and sets the timestep per scenario, and copies this robot and this
  human (with their pairs, and a base-base pair per two robots) into a scene of M robots and
  H humans.
-->
<mujoco model="hsr_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="Euler" solver="Newton" cone="pyramidal" jacobian="dense"
          iterations="8" ls_iterations="8" tolerance="1e-8">
    <!-- one small kinematic tree: constraint islands only cost time -->
    <flag island="disable"/>
  </option>
  <size memory="1M"/>
  <statistic center="2 0 0.5" extent="4"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.75 0.75 0.78" rgb2="0.65 0.65 0.68"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
    <material name="wall" rgba="0.55 0.6 0.7 0.35"/>
  </asset>

  <include file="hsr_base.xml"/>
  <include file="human.xml"/>

  <worldbody>
    <light name="sun" pos="2 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.5" material="grid" contype="0" conaffinity="0"/>
    <!-- walls: plane normals (local +z) point into the corridor -->
    <geom name="wall_xmin" type="plane" pos="-1 0 0.5" zaxis="1 0 0" size="0.5 1.5 0.1"
          material="wall" contype="0" conaffinity="0"/>
    <geom name="wall_xmax" type="plane" pos="6 0 0.5" zaxis="-1 0 0" size="0.5 1.5 0.1"
          material="wall" contype="0" conaffinity="0"/>
    <geom name="wall_ymin" type="plane" pos="2.5 -1.5 0.5" zaxis="0 1 0" size="3.5 0.5 0.1"
          material="wall" contype="0" conaffinity="0"/>
    <geom name="wall_ymax" type="plane" pos="2.5 1.5 0.5" zaxis="0 -1 0" size="3.5 0.5 0.1"
          material="wall" contype="0" conaffinity="0"/>
  </worldbody>

  <contact>
    <pair name="floor_wheel_l" geom1="floor" geom2="wheel_l_geom" condim="3"
          friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="floor_wheel_r" geom1="floor" geom2="wheel_r_geom" condim="3"
          friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="floor_caster_front" geom1="floor" geom2="caster_front" condim="1"/>
    <pair name="floor_caster_rear" geom1="floor" geom2="caster_rear" condim="1"/>
    <pair name="base_human" geom1="base_collision" geom2="human_geom" condim="1"/>
    <pair name="base_wall_xmin" geom1="wall_xmin" geom2="base_collision" condim="1"/>
    <pair name="base_wall_xmax" geom1="wall_xmax" geom2="base_collision" condim="1"/>
    <pair name="base_wall_ymin" geom1="wall_ymin" geom2="base_collision" condim="1"/>
    <pair name="base_wall_ymax" geom1="wall_ymax" geom2="base_collision" condim="1"/>
  </contact>
</mujoco>
