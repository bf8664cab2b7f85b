<!-- The human hand: a free-floating, skin-coloured right hand that pinches between thumb and index
     finger. Its wrist is driven like the robot's base (x, y, z slides and a yaw hinge, joint names
     shared with the robot so that one controller serves both), and its origin is the point between
     the two fingertips. The index (pad_left, at +y) and thumb (pad_right, at -y) swing on a knuckle
     hinge; 0 is open (85 mm between the pads), 0.66 closes them. The fingertip caps carry the same
     tactile grid as the robot's pads. Middle, ring and little fingers are curled and visual only. -->
<mujoco>
  <default>
    <default class="hand">
      <joint damping="2" armature="0.05"/>
      <geom material="skin" friction="1.3 0.01 0.0005" solref="0.004 1" condim="4"/>
      <default class="hand_visual">
        <geom contype="0" conaffinity="0" mass="0"/>
      </default>
      <default class="hand_digit">
        <joint type="hinge" range="0 0.72" damping="0.15" armature="0.002"/>
        <geom type="capsule" size="0.0095"/>
      </default>
      <default class="hand_pad">
        <geom type="box" size="0.012 0.016 0.002" pos="0 0 -0.002" material="fingertip_cap"
              friction="1.5 0.01 0.0005"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="skin" rgba="0.89 0.68 0.56 1" specular="0.15"/>
    <material name="skin_dark" rgba="0.8 0.58 0.47 1"/>
    <material name="nail" rgba="0.95 0.82 0.78 1"/>
    <material name="fingertip_cap" rgba="0.75 0.5 0.42 1"/>
    <material name="sleeve" rgba="0.2 0.32 0.5 1"/>
  </asset>

  <worldbody>
    <body name="ee" childclass="hand" pos="0 0 0" gravcomp="1">
      <joint name="ee_x" type="slide" axis="1 0 0" range="-0.3 0.3"/>
      <joint name="ee_y" type="slide" axis="0 1 0" range="-0.3 0.3"/>
      <joint name="ee_z" type="slide" axis="0 0 1" range="-0.02 0.45"/>
      <joint name="ee_yaw" type="hinge" axis="0 0 1" range="-3.3 3.3" armature="0.005"/>
      <inertial pos="-0.04 0 0.11" mass="0.9" diaginertia="0.005 0.005 0.003"/>
      <site name="tcp" pos="0 0 0" size="0.004" rgba="1 0 0 0"/>
      <!-- Back of the hand, the heel of the palm and the forearm in a sleeve. -->
      <geom name="palm" type="ellipsoid" pos="-0.045 0 0.1" size="0.058 0.052 0.02" euler="0 -0.12 0"/>
      <geom name="knuckles" class="hand_visual" type="capsule" fromto="-0.005 -0.03 0.093 -0.005 0.042 0.093"
            size="0.014"/>
      <geom name="palm_heel" class="hand_visual" type="capsule" fromto="-0.085 -0.03 0.103 -0.085 0.03 0.103"
            size="0.022"/>
      <geom name="forearm" class="hand_visual" type="capsule" fromto="-0.1 0 0.11 -0.3 0 0.26" size="0.03"/>
      <geom name="sleeve" class="hand_visual" type="capsule" fromto="-0.2 0 0.185 -0.36 0 0.305" size="0.036"
            material="sleeve"/>
      <!-- Middle, ring and little fingers, curled under the palm. -->
      <geom class="hand_visual" type="capsule" fromto="-0.012 0.022 0.088 -0.004 0.024 0.058" size="0.0092"/>
      <geom class="hand_visual" type="capsule" fromto="-0.004 0.024 0.058 -0.03 0.024 0.052" size="0.0085"/>
      <geom class="hand_visual" type="capsule" fromto="-0.018 0.002 0.088 -0.01 0.002 0.06" size="0.009"/>
      <geom class="hand_visual" type="capsule" fromto="-0.01 0.002 0.06 -0.035 0.002 0.055" size="0.0083"/>
      <geom class="hand_visual" type="capsule" fromto="-0.026 -0.018 0.09 -0.018 -0.018 0.065" size="0.0082"/>
      <geom class="hand_visual" type="capsule" fromto="-0.018 -0.018 0.065 -0.04 -0.018 0.06" size="0.0076"/>
      <camera name="wrist" pos="0.07 0 0.15" euler="0 0.12 -1.5708" fovy="65"/>

      <body name="index" childclass="hand_digit" pos="0 0.052 0.072" gravcomp="1">
        <joint name="index_knuckle" axis="-1 0 0"/>
        <geom name="index_proximal" fromto="0 0 0 0 -0.004 -0.045"/>
        <geom name="index_distal" fromto="0 -0.004 -0.045 0 0.002 -0.078" size="0.0088"/>
        <geom class="hand_visual" type="ellipsoid" pos="0 0.009 -0.072" size="0.007 0.002 0.008" material="nail"/>
        <body name="pad_left" pos="0 -0.0095 -0.072" euler="1.87 0 0" gravcomp="1">
          <geom name="pad_left" class="hand_pad"/>
          <include file="taxels_left.xml"/>
        </body>
      </body>
      <body name="thumb" childclass="hand_digit" pos="0 -0.052 0.072" gravcomp="1">
        <joint name="thumb_knuckle" axis="1 0 0"/>
        <geom name="thumb_proximal" fromto="0 0 0 0 0.004 -0.045" size="0.0105"/>
        <geom name="thumb_distal" fromto="0 0.004 -0.045 0 -0.002 -0.078" size="0.0098"/>
        <geom class="hand_visual" type="ellipsoid" pos="0 -0.011 -0.07" size="0.008 0.002 0.009" material="nail"/>
        <body name="pad_right" pos="0 0.01 -0.072" euler="-1.87 0 0" gravcomp="1">
          <geom name="pad_right" class="hand_pad"/>
          <include file="taxels_right.xml"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="index" body2="thumb"/>
    <exclude body1="pad_left" body2="pad_right"/>
    <exclude body1="pad_left" body2="thumb"/>
    <exclude body1="pad_right" body2="index"/>
  </contact>

  <!-- Same actuator names and target units as the robot; the digits' targets are knuckle angles. -->
  <actuator>
    <position name="act_x" joint="ee_x" kp="3000" kv="150" ctrlrange="-0.3 0.3"/>
    <position name="act_y" joint="ee_y" kp="3000" kv="150" ctrlrange="-0.3 0.3"/>
    <position name="act_z" joint="ee_z" kp="3000" kv="150" ctrlrange="-0.02 0.45"/>
    <position name="act_yaw" joint="ee_yaw" kp="40" kv="2.5" ctrlrange="-3.3 3.3"/>
    <position name="grip_left" joint="index_knuckle" kp="2" kv="0.08" ctrlrange="0 0.95" forcerange="-1.5 1.5"/>
    <position name="grip_right" joint="thumb_knuckle" kp="2" kv="0.08" ctrlrange="0 0.95" forcerange="-1.5 1.5"/>
  </actuator>

  <include file="tactile_sensors.xml"/>
</mujoco>
