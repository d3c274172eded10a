<!--
  D'Claw (three fingers, three joints each) over a three-arm valve: the DClawTurnFixed scene.

  Built from ROBEL's published geometry, masses, joints and actuators (see envs/dclaw.py), with primitive
  geoms only. Link masses are lumped into one servo box and one bracket box per link so that each link
  keeps ROBEL's mass and roughly its inertia. Collision is restricted to explicit pairs (no contype
  filtering): fingertip capsules against the valve arms, and every pair of parts of two fingers, or of a
  finger's first link and its base, that touches in ROBEL's own model under random actions and trained
  policies (benchmarks/robel_contacts.py, results/robel_contacts/). The collision parts are massless boxes
  at ROBEL's collision boxes: each link's U-bracket (its plate and two side plates as one box), the servo,
  the fingertip's plastic base plate ("tipbox") and the fingertip capsule.
  Solver settings here are the faithful ones; envs/dclaw.py applies the named physics profiles.
-->
<mujoco model="dclaw_turn_fixed">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" iterations="50" ls_iterations="50" tolerance="1e-10" solver="Newton"
          cone="elliptic" integrator="Euler" jacobian="dense" gravity="0 0 -9.81"/>

  <default>
    <!-- Plastic fingertip on plastic valve: ROBEL's friction and contact margin, torsional friction on. -->
    <pair condim="4" friction="0.2 0.2 0.005 0.0001 0.0001" margin="0.0005"/>
    <!-- Contacts with a metal part: ROBEL's geom friction 1 (MuJoCo takes the larger of the two geoms'). -->
    <default class="metal">
      <pair friction="1 1 0.005 0.0001 0.0001"/>
    </default>
    <default class="claw">
      <joint damping="0.1" armature="0.001" limited="true"/>
      <geom contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <position kp="2" ctrlrange="-1.57 1.57"/>
      <default class="top_joint">
        <joint axis="0 1 0" range="-0.45 1.35"/>
        <position ctrlrange="-0.48 0.48"/>
      </default>
      <default class="flex_joint">
        <joint axis="1 0 0" range="-2 2"/>
      </default>
      <default class="servo">
        <geom type="box" size="0.0175 0.015 0.024" pos="0 0 0.056" mass="0.093"/>
      </default>
      <default class="bracket">
        <geom type="box" size="0.02 0.0125 0.012" pos="0 0 0.022" mass="0.012" rgba="0.5 0.5 0.5 1"/>
      </default>
      <default class="tip">
        <geom type="capsule" size="0.011 0.02" pos="0 0 0.053" mass="0.018" rgba="1 1 1 1"/>
      </default>
      <!-- Collision parts: massless, invisible by default (group 4). -->
      <default class="part">
        <geom type="box" mass="0" group="4" rgba="0 0 1 0.3"/>
        <default class="u_bracket">
          <geom size="0.0214 0.0125 0.016" pos="0 0 0.013"/>
        </default>
        <default class="tipbox">
          <geom size="0.0245 0.014 0.003" pos="0 0 0.03"/>
        </default>
        <default class="l0_plate">
          <geom size="0.0125 0.0214 0.003" pos="0 0 0.026"/>
        </default>
      </default>
    </default>
    <default class="valve">
      <joint damping="0.1" armature="0.001" limited="true"/>
      <geom contype="0" conaffinity="0" density="1000" rgba="0.9 0.9 0.9 1"/>
    </default>
  </default>

  <worldbody>
    <light directional="true" pos="0 -1 1" dir="0 1 -1" diffuse="0.6 0.6 0.6"/>
    <light directional="true" pos="0 1 1" dir="0 -1 -1" diffuse="0.3 0.3 0.3"/>
    <geom name="floor" type="plane" size="0.5 0.5 0.01" rgba="0.8 0.8 0.75 1" contype="0" conaffinity="0"/>
    <camera name="side" pos="0.45 -0.45 0.35" xyaxes="0.707 0.707 0 -0.3 0.3 0.9"/>

    <body name="mount" pos="0 0 0.335">
      <geom type="cylinder" size="0.03 0.005" rgba="0.7 0.7 0.7 1" contype="0" conaffinity="0"/>
      <!-- The claw frame is flipped so that its +z points down: fingers hang from the mount. -->
      <body name="claw" euler="3.14159265 0 0" childclass="claw">
        <geom type="cylinder" size="0.075 0.004" mass="0.11" rgba="1 1 1 0.3"/>

        <body name="FF_base" pos="0.03 -0.052 0.003" euler="0 0 0.52">
          <geom name="FF_base" type="box" size="0.024 0.0175 0.015" pos="0.012 0 0.014" mass="0.093"/>
          <body name="FF_L10" pos="0 0 0.01425" euler="0 0 3.14159265">
            <joint name="FF_J10" class="top_joint"/>
            <geom class="servo"/>
            <geom class="bracket"/>
            <geom name="FF_L0_plate" class="l0_plate"/>
            <body name="FF_L11" pos="0 0 0.0675">
              <joint name="FF_J11" class="flex_joint"/>
              <geom name="FF_L1_servo" class="servo"/>
              <geom class="bracket"/>
              <body name="FF_L12" pos="0 0 0.068">
                <joint name="FF_J12" class="flex_joint"/>
                <geom class="bracket" mass="0.014"/>
                <geom name="FF_tip" class="tip"/>
                <geom name="FF_L2_bracket" class="u_bracket"/>
                <geom name="FF_tipbox" class="tipbox"/>
                <site name="FF_tip" pos="0 0 0.076" size="0.01" rgba="1 0.3 0.3 1"/>
              </body>
            </body>
          </body>
        </body>

        <body name="MF_base" pos="0.03 0.052 0.003" euler="0 0 2.6">
          <geom name="MF_base" type="box" size="0.024 0.0175 0.015" pos="0.012 0 0.014" mass="0.093"/>
          <body name="MF_L20" pos="0 0 0.01425" euler="0 0 3.14159265">
            <joint name="MF_J20" class="top_joint"/>
            <geom class="servo"/>
            <geom class="bracket"/>
            <geom name="MF_L0_plate" class="l0_plate"/>
            <body name="MF_L21" pos="0 0 0.0675">
              <joint name="MF_J21" class="flex_joint"/>
              <geom name="MF_L1_servo" class="servo"/>
              <geom class="bracket"/>
              <body name="MF_L22" pos="0 0 0.068">
                <joint name="MF_J22" class="flex_joint"/>
                <geom class="bracket" mass="0.014"/>
                <geom name="MF_tip" class="tip"/>
                <geom name="MF_L2_bracket" class="u_bracket"/>
                <geom name="MF_tipbox" class="tipbox"/>
                <site name="MF_tip" pos="0 0 0.076" size="0.01" rgba="0.3 1 0.3 1"/>
              </body>
            </body>
          </body>
        </body>

        <body name="TH_base" pos="-0.06 0 0.003" euler="0 0 -1.57">
          <geom name="TH_base" type="box" size="0.024 0.0175 0.015" pos="0.012 0 0.014" mass="0.093"/>
          <body name="TH_L30" pos="0 0 0.01425" euler="0 0 3.14159265">
            <joint name="TH_J30" class="top_joint"/>
            <geom class="servo"/>
            <geom class="bracket"/>
            <geom name="TH_L0_plate" class="l0_plate"/>
            <body name="TH_L31" pos="0 0 0.0675">
              <joint name="TH_J31" class="flex_joint"/>
              <geom name="TH_L1_servo" class="servo"/>
              <geom class="bracket"/>
              <body name="TH_L32" pos="0 0 0.068">
                <joint name="TH_J32" class="flex_joint"/>
                <geom class="bracket" mass="0.014"/>
                <geom name="TH_tip" class="tip"/>
                <geom name="TH_L2_bracket" class="u_bracket"/>
                <geom name="TH_tipbox" class="tipbox"/>
                <site name="TH_tip" pos="0 0 0.076" size="0.01" rgba="0.3 0.3 1 1"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Valve: hub plus three horizontal radial capsule arms 120 degrees apart, hinged about world z. -->
    <body name="valve" pos="0 0 0.0481" childclass="valve">
      <joint name="valve" type="hinge" axis="0 0 1" range="-6.28 6.28"/>
      <geom name="hub" type="cylinder" size="0.02 0.0275" pos="0 0 0.027"/>
      <geom name="arm0" type="capsule" size="0.021" fromto="0.003 0 0.054  0.073 0 0.054"/>
      <geom name="arm1" type="capsule" size="0.021" fromto="-0.0015 0.0026 0.054  -0.0365 0.06322 0.054"/>
      <geom name="arm2" type="capsule" size="0.021" fromto="-0.0015 -0.0026 0.054  -0.0365 -0.06322 0.054"/>
      <site name="valve_mark" type="capsule" size="0.003" fromto="0 0 0.076  0.075 0 0.076" rgba="0 0 1 1"/>
    </body>
    <site name="target_mark" type="capsule" size="0.003" fromto="0 0 0.002  -0.08 0 0.002" rgba="0 1 0 1"/>
  </worldbody>

  <contact>
    <!-- Fingertips against the valve arms (plastic on plastic). -->
    <pair name="FF_tip-arm0" geom1="FF_tip" geom2="arm0"/>
    <pair name="FF_tip-arm1" geom1="FF_tip" geom2="arm1"/>
    <pair name="FF_tip-arm2" geom1="FF_tip" geom2="arm2"/>
    <pair name="MF_tip-arm0" geom1="MF_tip" geom2="arm0"/>
    <pair name="MF_tip-arm1" geom1="MF_tip" geom2="arm1"/>
    <pair name="MF_tip-arm2" geom1="MF_tip" geom2="arm2"/>
    <pair name="TH_tip-arm0" geom1="TH_tip" geom2="arm0"/>
    <pair name="TH_tip-arm1" geom1="TH_tip" geom2="arm1"/>
    <pair name="TH_tip-arm2" geom1="TH_tip" geom2="arm2"/>
    <!-- Two fingers: plastic on plastic (tips, tip plates). -->
    <pair name="FF_tip-MF_tip" geom1="FF_tip" geom2="MF_tip"/>
    <pair name="MF_tip-TH_tip" geom1="MF_tip" geom2="TH_tip"/>
    <pair name="TH_tip-FF_tip" geom1="TH_tip" geom2="FF_tip"/>
    <pair name="FF_tip-MF_tipbox" geom1="FF_tip" geom2="MF_tipbox"/>
    <pair name="FF_tip-TH_tipbox" geom1="FF_tip" geom2="TH_tipbox"/>
    <pair name="MF_tip-FF_tipbox" geom1="MF_tip" geom2="FF_tipbox"/>
    <pair name="MF_tip-TH_tipbox" geom1="MF_tip" geom2="TH_tipbox"/>
    <pair name="TH_tip-FF_tipbox" geom1="TH_tip" geom2="FF_tipbox"/>
    <pair name="TH_tip-MF_tipbox" geom1="TH_tip" geom2="MF_tipbox"/>
    <pair name="FF_tipbox-MF_tipbox" geom1="FF_tipbox" geom2="MF_tipbox"/>
    <pair name="MF_tipbox-TH_tipbox" geom1="MF_tipbox" geom2="TH_tipbox"/>
    <pair name="TH_tipbox-FF_tipbox" geom1="TH_tipbox" geom2="FF_tipbox"/>
    <!-- Two fingers: a fingertip part against metal (servo, bracket), and metal on metal. -->
    <pair name="FF_tip-MF_L1_servo" class="metal" geom1="FF_tip" geom2="MF_L1_servo"/>
    <pair name="FF_tip-MF_L2_bracket" class="metal" geom1="FF_tip" geom2="MF_L2_bracket"/>
    <pair name="FF_tipbox-MF_L1_servo" class="metal" geom1="FF_tipbox" geom2="MF_L1_servo"/>
    <pair name="FF_tipbox-MF_L2_bracket" class="metal" geom1="FF_tipbox" geom2="MF_L2_bracket"/>
    <pair name="FF_tip-TH_L1_servo" class="metal" geom1="FF_tip" geom2="TH_L1_servo"/>
    <pair name="FF_tip-TH_L2_bracket" class="metal" geom1="FF_tip" geom2="TH_L2_bracket"/>
    <pair name="FF_tipbox-TH_L1_servo" class="metal" geom1="FF_tipbox" geom2="TH_L1_servo"/>
    <pair name="FF_tipbox-TH_L2_bracket" class="metal" geom1="FF_tipbox" geom2="TH_L2_bracket"/>
    <pair name="MF_tip-FF_L1_servo" class="metal" geom1="MF_tip" geom2="FF_L1_servo"/>
    <pair name="MF_tip-FF_L2_bracket" class="metal" geom1="MF_tip" geom2="FF_L2_bracket"/>
    <pair name="MF_tipbox-FF_L1_servo" class="metal" geom1="MF_tipbox" geom2="FF_L1_servo"/>
    <pair name="MF_tipbox-FF_L2_bracket" class="metal" geom1="MF_tipbox" geom2="FF_L2_bracket"/>
    <pair name="MF_tip-TH_L1_servo" class="metal" geom1="MF_tip" geom2="TH_L1_servo"/>
    <pair name="MF_tip-TH_L2_bracket" class="metal" geom1="MF_tip" geom2="TH_L2_bracket"/>
    <pair name="MF_tipbox-TH_L1_servo" class="metal" geom1="MF_tipbox" geom2="TH_L1_servo"/>
    <pair name="MF_tipbox-TH_L2_bracket" class="metal" geom1="MF_tipbox" geom2="TH_L2_bracket"/>
    <pair name="TH_tip-FF_L1_servo" class="metal" geom1="TH_tip" geom2="FF_L1_servo"/>
    <pair name="TH_tip-FF_L2_bracket" class="metal" geom1="TH_tip" geom2="FF_L2_bracket"/>
    <pair name="TH_tipbox-FF_L1_servo" class="metal" geom1="TH_tipbox" geom2="FF_L1_servo"/>
    <pair name="TH_tipbox-FF_L2_bracket" class="metal" geom1="TH_tipbox" geom2="FF_L2_bracket"/>
    <pair name="TH_tip-MF_L1_servo" class="metal" geom1="TH_tip" geom2="MF_L1_servo"/>
    <pair name="TH_tip-MF_L2_bracket" class="metal" geom1="TH_tip" geom2="MF_L2_bracket"/>
    <pair name="TH_tipbox-MF_L1_servo" class="metal" geom1="TH_tipbox" geom2="MF_L1_servo"/>
    <pair name="TH_tipbox-MF_L2_bracket" class="metal" geom1="TH_tipbox" geom2="MF_L2_bracket"/>
    <pair name="FF_L2_bracket-MF_L2_bracket" class="metal" geom1="FF_L2_bracket" geom2="MF_L2_bracket"/>
    <pair name="MF_L2_bracket-TH_L2_bracket" class="metal" geom1="MF_L2_bracket" geom2="TH_L2_bracket"/>
    <pair name="TH_L2_bracket-FF_L2_bracket" class="metal" geom1="TH_L2_bracket" geom2="FF_L2_bracket"/>
    <pair name="FF_L2_bracket-MF_L1_servo" class="metal" geom1="FF_L2_bracket" geom2="MF_L1_servo"/>
    <pair name="FF_L2_bracket-TH_L1_servo" class="metal" geom1="FF_L2_bracket" geom2="TH_L1_servo"/>
    <pair name="MF_L2_bracket-FF_L1_servo" class="metal" geom1="MF_L2_bracket" geom2="FF_L1_servo"/>
    <pair name="MF_L2_bracket-TH_L1_servo" class="metal" geom1="MF_L2_bracket" geom2="TH_L1_servo"/>
    <pair name="TH_L2_bracket-FF_L1_servo" class="metal" geom1="TH_L2_bracket" geom2="FF_L1_servo"/>
    <pair name="TH_L2_bracket-MF_L1_servo" class="metal" geom1="TH_L2_bracket" geom2="MF_L1_servo"/>
    <pair name="FF_L1_servo-MF_L1_servo" class="metal" geom1="FF_L1_servo" geom2="MF_L1_servo"/>
    <pair name="MF_L1_servo-TH_L1_servo" class="metal" geom1="MF_L1_servo" geom2="TH_L1_servo"/>
    <pair name="TH_L1_servo-FF_L1_servo" class="metal" geom1="TH_L1_servo" geom2="FF_L1_servo"/>
    <!-- A finger's first link against its own base (the base is fixed, so MuJoCo's parent filter
         does not apply in ROBEL's model either). -->
    <pair name="FF_L0_plate-FF_base" class="metal" geom1="FF_L0_plate" geom2="FF_base"/>
    <pair name="MF_L0_plate-MF_base" class="metal" geom1="MF_L0_plate" geom2="MF_base"/>
    <pair name="TH_L0_plate-TH_base" class="metal" geom1="TH_L0_plate" geom2="TH_base"/>
  </contact>

  <actuator>
    <position name="FF_J10" joint="FF_J10" class="top_joint"/>
    <position name="FF_J11" joint="FF_J11" class="claw"/>
    <position name="FF_J12" joint="FF_J12" class="claw"/>
    <position name="MF_J20" joint="MF_J20" class="top_joint"/>
    <position name="MF_J21" joint="MF_J21" class="claw"/>
    <position name="MF_J22" joint="MF_J22" class="claw"/>
    <position name="TH_J30" joint="TH_J30" class="top_joint"/>
    <position name="TH_J31" joint="TH_J31" class="claw"/>
    <position name="TH_J32" joint="TH_J32" class="claw"/>
  </actuator>
</mujoco>
