<!--
  Toyota HSR mobile base, written from primitives (no third-party meshes).

  Public figures: base diameter 430 mm, ~37 kg, top speed 0.8 km/h (0.222 m/s); drive wheels of
  radius 0.04 m at x = -0.11 m, y = +-0.133 m from the base centre, limited to 20.8 rad/s and
  11.07 N m. The real base is omnidirectional; this model is a differential drive (a conservative
  restriction of it).

  Frame: the root body's origin is the drive-axle midpoint at axle height (z = 0.04 m), so the
  freejoint's x, y are the unicycle point and the base centre is 0.11 m ahead of it.
  Contacts are enabled only through the explicit <pair> elements of scene.xml: every geom here has
  contype = conaffinity = 0.
-->
<mujoco model="hsr_base">
  <default>
    <default class="hsr">
      <geom contype="0" conaffinity="0"/>
      <default class="hsr_visual">
        <geom group="1" density="0" rgba="0.92 0.92 0.92 1"/>
      </default>
      <default class="hsr_collision">
        <geom group="3" density="0" rgba="0.8 0.2 0.2 0.3"/>
      </default>
      <!-- wheel servo: torque = kv (target - speed), clipped to +-11.07 N m. Armature (motor and
           gearbox inertia seen at the wheel) 0.03 kg m^2 keeps this servo stable under Euler
           (kv dt / inertia < 2 even with a wheel off the floor, for dt <= 0.01 s) and lets kv be 5:
           steady turning needs a differential torque to carry the yaw moment of the lateral force
           on the CoM (0.11 m ahead of the axle), and kv = 5 holds the resulting yaw-rate deficit
           near 1 % (kv = 2 with armature 0.01: 2.2 %). -->
      <default class="hsr_wheel">
        <joint type="hinge" axis="0 1 0" armature="0.03" damping="0" frictionloss="0"/>
        <velocity kv="5" ctrlrange="-20.8 20.8" forcerange="-11.07 11.07"
                  ctrllimited="true" forcelimited="true"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="hsr_base" pos="0 0 0.04" childclass="hsr">
      <freejoint name="hsr_root"/>
      <!-- 35 kg body (+ 2 x 1 kg wheels = 37 kg); CoM at the base centre, 0.15 m above the floor. -->
      <inertial pos="0.11 0 0.11" mass="35" diaginertia="0.667 0.667 0.809"/>

      <!-- collision: a sphere of the base radius centred 0.30 m above the floor. Against vertical
           wall planes and the vertical human capsule its distance is the horizontal distance of
           a 0.215 m disc, and sphere pairs are the cheapest in MJX. -->
      <geom name="base_collision" class="hsr_collision" type="sphere" size="0.215"
            pos="0.11 0 0.26"/>

      <!-- visuals -->
      <geom name="base_visual" class="hsr_visual" type="cylinder" size="0.215 0.125"
            pos="0.11 0 0.14"/>
      <geom name="bumper_visual" class="hsr_visual" type="cylinder" size="0.217 0.015"
            pos="0.11 0 0.04" rgba="0.2 0.2 0.2 1"/>
      <geom name="torso_visual" class="hsr_visual" type="cylinder" size="0.06 0.30"
            pos="0.08 0 0.56"/>
      <geom name="head_visual" class="hsr_visual" type="box" size="0.09 0.11 0.07"
            pos="0.10 0 0.93" rgba="0.15 0.15 0.15 1"/>
      <geom name="front_marker" class="hsr_visual" type="box" size="0.03 0.05 0.005"
            pos="0.28 0 0.27" rgba="0.1 0.4 0.9 1"/>

      <!-- passive frictionless casters (rigid spheres sliding on the floor): one near the front,
           one behind the axle so that the base cannot tip back when the wheels saturate. -->
      <geom name="caster_front" class="hsr_collision" type="sphere" size="0.02"
            pos="0.26 0 -0.02"/>
      <geom name="caster_rear" class="hsr_collision" type="sphere" size="0.02"
            pos="-0.08 0 -0.02"/>

      <body name="wheel_l" pos="0 0.133 0">
        <joint name="wheel_l" class="hsr_wheel"/>
        <inertial pos="0 0 0" mass="1" diaginertia="0.00064 0.00064 0.00064"/>
        <geom name="wheel_l_geom" class="hsr_collision" type="sphere" size="0.04"/>
        <geom name="wheel_l_visual" class="hsr_visual" type="cylinder" size="0.04 0.015"
              zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
      </body>
      <body name="wheel_r" pos="0 -0.133 0">
        <joint name="wheel_r" class="hsr_wheel"/>
        <inertial pos="0 0 0" mass="1" diaginertia="0.00064 0.00064 0.00064"/>
        <geom name="wheel_r_geom" class="hsr_collision" type="sphere" size="0.04"/>
        <geom name="wheel_r_visual" class="hsr_visual" type="cylinder" size="0.04 0.015"
              zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="wheel_l_vel" joint="wheel_l" class="hsr_wheel"/>
    <velocity name="wheel_r_vel" joint="wheel_r" class="hsr_wheel"/>
  </actuator>
</mujoco>
