<!-- Hammer: a wooden handle with a steel head across its far end. 220 mm long, head 80 mm wide,
     0.35 kg with the centre of mass near the head. -->
<mujoco>
  <asset>
    <material name="hammer_wood" rgba="0.7 0.5 0.3 1"/>
    <material name="hammer_head" rgba="0.3 0.32 0.35 1" specular="0.8" shininess="0.8"/>
  </asset>
  <custom>
    <numeric name="object_spawn_z" data="0.0152"/>
  </custom>
  <worldbody>
    <body name="object" pos="0 0 0.0152">
      <freejoint name="object_free"/>
      <geom name="hammer_handle" type="box" size="0.085 0.013 0.012" pos="-0.025 0 -0.003" mass="0.09"
            material="hammer_wood" friction="1.0 0.005 0.0001"/>
      <geom name="hammer_head" type="box" size="0.015 0.04 0.015" pos="0.075 0 0" mass="0.24"
            material="hammer_head"/>
      <geom name="hammer_face" type="cylinder" fromto="0.075 0.04 0 0.075 0.048 0" size="0.012" mass="0.01"
            material="hammer_head"/>
    </body>
  </worldbody>
</mujoco>
