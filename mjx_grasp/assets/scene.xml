<mujoco model="reflex_takktile_scene">
  <!-- ReFlex TakkTile hand on a 6-DoF servo wrist, one object body holding all three object shapes
       (the inactive two are shrunk inside the active one per case), ground and the 4-board sphere mount.
       Numbers: docs/fidelity.md and the original URDF values. Collision geometry of the hand: 7 sensing pads. -->
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal" iterations="4" ls_iterations="6" gravity="0 0 -9.81">
    <flag eulerdamp="disable"/>
  </option>
  <size memory="2M"/>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.7 0.7 0.7 1"/>
    <default class="pad"><geom type="box" rgba="0.2 0.6 0.9 1"/></default>
    <default class="board"><geom type="box" size="0.075 0.15 0.005" rgba="0.5 0.35 0.2 1"/></default>
    <default class="preshape"><joint type="hinge" range="0 1.5707963" damping="0.1" armature="0.001"/></default>
    <default class="finger_prox"><joint type="hinge" axis="0 -1 0" range="0 3.1415927" damping="0.1" armature="0.001"/></default>
    <default class="finger_flex"><joint type="hinge" axis="0 -1 0" range="0 0.5235988" damping="0.05" armature="0.001"/></default>
  </default>
  <asset>
    <mesh name="unit_cylinder" vertex="1 0 -0.5 0.9238795 0.3826834 -0.5 0.7071068 0.7071068 -0.5 0.3826834 0.9238795 -0.5 6.123234e-17 1 -0.5 -0.3826834 0.9238795 -0.5 -0.7071068 0.7071068 -0.5 -0.9238795 0.3826834 -0.5 -1 1.224647e-16 -0.5 -0.9238795 -0.3826834 -0.5 -0.7071068 -0.7071068 -0.5 -0.3826834 -0.9238795 -0.5 -1.83697e-16 -1 -0.5 0.3826834 -0.9238795 -0.5 0.7071068 -0.7071068 -0.5 0.9238795 -0.3826834 -0.5 1 0 0.5 0.9238795 0.3826834 0.5 0.7071068 0.7071068 0.5 0.3826834 0.9238795 0.5 6.123234e-17 1 0.5 -0.3826834 0.9238795 0.5 -0.7071068 0.7071068 0.5 -0.9238795 0.3826834 0.5 -1 1.224647e-16 0.5 -0.9238795 -0.3826834 0.5 -0.7071068 -0.7071068 0.5 -0.3826834 -0.9238795 0.5 -1.83697e-16 -1 0.5 0.3826834 -0.9238795 0.5 0.7071068 -0.7071068 0.5 0.9238795 -0.3826834 0.5"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0.3 -0.4 0.8" dir="-0.3 0.5 -0.8" diffuse="0.8 0.8 0.8"/>
    <camera name="side" pos="0.45 -0.15 0.35" xyaxes="0.6 0.8 0 -0.35 0.26 0.9"/>
    <geom name="ground" type="plane" size="2 2 0.1" material="grid" friction="0.5 0.005 0.0001"/>
    <geom name="mount_board_0" class="board" pos="0.05303301 0.253033 0.023" euler="0 -0.08726646 0.7853982"/>
    <geom name="mount_board_1" class="board" pos="-0.05303301 0.253033 0.023" euler="0 -0.08726646 2.356194"/>
    <geom name="mount_board_2" class="board" pos="-0.05303301 0.146967 0.023" euler="0 -0.08726646 3.926991"/>
    <geom name="mount_board_3" class="board" pos="0.05303301 0.146967 0.023" euler="0 -0.08726646 5.497787"/>
    <body name="object" pos="0 0.2 0.1">
      <freejoint name="object"/>
      <inertial pos="0 0 0" mass="0.25" diaginertia="0.001 0.001 0.001"/>
      <geom name="object_box" type="box" size="0.03 0.03 0.08" rgba="0.9 0.5 0.2 1"/>
      <geom name="object_cylinder" type="mesh" mesh="unit_cylinder" rgba="0.3 0.8 0.3 1"/>
      <geom name="object_sphere" type="sphere" size="0.07" rgba="0.8 0.3 0.6 1"/>
    </body>
    <body name="wrist_x">
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <joint name="wrist_x" type="slide" axis="1 0 0" damping="60" range="-5 5"/>
      <body name="wrist_y">
        <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
        <joint name="wrist_y" type="slide" axis="0 1 0" damping="60" range="-5 5"/>
        <body name="wrist_z">
          <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
          <joint name="wrist_z" type="slide" axis="0 0 1" damping="60" range="-1 5"/>
          <body name="wrist_yaw">
            <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
            <joint name="wrist_yaw" type="hinge" axis="0 0 1" damping="60" />
            <body name="wrist_pitch">
              <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
              <joint name="wrist_pitch" type="hinge" axis="0 1 0" damping="60" />
              <body name="shell">
                <inertial pos="0.01 0 0.035" mass="0.6" diaginertia="0.0005978 0.00109 0.0011978"/>
                <joint name="wrist_roll" type="hinge" axis="1 0 0" damping="60" />
                <site name="tcp" pos="0.02 0 0.09228" size="0.004"/>
                <body name="palm_pad">
                  <inertial pos="0.015 0 0.074" mass="0.03" diaginertia="1.885e-05 4.346e-05 5.989e-05"/>
                  <geom name="palm_pad" class="pad" pos="0.015 0 0.042" size="0.065 0.042 0.042"/>
                </body>
          <body name="swivel_1" pos="0.0503974 -0.026 0.063">
            <inertial pos="0 0 0.0075" mass="0.02" diaginertia="1.875e-06 1.875e-06 3e-06"/>
            <joint name="preshape_1" class="preshape" axis="0 0 -1"/>
            <body name="proximal_1" pos="0.01 0 0.0186" euler="0 0.28 0">
              <inertial pos="0.0245 0 0" mass="0.025" diaginertia="7.083333e-07 1.080208e-05 1.091042e-05"/>
              <joint name="proximal_1" class="finger_prox"/>
              <body name="proximal_1_pad">
                <inertial pos="0.036 0 0.004" mass="0.015" diaginertia="8.2e-07 3.88e-06 3.7e-06"/>
                <geom name="proximal_1_pad" class="pad" pos="0.036 0 0.004" size="0.026 0.008 0.010"/>
              </body>
              <body name="flex_1" pos="0.062 0 -0.002">
                <inertial pos="0.0085 0 0.00325" mass="0.02" diaginertia="3.970833e-07 5.520833e-07 8.083333e-07"/>
                <joint name="flex_1" class="finger_flex"/>
                <body name="distal_1" pos="0.017 0 0">
                  <inertial pos="0.018 0 0.004" mass="0.02" diaginertia="5.666667e-07 2.4e-06 2.486667e-06"/>
                  <joint name="distal_1" class="finger_flex"/>
                  <body name="distal_1_pad">
                    <inertial pos="0.01875 0 0.007" mass="0.01" diaginertia="4.833333e-07 1.505208e-06 1.448542e-06"/>
                    <geom name="distal_1_pad" class="pad" pos="0.01875 0 0.007" size="0.01925 0.008 0.009"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
          <body name="swivel_2" pos="0.0503974 0.026 0.063">
            <inertial pos="0 0 0.0075" mass="0.02" diaginertia="1.875e-06 1.875e-06 3e-06"/>
            <joint name="preshape_2" class="preshape" axis="0 0 1"/>
            <body name="proximal_2" pos="0.01 0 0.0186" euler="0 0.28 0">
              <inertial pos="0.0245 0 0" mass="0.025" diaginertia="7.083333e-07 1.080208e-05 1.091042e-05"/>
              <joint name="proximal_2" class="finger_prox"/>
              <body name="proximal_2_pad">
                <inertial pos="0.036 0 0.004" mass="0.015" diaginertia="8.2e-07 3.88e-06 3.7e-06"/>
                <geom name="proximal_2_pad" class="pad" pos="0.036 0 0.004" size="0.026 0.008 0.010"/>
              </body>
              <body name="flex_2" pos="0.062 0 -0.002">
                <inertial pos="0.0085 0 0.00325" mass="0.02" diaginertia="3.970833e-07 5.520833e-07 8.083333e-07"/>
                <joint name="flex_2" class="finger_flex"/>
                <body name="distal_2" pos="0.017 0 0">
                  <inertial pos="0.018 0 0.004" mass="0.02" diaginertia="5.666667e-07 2.4e-06 2.486667e-06"/>
                  <joint name="distal_2" class="finger_flex"/>
                  <body name="distal_2_pad">
                    <inertial pos="0.01875 0 0.007" mass="0.01" diaginertia="4.833333e-07 1.505208e-06 1.448542e-06"/>
                    <geom name="distal_2_pad" class="pad" pos="0.01875 0 0.007" size="0.01925 0.008 0.009"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
            <body name="proximal_3" pos="-0.03 0 0.0816" euler="0 0.28 3.1415927">
              <inertial pos="0.0245 0 0" mass="0.025" diaginertia="7.083333e-07 1.080208e-05 1.091042e-05"/>
              <joint name="proximal_3" class="finger_prox"/>
              <body name="proximal_3_pad">
                <inertial pos="0.036 0 0.004" mass="0.015" diaginertia="8.2e-07 3.88e-06 3.7e-06"/>
                <geom name="proximal_3_pad" class="pad" pos="0.036 0 0.004" size="0.026 0.008 0.010"/>
              </body>
              <body name="flex_3" pos="0.062 0 -0.002">
                <inertial pos="0.0085 0 0.00325" mass="0.02" diaginertia="3.970833e-07 5.520833e-07 8.083333e-07"/>
                <joint name="flex_3" class="finger_flex"/>
                <body name="distal_3" pos="0.017 0 0">
                  <inertial pos="0.018 0 0.004" mass="0.02" diaginertia="5.666667e-07 2.4e-06 2.486667e-06"/>
                  <joint name="distal_3" class="finger_flex"/>
                  <body name="distal_3_pad">
                    <inertial pos="0.01875 0 0.007" mass="0.01" diaginertia="4.833333e-07 1.505208e-06 1.448542e-06"/>
                    <geom name="distal_3_pad" class="pad" pos="0.01875 0 0.007" size="0.01925 0.008 0.009"/>
                  </body>
                </body>
              </body>
            </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair name="palm_pad-object_box" geom1="palm_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-object_cylinder" geom1="palm_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-object_sphere" geom1="palm_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_1_pad-object_box" geom1="proximal_1_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_1_pad-object_cylinder" geom1="proximal_1_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_1_pad-object_sphere" geom1="proximal_1_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_1_pad-object_box" geom1="distal_1_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_1_pad-object_cylinder" geom1="distal_1_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_1_pad-object_sphere" geom1="distal_1_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_2_pad-object_box" geom1="proximal_2_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_2_pad-object_cylinder" geom1="proximal_2_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_2_pad-object_sphere" geom1="proximal_2_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_2_pad-object_box" geom1="distal_2_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_2_pad-object_cylinder" geom1="distal_2_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_2_pad-object_sphere" geom1="distal_2_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_3_pad-object_box" geom1="proximal_3_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_3_pad-object_cylinder" geom1="proximal_3_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="proximal_3_pad-object_sphere" geom1="proximal_3_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_3_pad-object_box" geom1="distal_3_pad" geom2="object_box" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_3_pad-object_cylinder" geom1="distal_3_pad" geom2="object_cylinder" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="distal_3_pad-object_sphere" geom1="distal_3_pad" geom2="object_sphere" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-ground" geom1="palm_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="proximal_1_pad-ground" geom1="proximal_1_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="distal_1_pad-ground" geom1="distal_1_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="proximal_2_pad-ground" geom1="proximal_2_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="distal_2_pad-ground" geom1="distal_2_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="proximal_3_pad-ground" geom1="proximal_3_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="distal_3_pad-ground" geom1="distal_3_pad" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="object_box-ground" geom1="object_box" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="object_cylinder-ground" geom1="object_cylinder" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="object_sphere-ground" geom1="object_sphere" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="object_sphere-mount_board_0" geom1="object_sphere" geom2="mount_board_0" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-mount_board_0" geom1="palm_pad" geom2="mount_board_0" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="object_sphere-mount_board_1" geom1="object_sphere" geom2="mount_board_1" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-mount_board_1" geom1="palm_pad" geom2="mount_board_1" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="object_sphere-mount_board_2" geom1="object_sphere" geom2="mount_board_2" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-mount_board_2" geom1="palm_pad" geom2="mount_board_2" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="object_sphere-mount_board_3" geom1="object_sphere" geom2="mount_board_3" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="palm_pad-mount_board_3" geom1="palm_pad" geom2="mount_board_3" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>
  <actuator>
    <position name="wrist_x" joint="wrist_x" kp="4000" kv="150" forcerange="-1000 1000" ctrlrange="-5 5"/>
    <position name="wrist_y" joint="wrist_y" kp="4000" kv="150" forcerange="-1000 1000" ctrlrange="-5 5"/>
    <position name="wrist_z" joint="wrist_z" kp="10000" kv="400" forcerange="-1000 1000" ctrlrange="-1 5"/>
    <position name="wrist_yaw" joint="wrist_yaw" kp="2000" kv="5" forcerange="-1000 1000" ctrlrange="-10 10"/>
    <position name="wrist_pitch" joint="wrist_pitch" kp="2000" kv="5" forcerange="-1000 1000" ctrlrange="-10 10"/>
    <position name="wrist_roll" joint="wrist_roll" kp="2000" kv="5" forcerange="-1000 1000" ctrlrange="-10 10"/>
    <position name="proximal_1" joint="proximal_1" kp="5" kv="0.2" forcerange="-2 2" ctrlrange="0 3.1415927"/>
    <position name="flex_1" joint="flex_1" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>
    <position name="distal_1" joint="distal_1" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>
    <position name="proximal_2" joint="proximal_2" kp="5" kv="0.2" forcerange="-2 2" ctrlrange="0 3.1415927"/>
    <position name="flex_2" joint="flex_2" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>
    <position name="distal_2" joint="distal_2" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>
    <position name="proximal_3" joint="proximal_3" kp="5" kv="0.2" forcerange="-2 2" ctrlrange="0 3.1415927"/>
    <position name="flex_3" joint="flex_3" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>
    <position name="distal_3" joint="distal_3" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>
    <position name="preshape_1" joint="preshape_1" kp="5" kv="0.1" forcerange="-2 2" ctrlrange="0 1.5707963"/>
    <position name="preshape_2" joint="preshape_2" kp="5" kv="0.1" forcerange="-2 2" ctrlrange="0 1.5707963"/>
  </actuator>
  <sensor>
    <contact name="palm_pad-object_box" geom1="palm_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="palm_pad-object_cylinder" geom1="palm_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="palm_pad-object_sphere" geom1="palm_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_1_pad-object_box" geom1="proximal_1_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_1_pad-object_cylinder" geom1="proximal_1_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_1_pad-object_sphere" geom1="proximal_1_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_1_pad-object_box" geom1="distal_1_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_1_pad-object_cylinder" geom1="distal_1_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_1_pad-object_sphere" geom1="distal_1_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_2_pad-object_box" geom1="proximal_2_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_2_pad-object_cylinder" geom1="proximal_2_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_2_pad-object_sphere" geom1="proximal_2_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_2_pad-object_box" geom1="distal_2_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_2_pad-object_cylinder" geom1="distal_2_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_2_pad-object_sphere" geom1="distal_2_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_3_pad-object_box" geom1="proximal_3_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_3_pad-object_cylinder" geom1="proximal_3_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="proximal_3_pad-object_sphere" geom1="proximal_3_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_3_pad-object_box" geom1="distal_3_pad" geom2="object_box" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_3_pad-object_cylinder" geom1="distal_3_pad" geom2="object_cylinder" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="distal_3_pad-object_sphere" geom1="distal_3_pad" geom2="object_sphere" num="4" data="found force pos normal tangent" reduce="mindist"/>
    <contact name="object-ground" geom1="object_box" geom2="ground" num="1" data="found"/>
    <contact name="object_cylinder-ground" geom1="object_cylinder" geom2="ground" num="1" data="found"/>
    <contact name="object_sphere-ground" geom1="object_sphere" geom2="ground" num="1" data="found"/>
    <contact name="object_sphere-mount_board_0" geom1="object_sphere" geom2="mount_board_0" num="1" data="found"/>
    <contact name="object_sphere-mount_board_1" geom1="object_sphere" geom2="mount_board_1" num="1" data="found"/>
    <contact name="object_sphere-mount_board_2" geom1="object_sphere" geom2="mount_board_2" num="1" data="found"/>
    <contact name="object_sphere-mount_board_3" geom1="object_sphere" geom2="mount_board_3" num="1" data="found"/>
  </sensor>
</mujoco>
