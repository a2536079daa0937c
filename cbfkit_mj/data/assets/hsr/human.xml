<!--
  A human as a mocap body: a vertical capsule whose radius is set per scenario
  (cbfkit_mj.hsr.scene.build_model(human_radii=...); default 0.25 m). Its axis runs from
  z = 0.20 m to 1.45 m, so the base's collision sphere (centre 0.30 m above the floor) meets it at
  exactly the horizontal centre distance. Mocap bodies are moved by setting mocap_pos.
-->
<mujoco model="human">
  <worldbody>
    <body name="human" mocap="true" pos="2 0 0">
      <geom name="human_geom" type="capsule" fromto="0 0 0.20 0 0 1.45" size="0.25"
            contype="0" conaffinity="0" rgba="0.95 0.55 0.2 0.8"/>
      <geom name="human_head" type="sphere" pos="0 0 1.62" size="0.11"
            contype="0" conaffinity="0" group="1" rgba="0.9 0.75 0.6 1"/>
    </body>
  </worldbody>
</mujoco>
