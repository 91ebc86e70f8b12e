<!--
  lerobot-ccvla's own UR5e scene: arm, wrist F/T sensor body, UMI-like parallel gripper, wrist and front
  cameras, a table and two lights. Primitive geoms only; written for this project (no downloaded assets).

  Frames (SI units):
  * world = robot base frame, base at the origin, z up. It is the UR DH base frame turned by -90 deg about z
    (p_world = Rz(-pi/2) p_DH), so the home pose reaches forward along +x: flange at (0.4919, 0.1333, 0.4879).
  * The link chain reproduces the UR5e DH table exactly (d1 0.1625, a2 -0.425, a3 -0.3922, d4 0.1333,
    d5 0.0997, d6 0.0996): the lateral offsets 0.138 - 0.131 + 0.1263 sum to d4.
  * flange = tool frame orientation: z out of the gripper, and at the home configuration
    (-pi/2, -pi/2, pi/2, -pi/2, -pi/2, 0) tool z = world -z and tool x = world +x (schema.R_TOOL_DOWN).
    It is the DH flange frame turned by -90 deg about its z axis.
  * Tool stack along tool z from the flange: adapter 0-0.010, F/T sensor 0.010-0.045 (ft_body, its site is
    the measuring point), palm 0.045-0.095, fingers 0.095-0.205. The "tcp" site is the centre between the
    finger pads at 0.190 (pads span 0.175-0.205, so closed fingers protrude 15 mm beyond the TCP).
    "tool_mount" has the TCP frame; tools a task attaches there become part of the F/T subtree.
  * Table top at z = 0 by default (SimConfig.table_top_z): the home TCP is 0.298 m above it. The robot base
    stands on a pedestal beside the table's near edge (x = 0.12).

  Compliance that is deliberate: joint servos kp 20000 / 5000 N m/rad, dampratio 1 (measured TCP stiffness at
  home: 3.8e4 N/m along z, 4.4e4 N/m along x; 1.05 mm under 40 N); finger pads solref 0.05 (soft, avoids
  sliding chatter; ~4.6 mm squeeze under the 40 N grip), table solref 0.005 (rigid). The servos alone sag
  0.25 mm under the 0.9 kg tool at home (gravcomp is on the links, not on the F/T subtree).
  Collision groups: arm links contype 2 / conaffinity 1 (they never collide with each other but do collide
  with the world, the gripper and task objects, which use contype 1 / conaffinity 1).
-->
<mujoco model="ccvla_ur5e">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" solver="Newton"/>
  <statistic center="0.4 0.1 0.25" extent="1.2"/>

  <visual>
    <global offwidth="96" offheight="96"/>
    <quality offsamples="0" shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
    <map znear="0.005" zfar="20"/>
  </visual>

  <default>
    <default class="arm">
      <joint armature="0.1" range="-6.283185307179586 6.283185307179586"/>
      <geom contype="2" conaffinity="1" group="2" rgba="0.72 0.74 0.78 1" density="0"/>
      <default class="arm_big">
        <joint damping="200"/>
        <position kp="20000" dampratio="1" forcerange="-150 150" ctrlrange="-6.5 6.5"/>
      </default>
      <default class="arm_small">
        <joint damping="15"/>
        <position kp="5000" dampratio="1" forcerange="-28 28" ctrlrange="-6.5 6.5"/>
      </default>
      <default class="arm_cap">
        <geom rgba="0.20 0.40 0.65 1"/>
      </default>
    </default>
    <default class="tool">
      <geom contype="1" conaffinity="1" group="2" rgba="0.15 0.15 0.17 1"/>
      <default class="pad">
        <geom type="box" condim="4" friction="1 0.005 0.0001" priority="1" solref="0.05 1" rgba="0.85 0.45 0.15 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0.9 -0.6 1.8" dir="-0.4 0.35 -1" directional="true" castshadow="false"
           diffuse="0.55 0.55 0.55" specular="0.1 0.1 0.1"/>
    <light name="fill" pos="-0.5 0.8 1.5" dir="0.5 -0.3 -1" directional="true" castshadow="false"
           diffuse="0.3 0.3 0.3" specular="0 0 0"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.42 0.44 0.47 1"/>
    <!-- Table in front of the robot, top at z = 0 (sim_core.SimConfig.table_top_z moves it, e.g. for the OOD
         variants); the robot stands on its own pedestal, so a lowered table leaves the robot where it is. -->
    <geom name="table" type="box" pos="0.56 0.125 -0.025" size="0.44 0.575 0.025" rgba="0.62 0.55 0.45 1"
          solref="0.005 1"/>
    <geom name="pedestal" type="cylinder" pos="0 0 -0.375" size="0.09 0.375" rgba="0.3 0.3 0.32 1"/>
    <!-- Front camera: fixed, 0.75 m from (0.5, 0.13, 0.2), looking back at the robot, 30 deg down. -->
    <camera name="front" pos="1.15 0.13 0.58" xyaxes="0 1 0 -0.5047 0 0.8633" fovy="55"/>

    <body name="base" quat="1 0 0 1" childclass="arm">
      <inertial pos="0 0 0.04" mass="4.0" diaginertia="0.0090 0.0090 0.0113"/>
      <geom name="base_link" type="cylinder" pos="0 0 0.045" size="0.075 0.045" class="arm_cap"/>
      <body name="shoulder" pos="0 0 0.1625" gravcomp="1">
        <inertial pos="0 0 0" mass="3.7" diaginertia="0.0078 0.0078 0.0067"/>
        <joint name="shoulder_pan" axis="0 0 1" class="arm_big"/>
        <geom name="shoulder_link" type="cylinder" fromto="0 0 -0.07 0 0 0.06" size="0.06" class="arm_cap"/>
        <body name="upper_arm" pos="0 0.138 0" quat="1 0 1 0" gravcomp="1">
          <inertial pos="0 0 0.2125" mass="8.393" diaginertia="0.1339 0.1339 0.0151"/>
          <joint name="shoulder_lift" axis="0 1 0" class="arm_big"/>
          <geom name="upper_arm_joint" type="cylinder" fromto="0 -0.07 0 0 0.06 0" size="0.06" class="arm_cap"/>
          <geom name="upper_arm_link" type="capsule" fromto="0 0 0.07 0 0 0.36" size="0.05"/>
          <body name="forearm" pos="0 -0.131 0.425" gravcomp="1">
            <inertial pos="0 0 0.196" mass="2.275" diaginertia="0.0312 0.0312 0.0041"/>
            <joint name="elbow" axis="0 1 0" class="arm_big" range="-3.141592653589793 3.141592653589793"/>
            <geom name="elbow_joint" type="cylinder" fromto="0 -0.05 0 0 0.08 0" size="0.055" class="arm_cap"/>
            <geom name="forearm_link" type="capsule" fromto="0 0 0.06 0 0 0.34" size="0.038"/>
            <body name="wrist_1" pos="0 0 0.3922" quat="1 0 1 0" gravcomp="1">
              <inertial pos="0 0.1 0" mass="1.219" diaginertia="0.00256 0.00256 0.00219"/>
              <joint name="wrist_1" axis="0 1 0" class="arm_small"/>
              <geom name="wrist_1_link" type="cylinder" fromto="0 -0.04 0 0 0.09 0" size="0.042" class="arm_cap"/>
              <body name="wrist_2" pos="0 0.1263 0" gravcomp="1">
                <inertial pos="0 0 0.09" mass="1.219" diaginertia="0.00256 0.00256 0.00219"/>
                <joint name="wrist_2" axis="0 0 1" class="arm_small"/>
                <geom name="wrist_2_link" type="cylinder" fromto="0 0 -0.04 0 0 0.06" size="0.042" class="arm_cap"/>
                <body name="wrist_3" pos="0 0 0.0997" gravcomp="1">
                  <inertial pos="0 0.077 0" mass="0.1889" diaginertia="0.00013 0.0001 0.0001"/>
                  <joint name="wrist_3" axis="0 1 0" class="arm_small"/>
                  <geom name="wrist_3_link" type="cylinder" fromto="0 -0.04 0 0 0.09 0" size="0.04"/>
                  <body name="flange" pos="0 0.0996 0" quat="-0.5 0.5 0.5 0.5" gravcomp="1">
                    <inertial pos="0 0 0.005" mass="0.05" diaginertia="1.6e-5 1.6e-5 3e-5"/>
                    <site name="flange" size="0.005" rgba="1 0 0 0.5" group="4"/>
                    <geom name="ft_adapter" type="cylinder" pos="0 0 0.005" size="0.035 0.005" class="arm_cap"/>
                    <!-- Jointless F/T body: its force/torque sensors measure what the flange exerts on the subtree
                         below (sensor housing + gripper + anything attached to tool_mount). No gravcomp here. -->
                    <body name="ft_body" pos="0 0 0.01" childclass="tool">
                      <site name="ft_site" size="0.005" rgba="0 1 0 0.5" group="4"/>
                      <geom name="ft_housing" type="cylinder" pos="0 0 0.0175" size="0.0375 0.0175" mass="0.3"
                            rgba="0.55 0.56 0.6 1"/>
                      <body name="palm" pos="0 0 0.035">
                        <geom name="palm" type="box" pos="0 0 0.025" size="0.035 0.06 0.025" mass="0.45"/>
                        <geom name="camera_bracket" type="box" pos="-0.06 0 0.02" size="0.025 0.015 0.01" mass="0.03"/>
                        <!-- Wrist camera: 7.5 cm off-axis (tool -x), looking along tool z, tilted 15 deg toward the
                             tool axis; the fingers appear at the bottom of the image (UMI-like). -->
                        <camera name="wrist" pos="-0.075 0 0.0305" xyaxes="0 -1 0 -0.9659 0 0.2588" fovy="90"/>
                        <site name="tcp" pos="0 0 0.145" size="0.004" rgba="1 1 0 0.6" group="4"/>
                        <body name="tool_mount" pos="0 0 0.145"/>
                        <body name="finger_left" pos="0 0 0.05">
                          <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.042" armature="0.01"
                                 damping="2"/>
                          <geom name="finger_left_link" type="box" pos="0 0.011 0.055" size="0.008 0.003 0.055"
                                mass="0.05"/>
                          <geom name="finger_left_pad" class="pad" pos="0 0.004 0.095" size="0.011 0.004 0.015"
                                mass="0.01"/>
                        </body>
                        <body name="finger_right" pos="0 0 0.05">
                          <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.042" armature="0.01"
                                 damping="2"/>
                          <geom name="finger_right_link" type="box" pos="0 -0.011 0.055" size="0.008 0.003 0.055"
                                mass="0.05"/>
                          <geom name="finger_right_pad" class="pad" pos="0 -0.004 0.095" size="0.011 0.004 0.015"
                                mass="0.01"/>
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
    </body>
  </worldbody>

  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>

  <equality>
    <joint name="finger_coupling" joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0"
           solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- Arm servos (UR torque limits 150 / 28 N m). ctrl = joint target + (kv + b)/kp * velocity feed-forward, so
         the ctrl ranges are a little wider than the joint ranges; sim_core clips the targets to the joint ranges. -->
    <position name="shoulder_pan" joint="shoulder_pan" class="arm_big"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="arm_big"/>
    <position name="elbow" joint="elbow" class="arm_big" ctrlrange="-3.4 3.4"/>
    <position name="wrist_1" joint="wrist_1" class="arm_small"/>
    <position name="wrist_2" joint="wrist_2" class="arm_small"/>
    <position name="wrist_3" joint="wrist_3" class="arm_small"/>
    <!-- One servo drives the left finger; the equality makes the right one follow. ctrl = width / 2. -->
    <position name="gripper" joint="finger_left" kp="2000" dampratio="1" forcerange="-40 40" ctrlrange="0 0.042"/>
  </actuator>

  <sensor>
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
  </sensor>
</mujoco>
