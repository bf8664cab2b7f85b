<!-- Peg-in-hole: a 30 mm cube peg (0.06 kg) and a fixture with a 35 mm square hole, 35 mm deep,
     5 mm wider than the peg. The fixture is a mocap body, so that each episode can place it. -->
<mujoco>
  <asset>
    <material name="peg" rgba="0.15 0.6 0.3 1" specular="0.4"/>
    <material name="fixture" rgba="0.25 0.35 0.75 1"/>
  </asset>
  <custom>
    <numeric name="object_spawn_z" data="0.0151"/>
    <!-- The hole, in the fixture's frame: its half width and the height of the fixture's top. -->
    <numeric name="hole_half_width" data="0.0175"/>
    <numeric name="fixture_top_z" data="0.035"/>
  </custom>
  <worldbody>
    <body name="object" pos="0 0 0.0151">
      <freejoint name="object_free"/>
      <geom name="peg" type="box" size="0.015 0.015 0.015" mass="0.06" material="peg"
            friction="1.0 0.005 0.0001"/>
    </body>
    <body name="fixture" mocap="true" pos="0 0.12 0">
      <geom name="fixture_north" type="box" pos="0 0.0275 0.0175" size="0.0375 0.01 0.0175" material="fixture"/>
      <geom name="fixture_south" type="box" pos="0 -0.0275 0.0175" size="0.0375 0.01 0.0175" material="fixture"/>
      <geom name="fixture_east" type="box" pos="0.0275 0 0.0175" size="0.01 0.0175 0.0175" material="fixture"/>
      <geom name="fixture_west" type="box" pos="-0.0275 0 0.0175" size="0.01 0.0175 0.0175" material="fixture"/>
    </body>
  </worldbody>
</mujoco>
