<!-- Peg-in-hole: a 30 mm cube peg (0.06 kg) and a fixture with a 35 mm square hole, 35 mm deep,
     5 mm wider than the peg, whose mouth is chamfered at 45 degrees over its top 10 mm: a peg
     brought down within 12.5 mm of the hole's axis meets the chamfer and can slide in. The
     chamfer is smooth (its friction, by priority, is the contact's), so that a peg pressed onto
     it slides rather than sticks. The fixture is a mocap body, so that each episode can place it. -->
<mujoco>
  <asset>
    <material name="peg" rgba="0.15 0.6 0.3 1" specular="0.4"/>
    <material name="fixture" rgba="0.25 0.35 0.75 1"/>
  </asset>
  <custom>
    <numeric name="object_spawn_z" data="0.0151"/>
    <!-- The hole, in the fixture's frame: its half width below the chamfer and the height of the
         fixture's top. The success criterion's 10 mm depth puts the peg's bottom below the
         chamfer, in the hole itself. -->
    <numeric name="hole_half_width" data="0.0175"/>
    <numeric name="fixture_top_z" data="0.035"/>
  </custom>
  <default>
    <default class="chamfer">
      <geom type="box" material="fixture" priority="1" friction="0.3 0.005 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object" pos="0 0 0.0151">
      <freejoint name="object_free"/>
      <geom name="peg" type="box" size="0.015 0.015 0.015" mass="0.06" material="peg"
            friction="1.0 0.005 0.0001"/>
    </body>
    <body name="fixture" mocap="true" pos="0 0.12 0">
      <!-- The walls up to the chamfer's foot, 25 mm high. -->
      <geom name="fixture_north" type="box" pos="0 0.0275 0.0125" size="0.0375 0.01 0.0125" material="fixture"/>
      <geom name="fixture_south" type="box" pos="0 -0.0275 0.0125" size="0.0375 0.01 0.0125" material="fixture"/>
      <geom name="fixture_east" type="box" pos="0.0275 0 0.0125" size="0.01 0.0175 0.0125" material="fixture"/>
      <geom name="fixture_west" type="box" pos="-0.0275 0 0.0125" size="0.01 0.0175 0.0125" material="fixture"/>
      <!-- The rim outside the chamfer, from 27.5 to 37.5 mm off the axis, 25 to 35 mm high. -->
      <geom name="rim_north" type="box" pos="0 0.0325 0.03" size="0.0375 0.005 0.005" material="fixture"/>
      <geom name="rim_south" type="box" pos="0 -0.0325 0.03" size="0.0375 0.005 0.005" material="fixture"/>
      <geom name="rim_east" type="box" pos="0.0325 0 0.03" size="0.005 0.0275 0.005" material="fixture"/>
      <geom name="rim_west" type="box" pos="-0.0325 0 0.03" size="0.005 0.0275 0.005" material="fixture"/>
      <!-- The chamfer: one box a side, turned 45 degrees, its top face running from the hole's
           edge at 25 mm to the rim at 35 mm; the rest of each box lies inside the wall and rim. -->
      <geom name="chamfer_north" class="chamfer" pos="0 0.02505 0.02745" size="0.0275 0.00707 0.0036" zaxis="0 -1 1"/>
      <geom name="chamfer_south" class="chamfer" pos="0 -0.02505 0.02745" size="0.0275 0.00707 0.0036" zaxis="0 1 1"/>
      <geom name="chamfer_east" class="chamfer" pos="0.02505 0 0.02745" size="0.00707 0.0275 0.0036" zaxis="-1 0 1"/>
      <geom name="chamfer_west" class="chamfer" pos="-0.02505 0 0.02745" size="0.00707 0.0275 0.0036" zaxis="1 0 1"/>
    </body>
  </worldbody>
</mujoco>
