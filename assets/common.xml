<!-- Shared by every JIF bench scene: physics options, rendering quality, the table, the lights and
     the two fixed side cameras. Units: metres, kilograms, seconds, radians. The table top is the
     plane z = 0 and the workspace is centred on the world origin. -->
<mujoco>
  <compiler angle="radian" autolimits="true"/>
  <!-- autoreset is disabled so that a simulation that blows up is reported, never silently reset. -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10">
    <flag autoreset="disable"/>
  </option>
  <!-- Shadows and multisampling off: they cost ~27 ms a frame on llvmpipe at any size. -->
  <visual>
    <global offwidth="512" offheight="512"/>
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="6" numquads="1"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05"/>
    <map znear="0.005" zfar="20"/>
  </visual>
  <statistic center="0 0 0.1" extent="0.6"/>

  <asset>
    <material name="floor" rgba="0.3 0.31 0.33 1"/>
    <material name="wall" rgba="0.62 0.68 0.74 1"/>
    <material name="table" rgba="0.74 0.64 0.5 1"/>
    <material name="table_leg" rgba="0.35 0.3 0.26 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.4 0.3 1.5" dir="-0.25 -0.2 -1" directional="true" castshadow="false"
           diffuse="0.45 0.45 0.45"/>
    <!-- A plain room: boxes, not a textured plane and a skybox, which cost ~0.4 ms a frame on llvmpipe. -->
    <geom name="floor" type="box" pos="0 0 -0.76" size="2.5 2.5 0.01" material="floor" contype="0" conaffinity="0"/>
    <geom name="wall_back" type="box" pos="-1.5 0 0.5" size="0.01 2.5 1.5" material="wall" contype="0" conaffinity="0"/>
    <geom name="wall_left" type="box" pos="0 1.5 0.5" size="2.5 0.01 1.5" material="wall" contype="0" conaffinity="0"/>
    <geom name="wall_right" type="box" pos="0 -1.5 0.5" size="2.5 0.01 1.5" material="wall" contype="0" conaffinity="0"/>
    <body name="table">
      <geom name="table_top" type="box" pos="0 0 -0.02" size="0.45 0.45 0.02" material="table"
            friction="0.8 0.005 0.0001"/>
      <geom type="box" pos="0.4 0.4 -0.39" size="0.02 0.02 0.35" material="table_leg" contype="0" conaffinity="0"/>
      <geom type="box" pos="0.4 -0.4 -0.39" size="0.02 0.02 0.35" material="table_leg" contype="0" conaffinity="0"/>
      <geom type="box" pos="-0.4 0.4 -0.39" size="0.02 0.02 0.35" material="table_leg" contype="0" conaffinity="0"/>
      <geom type="box" pos="-0.4 -0.4 -0.39" size="0.02 0.02 0.35" material="table_leg" contype="0" conaffinity="0"/>
    </body>
    <body name="workspace_center" pos="0 0 0.1"/>
    <!-- The two side views, looking at the workspace centre: one from the front left, one from the right. -->
    <camera name="side_left" pos="0.46 0.36 0.46" mode="targetbody" target="workspace_center" fovy="50"/>
    <camera name="side_right" pos="0.08 -0.55 0.44" mode="targetbody" target="workspace_center" fovy="50"/>
  </worldbody>
</mujoco>
