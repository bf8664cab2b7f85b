<!-- Banana: five yellow capsules along a gentle arc with brown tips. 190 mm end to end, 36 mm
     thick, 0.15 kg. -->
<mujoco>
  <asset>
    <material name="banana" rgba="0.95 0.82 0.2 1" specular="0.3"/>
    <material name="banana_tip" rgba="0.35 0.25 0.1 1"/>
  </asset>
  <custom>
    <numeric name="object_spawn_z" data="0.0185"/>
  </custom>
  <worldbody>
    <body name="object" pos="0 0 0.0185">
      <freejoint name="object_free"/>
      <geom type="capsule" fromto="-0.085 0.03 0 -0.05 0.008 0" size="0.014" mass="0.025" material="banana"
            friction="0.9 0.005 0.0001"/>
      <geom type="capsule" fromto="-0.05 0.008 0 -0.015 -0.004 0" size="0.0175" mass="0.035" material="banana"
            friction="0.9 0.005 0.0001"/>
      <geom type="capsule" fromto="-0.015 -0.004 0 0.02 -0.004 0" size="0.018" mass="0.035" material="banana"
            friction="0.9 0.005 0.0001"/>
      <geom type="capsule" fromto="0.02 -0.004 0 0.055 0.008 0" size="0.0175" mass="0.035" material="banana"
            friction="0.9 0.005 0.0001"/>
      <geom type="capsule" fromto="0.055 0.008 0 0.085 0.028 0" size="0.013" mass="0.02" material="banana"
            friction="0.9 0.005 0.0001"/>
      <geom type="sphere" pos="-0.088 0.032 0" size="0.006" mass="0.002" material="banana_tip"/>
      <geom type="capsule" fromto="0.085 0.028 0 0.097 0.037 0.002" size="0.005" mass="0.002" material="banana_tip"/>
    </body>
  </worldbody>
</mujoco>
