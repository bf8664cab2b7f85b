<!-- Screwdriver: a fat orange handle with a ribbed grip, a steel shaft and a flat tip. 200 mm long,
     handle 34 mm thick, 0.12 kg, most of it in the handle. The handle's contacts take rolling
     friction (condim 6; 0.5 mm, a rolling-resistance coefficient of about 0.03 for a rubber grip):
     without it the round handle, once nudged, rolled on at constant speed off the table. -->
<mujoco>
  <asset>
    <material name="screwdriver_handle" rgba="0.95 0.45 0.08 1" specular="0.4"/>
    <material name="screwdriver_grip" rgba="0.12 0.12 0.12 1"/>
    <material name="steel" rgba="0.75 0.77 0.8 1" specular="0.9" shininess="0.9"/>
  </asset>
  <custom>
    <numeric name="object_spawn_z" data="0.0172"/>
  </custom>
  <worldbody>
    <body name="object" pos="0 0 0.0172">
      <freejoint name="object_free"/>
      <geom name="screwdriver_handle" type="capsule" fromto="-0.085 0 0 -0.015 0 0" size="0.017" mass="0.09"
            material="screwdriver_handle" friction="1.0 0.005 0.0005" condim="6"/>
      <geom type="cylinder" fromto="-0.07 0 0 -0.03 0 0" size="0.0172" mass="0.005"
            material="screwdriver_grip" contype="0" conaffinity="0"/>
      <geom name="screwdriver_shaft" type="cylinder" fromto="-0.015 0 0 0.1 0 0" size="0.004" mass="0.022"
            material="steel"/>
      <geom name="screwdriver_tip" type="box" pos="0.104 0 0" size="0.005 0.0045 0.0012" mass="0.002"
            material="steel"/>
    </body>
  </worldbody>
</mujoco>
