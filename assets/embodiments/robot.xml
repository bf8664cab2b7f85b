<!-- The robot: a two-finger parallel gripper on a 4-DoF base (x, y, z slides and a yaw hinge),
     every joint driven by a position actuator, with the wrist camera on the palm. The base frame's
     origin is the tool centre point (TCP) between the fingertip pads; ee_z is its height above the
     table. Finger joints measure closure: 0 is fully open (90 mm between the pads), 0.045 closed.
     The pads carry the tactile grid that the scene builder includes (taxels_*.xml). -->
<mujoco>
  <default>
    <default class="robot">
      <joint damping="2" armature="0.05"/>
      <geom material="robot_metal" friction="1.2 0.01 0.0005" solref="0.004 1" condim="4"/>
      <default class="robot_visual">
        <geom contype="0" conaffinity="0" mass="0"/>
      </default>
      <default class="robot_finger">
        <joint type="slide" range="0 0.045" damping="5" armature="0.01"/>
        <geom material="robot_finger"/>
      </default>
      <default class="robot_pad">
        <geom type="box" size="0.012 0.016 0.002" pos="0 0 -0.002" material="tactile_pad"
              friction="1.5 0.01 0.0005"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="robot_metal" rgba="0.55 0.58 0.62 1" specular="0.4"/>
    <material name="robot_dark" rgba="0.16 0.17 0.19 1"/>
    <material name="robot_finger" rgba="0.28 0.3 0.33 1"/>
    <material name="tactile_pad" rgba="0.1 0.45 0.75 1"/>
  </asset>

  <worldbody>
    <body name="ee" childclass="robot" pos="0 0 0" gravcomp="1">
      <joint name="ee_x" type="slide" axis="1 0 0" range="-0.3 0.3"/>
      <joint name="ee_y" type="slide" axis="0 1 0" range="-0.3 0.3"/>
      <joint name="ee_z" type="slide" axis="0 0 1" range="-0.02 0.45"/>
      <joint name="ee_yaw" type="hinge" axis="0 0 1" range="-3.3 3.3" armature="0.005"/>
      <inertial pos="0 0 0.12" mass="0.8" diaginertia="0.004 0.004 0.002"/>
      <site name="tcp" pos="0 0 0" size="0.004" rgba="1 0 0 0"/>
      <geom name="palm" type="box" pos="0 0 0.082" size="0.022 0.062 0.012" material="robot_dark"/>
      <geom name="flange" class="robot_visual" type="cylinder" pos="0 0 0.11" size="0.03 0.016"/>
      <geom name="arm_link" class="robot_visual" type="cylinder" pos="0 0 0.25" size="0.024 0.125"
            material="robot_dark"/>
      <!-- Looks down past the front edge of the palm, tilted back towards the fingers. -->
      <camera name="wrist" pos="0.07 0 0.15" euler="0 0.12 -1.5708" fovy="65"/>

      <body name="finger_left" childclass="robot_finger" pos="0 0.045 0" gravcomp="1">
        <joint name="finger_left" axis="0 -1 0"/>
        <inertial pos="0 0.006 0.035" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
        <geom name="finger_left_plate" type="box" pos="0 0.008 0.027" size="0.013 0.004 0.045"/>
        <body name="pad_left" pos="0 0 0" euler="1.5708 0 0" gravcomp="1">
          <geom name="pad_left" class="robot_pad"/>
          <include file="taxels_left.xml"/>
        </body>
      </body>
      <body name="finger_right" childclass="robot_finger" pos="0 -0.045 0" gravcomp="1">
        <joint name="finger_right" axis="0 1 0"/>
        <inertial pos="0 -0.006 0.035" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
        <geom name="finger_right_plate" type="box" pos="0 -0.008 0.027" size="0.013 0.004 0.045"/>
        <body name="pad_right" pos="0 0 0" euler="-1.5708 0 0" gravcomp="1">
          <geom name="pad_right" class="robot_pad"/>
          <include file="taxels_right.xml"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
    <exclude body1="pad_left" body2="pad_right"/>
    <exclude body1="pad_left" body2="finger_right"/>
    <exclude body1="pad_right" body2="finger_left"/>
  </contact>

  <!-- Targets in metres and radians. The grip actuators' ctrlrange runs from open (low) to
       closed (high); closing past contact squeezes, so the closing force rises with the command. -->
  <actuator>
    <position name="act_x" joint="ee_x" kp="3000" kv="150" ctrlrange="-0.3 0.3"/>
    <position name="act_y" joint="ee_y" kp="3000" kv="150" ctrlrange="-0.3 0.3"/>
    <position name="act_z" joint="ee_z" kp="3000" kv="150" ctrlrange="-0.02 0.45"/>
    <position name="act_yaw" joint="ee_yaw" kp="40" kv="2.5" ctrlrange="-3.3 3.3"/>
    <position name="grip_left" joint="finger_left" kp="400" kv="8" ctrlrange="0 0.065" forcerange="-25 25"/>
    <position name="grip_right" joint="finger_right" kp="400" kv="8" ctrlrange="0 0.065" forcerange="-25 25"/>
  </actuator>

  <include file="tactile_sensors.xml"/>
</mujoco>
