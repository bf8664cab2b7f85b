<!-- Eggplant: a purple ellipsoid, a little flattened so that it rests on its side, with a green
     calyx and stem. 160 mm long, 56 mm across, 0.25 kg. The in-distribution object of the paper. -->
<mujoco>
  <asset>
    <material name="eggplant" rgba="0.3 0.1 0.38 1" specular="0.6" shininess="0.6"/>
    <material name="calyx" rgba="0.25 0.45 0.18 1"/>
  </asset>
  <custom>
    <!-- Height of the body frame above the table at which the object is spawned (metres). -->
    <numeric name="object_spawn_z" data="0.0255"/>
  </custom>
  <worldbody>
    <body name="object" pos="0 0 0.0255">
      <freejoint name="object_free"/>
      <geom name="eggplant_body" type="ellipsoid" size="0.065 0.028 0.025" pos="-0.012 0 0" mass="0.22"
            material="eggplant" friction="1.0 0.005 0.0001"/>
      <geom name="eggplant_calyx" type="ellipsoid" size="0.014 0.019 0.018" pos="0.05 0 0" mass="0.02"
            material="calyx"/>
      <geom name="eggplant_stem" type="capsule" fromto="0.062 0 0 0.085 0 0.004" size="0.005" mass="0.01"
            material="calyx"/>
    </body>
  </worldbody>
</mujoco>
