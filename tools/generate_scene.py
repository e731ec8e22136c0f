"""Writes mjx_grasp/assets/scene.xml (the hand, objects, mount and sensors) from the original URDF numbers: python tools/generate_scene.py"""
import numpy as np
def box_inertia(m, s):
    x,y,z = s
    return (m*(y*y+z*z)/12, m*(x*x+z*z)/12, m*(x*x+y*y)/12)
def fmt(v): return " ".join(f"{x:.7g}" for x in v)
def inertial(m, pos, size):
    return f'<inertial pos="{fmt(pos)}" mass="{m}" diaginertia="{fmt(box_inertia(m,size))}"/>'

def finger(i, prox_parent_xml_attrs):
    return f'''
            <body name="proximal_{i}" {prox_parent_xml_attrs}>
              {inertial(0.025,(0.0245,0,0),(0.071,0.014,0.012))}
              <joint name="proximal_{i}" class="finger_prox"/>
              <body name="proximal_{i}_pad">
                {inertial(0.015,(0.036,0,0.004),(0.052,0.016,0.020))}
                <geom name="proximal_{i}_pad" class="pad" pos="0.036 0 0.004" size="0.026 0.008 0.010"/>
              </body>
              <body name="flex_{i}" pos="0.062 0 -0.002">
                {inertial(0.02,(0.0085,0,0.00325),(0.017,0.014,0.0065))}
                <joint name="flex_{i}" class="finger_flex"/>
                <body name="distal_{i}" pos="0.017 0 0">
                  {inertial(0.02,(0.018,0,0.004),(0.036,0.014,0.012))}
                  <joint name="distal_{i}" class="finger_flex"/>
                  <body name="distal_{i}_pad">
                    {inertial(0.01,(0.01875,0,0.007),(0.0385,0.016,0.018))}
                    <geom name="distal_{i}_pad" class="pad" pos="0.01875 0 0.007" size="0.01925 0.008 0.009"/>
                  </body>
                </body>
              </body>
            </body>'''

def swivel(i, y, axis):
    return f'''
          <body name="swivel_{i}" pos="0.0503974 {y} 0.063">
            {inertial(0.02,(0,0,0.0075),(0.03,0.03,0.015))}
            <joint name="preshape_{i}" class="preshape" axis="0 0 {axis}"/>{finger(i, 'pos="0.01 0 0.0186" euler="0 0.28 0"')}
          </body>'''

# unit cylinder prism: radius 1, z in [-0.5, 0.5]
n = 16
verts = []
for z in (-0.5, 0.5):
    for k in range(n):
        a = 2*np.pi*k/n
        verts += [np.cos(a), np.sin(a), z]

# sphere mount boards (ground top at z = 0; see docs/fidelity.md)
boards = []
for k in range(4):
    th = np.pi/4 + k*np.pi/2
    c = (0.075*np.cos(th), 0.2 + 0.075*np.sin(th), 0.023)
    boards.append(f'<geom name="mount_board_{k}" class="board" pos="{fmt(c)}" euler="0 {-np.deg2rad(5):.7g} {th:.7g}"/>')
# euler with eulerseq zyx would be needed for Rz*Ry; we use eulerseq XYZ (extrinsic): R = Rz(yaw) Ry(pitch) Rx(roll)
boards_xml = "\n    ".join(boards)
wrist = lambda name, typ, axis, rng: f'<joint name="{name}" type="{typ}" axis="{axis}" damping="60" {rng}/>'
xml = f'''<mujoco model="reflex_takktile_scene">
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
    <mesh name="unit_cylinder" vertex="{fmt(verts)}"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0.3 -0.4 0.8" dir="-0.3 0.5 -0.8" diffuse="0.8 0.8 0.8"/>
    <camera name="side" pos="0.45 -0.15 0.35" xyaxes="0.6 0.8 0 -0.35 0.26 0.9"/>
    <geom name="ground" type="plane" size="2 2 0.1" material="grid" friction="0.5 0.005 0.0001"/>
    {boards_xml}
    <body name="object" pos="0 0.2 0.1">
      <freejoint name="object"/>
      <inertial pos="0 0 0" mass="0.25" diaginertia="0.001 0.001 0.001"/>
      <geom name="object_box" type="box" size="0.03 0.03 0.08" rgba="0.9 0.5 0.2 1"/>
      <geom name="object_cylinder" type="mesh" mesh="unit_cylinder" rgba="0.3 0.8 0.3 1"/>
      <geom name="object_sphere" type="sphere" size="0.07" rgba="0.8 0.3 0.6 1"/>
    </body>
    <body name="wrist_x">
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      {wrist("wrist_x","slide","1 0 0",'range="-5 5"')}
      <body name="wrist_y">
        <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
        {wrist("wrist_y","slide","0 1 0",'range="-5 5"')}
        <body name="wrist_z">
          <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
          {wrist("wrist_z","slide","0 0 1",'range="-1 5"')}
          <body name="wrist_yaw">
            <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
            {wrist("wrist_yaw","hinge","0 0 1","")}
            <body name="wrist_pitch">
              <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
              {wrist("wrist_pitch","hinge","0 1 0","")}
              <body name="shell">
                {inertial(0.6,(0.01,0,0.035),(0.13,0.084,0.07))}
                {wrist("wrist_roll","hinge","1 0 0","")}
                <site name="tcp" pos="0.02 0 0.09228" size="0.004"/>
                <body name="palm_pad">
                  {inertial(0.03,(0.015,0,0.074),(0.13,0.084,0.022))}
                  <geom name="palm_pad" class="pad" pos="0.015 0 0.042" size="0.065 0.042 0.042"/>
                </body>{swivel(1,-0.026,-1)}{swivel(2,0.026,1)}{finger(3,'pos="-0.03 0 0.0816" euler="0 0.28 3.1415927"')}
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
'''
pads = ["palm_pad","proximal_1_pad","distal_1_pad","proximal_2_pad","distal_2_pad","proximal_3_pad","distal_3_pad"]
objs = ["object_box","object_cylinder","object_sphere"]
pairs = []
for p in pads:
    for o in objs:
        pairs.append(f'<pair name="{p}-{o}" geom1="{p}" geom2="{o}" condim="3" friction="1 1 0.005 0.0001 0.0001"/>')
for p in pads:
    pairs.append(f'<pair name="{p}-ground" geom1="{p}" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>')
for o in objs:
    pairs.append(f'<pair name="{o}-ground" geom1="{o}" geom2="ground" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>')
for k in range(4):
    pairs.append(f'<pair name="object_sphere-mount_board_{k}" geom1="object_sphere" geom2="mount_board_{k}" condim="3" friction="1 1 0.005 0.0001 0.0001"/>')
    pairs.append(f'<pair name="palm_pad-mount_board_{k}" geom1="palm_pad" geom2="mount_board_{k}" condim="3" friction="1 1 0.005 0.0001 0.0001"/>')
act = []
for name,kp,kv in [("wrist_x",4000,150),("wrist_y",4000,150),("wrist_z",10000,400),("wrist_yaw",2000,5),("wrist_pitch",2000,5),("wrist_roll",2000,5)]:
    rng = 'ctrlrange="-5 5"' if name in ("wrist_x","wrist_y") else ('ctrlrange="-1 5"' if name=="wrist_z" else 'ctrlrange="-10 10"')
    act.append(f'<position name="{name}" joint="{name}" kp="{kp}" kv="{kv}" forcerange="-1000 1000" {rng}/>')
for i in (1,2,3):
    act.append(f'<position name="proximal_{i}" joint="proximal_{i}" kp="5" kv="0.2" forcerange="-2 2" ctrlrange="0 3.1415927"/>')
    act.append(f'<position name="flex_{i}" joint="flex_{i}" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>')
    act.append(f'<position name="distal_{i}" joint="distal_{i}" kp="5" kv="0" forcerange="-1 1" ctrlrange="0 0.5235988"/>')
for i in (1,2):
    act.append(f'<position name="preshape_{i}" joint="preshape_{i}" kp="5" kv="0.1" forcerange="-2 2" ctrlrange="0 1.5707963"/>')
sens = []
for p in pads:
    for o in objs:
        sens.append(f'<contact name="{p}-{o}" geom1="{p}" geom2="{o}" num="4" data="found force pos normal tangent" reduce="mindist"/>')
sens.append('<contact name="object-ground" geom1="object_box" geom2="ground" num="1" data="found"/>')
sens.append('<contact name="object_cylinder-ground" geom1="object_cylinder" geom2="ground" num="1" data="found"/>')
sens.append('<contact name="object_sphere-ground" geom1="object_sphere" geom2="ground" num="1" data="found"/>')
for k in range(4):
    sens.append(f'<contact name="object_sphere-mount_board_{k}" geom1="object_sphere" geom2="mount_board_{k}" num="1" data="found"/>')
xml += "  <contact>\n    " + "\n    ".join(pairs) + "\n  </contact>\n"
xml += "  <actuator>\n    " + "\n    ".join(act) + "\n  </actuator>\n"
xml += "  <sensor>\n    " + "\n    ".join(sens) + "\n  </sensor>\n</mujoco>\n"
open("mjx_grasp/assets/scene.xml","w").write(xml)
