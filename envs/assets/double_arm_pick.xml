<!--
  DoubleArmPick: two mocap-driven grippers on opposite sides of FetchPickAndPlace's table and block.

  Table, block, floor, timestep, finger joints, finger actuators and the mocap weld use FetchPickAndPlace's
  numbers (gymnasium-robotics' fetch/pick_and_place.xml and fetch/robot.xml). The Fetch arm itself is not
  modelled: each robot is its end effector, a free body welded to a mocap body (fixed downward orientation),
  with a box palm, two sliding box fingers and a capsule arm link that reaches back and up toward that robot's
  side of the table, so that one robot's arm can be put in the other's way.

  Frames: the world frame is Fetch's. Each gripper body's origin is its grip point (Fetch's `robot0:grip`
  site; the finger tips end 0.0185 m below it); its identity orientation is the
  downward grasp pose (Fetch writes it as mocap quaternion (1, 0, 1, 0) in its own gripper frame): fingers hang
  along -z and slide along world y. The protagonist ("pro") stands on the -x side of the table, as Fetch does;
  the adversary ("adv") is its mirror image about x = 1.3 on the +x side. Both grip points start 0.2 m above
  the table top, 0.15 m either side of the table centre.

  Collision is restricted to the explicit pairs in <contact>; every geom has contype = conaffinity = 0.
  Gravity compensation on the robot bodies stands in for Fetch's arm holding the gripper up. Solver settings
  here are the faithful ones; envs/double_arm.py applies the named physics profiles (iterations, cone,
  condim of every pair, timestep).
-->
<mujoco model="double_arm_pick">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" iterations="50" ls_iterations="50" tolerance="1e-10" solver="Newton"
          cone="elliptic" integrator="Euler" jacobian="dense" gravity="0 0 -9.81"/>

  <default>
    <geom contype="0" conaffinity="0"/>
    <!-- Fetch's finger geoms: friction 1 0.05 0.01, condim 4. -->
    <pair condim="4" friction="1 1 0.05 0.01 0.01"/>
    <default class="robot">
      <geom rgba="0.36 0.36 0.38 1"/>
      <!-- Fetch's fetchGripper class: heavy armature and damping on the finger slides, stiff limits. -->
      <joint type="slide" limited="true" range="0 0.05" armature="100" damping="1000"
             solreflimit="0.01 1" solimplimit="0.99 0.999 0.01"/>
      <position kp="30000" ctrlrange="0 0.2"/>
      <default class="finger">
        <geom type="box" size="0.0135 0.007 0.0385" mass="4" rgba="0.2 0.2 0.2 1"/>
      </default>
      <default class="palm">
        <geom type="box" size="0.03 0.07 0.025" pos="0 0 0.0835" mass="1.5"/>
      </default>
      <default class="link">
        <geom type="capsule" size="0.035" mass="1.0" rgba="0.5 0.5 0.55 1"/>
      </default>
    </default>
    <!-- Block on table and floor: Fetch's block/table torsional friction (0.005). -->
    <default class="surface">
      <pair friction="1 1 0.005 0.0001 0.0001"/>
    </default>
  </default>

  <worldbody>
    <light directional="true" pos="0 0 3" dir="0 0 -1" diffuse="0.7 0.7 0.7"/>
    <light directional="true" pos="1.3 -1 2" dir="0 1 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="overview" pos="1.3 -0.55 1.25" xyaxes="1 0 0 0 0.6 0.8"/>
    <geom name="floor" type="plane" pos="1.3 0.75 0" size="1.2 1.0 0.05" rgba="0.8 0.8 0.75 1"/>
    <geom name="table" type="box" pos="1.3 0.75 0.2" size="0.25 0.35 0.2" rgba="0.6 0.45 0.3 1"/>

    <body name="block" pos="1.3 0.75 0.425">
      <freejoint name="block"/>
      <geom name="block" type="box" size="0.025 0.025 0.025" mass="2" rgba="0.9 0.2 0.2 1"/>
      <site name="block" size="0.005" rgba="1 0 0 0"/>
    </body>

    <!-- Protagonist: -x side; its arm link reaches back toward -x. -->
    <body name="pro_mocap" mocap="true" pos="1.15 0.75 0.6"/>
    <body name="pro_gripper" pos="1.15 0.75 0.6" childclass="robot" gravcomp="1">
      <freejoint name="pro_root"/>
      <site name="pro_grip" size="0.005" rgba="0 0 1 0"/>
      <geom name="pro_palm" class="palm"/>
      <geom name="pro_link" class="link" fromto="-0.04 0 0.1 -0.3 0 0.25"/>
      <body name="pro_finger_r" pos="0 0.0079 0.02" gravcomp="1">
        <joint name="pro_finger_r" axis="0 1 0"/>
        <geom name="pro_finger_r" class="finger"/>
      </body>
      <body name="pro_finger_l" pos="0 -0.0079 0.02" gravcomp="1">
        <joint name="pro_finger_l" axis="0 -1 0"/>
        <geom name="pro_finger_l" class="finger"/>
      </body>
    </body>

    <!-- Adversary: the mirror image on +x; its arm link reaches back toward +x. -->
    <body name="adv_mocap" mocap="true" pos="1.45 0.75 0.6"/>
    <body name="adv_gripper" pos="1.45 0.75 0.6" childclass="robot" gravcomp="1">
      <freejoint name="adv_root"/>
      <site name="adv_grip" size="0.005" rgba="1 0 0 0"/>
      <geom name="adv_palm" class="palm" rgba="0.45 0.3 0.3 1"/>
      <geom name="adv_link" class="link" fromto="0.04 0 0.1 0.3 0 0.25" rgba="0.6 0.4 0.4 1"/>
      <body name="adv_finger_r" pos="0 0.0079 0.02" gravcomp="1">
        <joint name="adv_finger_r" axis="0 1 0"/>
        <geom name="adv_finger_r" class="finger"/>
      </body>
      <body name="adv_finger_l" pos="0 -0.0079 0.02" gravcomp="1">
        <joint name="adv_finger_l" axis="0 -1 0"/>
        <geom name="adv_finger_l" class="finger"/>
      </body>
    </body>
  </worldbody>

  <equality>
    <weld name="pro_weld" body1="pro_mocap" body2="pro_gripper" relpose="0 0 0 1 0 0 0"
          solref="0.02 1" solimp="0.9 0.95 0.001"/>
    <weld name="adv_weld" body1="adv_mocap" body2="adv_gripper" relpose="0 0 0 1 0 0 0"
          solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </equality>

  <actuator>
    <position name="pro_finger_r" class="robot" joint="pro_finger_r"/>
    <position name="pro_finger_l" class="robot" joint="pro_finger_l"/>
    <position name="adv_finger_r" class="robot" joint="adv_finger_r"/>
    <position name="adv_finger_l" class="robot" joint="adv_finger_l"/>
  </actuator>

  <contact>
    <!-- Each robot's palm, fingers and arm link against the block. -->
    <pair geom1="pro_palm" geom2="block"/>
    <pair geom1="pro_finger_r" geom2="block"/>
    <pair geom1="pro_finger_l" geom2="block"/>
    <pair geom1="pro_link" geom2="block"/>
    <pair geom1="adv_palm" geom2="block"/>
    <pair geom1="adv_finger_r" geom2="block"/>
    <pair geom1="adv_finger_l" geom2="block"/>
    <pair geom1="adv_link" geom2="block"/>
    <!-- The block on the table and, once pushed off, on the floor. -->
    <pair class="surface" geom1="block" geom2="table"/>
    <pair class="surface" geom1="block" geom2="floor"/>
    <!-- Finger tips against the table top. -->
    <pair geom1="pro_finger_r" geom2="table"/>
    <pair geom1="pro_finger_l" geom2="table"/>
    <pair geom1="adv_finger_r" geom2="table"/>
    <pair geom1="adv_finger_l" geom2="table"/>
    <!-- Robot against robot: palm, fingers and arm link of one against those of the other. -->
    <pair geom1="pro_palm" geom2="adv_palm"/>
    <pair geom1="pro_palm" geom2="adv_finger_r"/>
    <pair geom1="pro_palm" geom2="adv_finger_l"/>
    <pair geom1="pro_palm" geom2="adv_link"/>
    <pair geom1="pro_finger_r" geom2="adv_palm"/>
    <pair geom1="pro_finger_r" geom2="adv_finger_r"/>
    <pair geom1="pro_finger_r" geom2="adv_finger_l"/>
    <pair geom1="pro_finger_r" geom2="adv_link"/>
    <pair geom1="pro_finger_l" geom2="adv_palm"/>
    <pair geom1="pro_finger_l" geom2="adv_finger_r"/>
    <pair geom1="pro_finger_l" geom2="adv_finger_l"/>
    <pair geom1="pro_finger_l" geom2="adv_link"/>
    <pair geom1="pro_link" geom2="adv_palm"/>
    <pair geom1="pro_link" geom2="adv_finger_r"/>
    <pair geom1="pro_link" geom2="adv_finger_l"/>
    <pair geom1="pro_link" geom2="adv_link"/>
  </contact>
</mujoco>
