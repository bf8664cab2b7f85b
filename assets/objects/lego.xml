<!-- Lego: an oversized red 2x4 brick with eight studs. 96 x 48 x 34 mm (studs included), 0.08 kg:
     light and boxy. -->
<mujoco>
  <asset>
    <material name="lego" rgba="0.82 0.1 0.1 1" specular="0.5" shininess="0.5"/>
  </asset>
  <custom>
    <numeric name="object_spawn_z" data="0.0146"/>
  </custom>
  <worldbody>
    <body name="object" pos="0 0 0.0146">
      <freejoint name="object_free"/>
      <geom name="lego_brick" type="box" size="0.048 0.024 0.0145" mass="0.075" material="lego"
            friction="0.8 0.005 0.0001"/>
      <geom type="cylinder" pos="-0.036 -0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="-0.012 -0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="0.012 -0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="0.036 -0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="-0.036 0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="-0.012 0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="0.012 0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
      <geom type="cylinder" pos="0.036 0.012 0.0175" size="0.0075 0.003" mass="0.0006" material="lego"/>
    </body>
  </worldbody>
</mujoco>
