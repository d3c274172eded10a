<!--
  D'Claw (three fingers, three joints each) over a three-arm valve: the DClawTurnFixed scene.

  Built from ROBEL's published geometry, masses, joints and actuators (see envs/dclaw.py), with primitive
  geoms only. Link masses are lumped into one servo box and one bracket box per link so that each link
  keeps ROBEL's mass and roughly its inertia. Collision is restricted to explicit capsule pairs:
  fingertip-valve arm and fingertip-fingertip, which are the contacts that occur in this task.
  Solver settings here are the faithful ones; envs/dclaw.py applies the named physics profiles.
-->
<mujoco model="dclaw_turn_fixed">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" iterations="50" ls_iterations="50" tolerance="1e-10" solver="Newton"
          cone="elliptic" integrator="Euler" jacobian="dense" gravity="0 0 -9.81"/>

  <default>
    <!-- Plastic fingertip on plastic valve: ROBEL's friction and contact margin, torsional friction on. -->
    <pair condim="4" friction="0.2 0.2 0.005 0.0001 0.0001" margin="0.0005"/>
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
          <geom type="box" size="0.024 0.0175 0.015" pos="0.012 0 0.014" mass="0.093"/>
          <body name="FF_L10" pos="0 0 0.01425" euler="0 0 3.14159265">
            <joint name="FF_J10" class="top_joint"/>
            <geom class="servo"/>
            <geom class="bracket"/>
            <body name="FF_L11" pos="0 0 0.0675">
              <joint name="FF_J11" class="flex_joint"/>
              <geom class="servo"/>
              <geom class="bracket"/>
              <body name="FF_L12" pos="0 0 0.068">
                <joint name="FF_J12" class="flex_joint"/>
                <geom class="bracket" mass="0.014"/>
                <geom name="FF_tip" class="tip"/>
                <site name="FF_tip" pos="0 0 0.076" size="0.01" rgba="1 0.3 0.3 1"/>
              </body>
            </body>
          </body>
        </body>

        <body name="MF_base" pos="0.03 0.052 0.003" euler="0 0 2.6">
          <geom type="box" size="0.024 0.0175 0.015" pos="0.012 0 0.014" mass="0.093"/>
          <body name="MF_L20" pos="0 0 0.01425" euler="0 0 3.14159265">
            <joint name="MF_J20" class="top_joint"/>
            <geom class="servo"/>
            <geom class="bracket"/>
            <body name="MF_L21" pos="0 0 0.0675">
              <joint name="MF_J21" class="flex_joint"/>
              <geom class="servo"/>
              <geom class="bracket"/>
              <body name="MF_L22" pos="0 0 0.068">
                <joint name="MF_J22" class="flex_joint"/>
                <geom class="bracket" mass="0.014"/>
                <geom name="MF_tip" class="tip"/>
                <site name="MF_tip" pos="0 0 0.076" size="0.01" rgba="0.3 1 0.3 1"/>
              </body>
            </body>
          </body>
        </body>

        <body name="TH_base" pos="-0.06 0 0.003" euler="0 0 -1.57">
          <geom type="box" size="0.024 0.0175 0.015" pos="0.012 0 0.014" mass="0.093"/>
          <body name="TH_L30" pos="0 0 0.01425" euler="0 0 3.14159265">
            <joint name="TH_J30" class="top_joint"/>
            <geom class="servo"/>
            <geom class="bracket"/>
            <body name="TH_L31" pos="0 0 0.0675">
              <joint name="TH_J31" class="flex_joint"/>
              <geom class="servo"/>
              <geom class="bracket"/>
              <body name="TH_L32" pos="0 0 0.068">
                <joint name="TH_J32" class="flex_joint"/>
                <geom class="bracket" mass="0.014"/>
                <geom name="TH_tip" class="tip"/>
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
    <!-- Fingertips against the valve arms, and against each other. -->
    <pair name="FF_arm0" geom1="FF_tip" geom2="arm0"/>
    <pair name="FF_arm1" geom1="FF_tip" geom2="arm1"/>
    <pair name="FF_arm2" geom1="FF_tip" geom2="arm2"/>
    <pair name="MF_arm0" geom1="MF_tip" geom2="arm0"/>
    <pair name="MF_arm1" geom1="MF_tip" geom2="arm1"/>
    <pair name="MF_arm2" geom1="MF_tip" geom2="arm2"/>
    <pair name="TH_arm0" geom1="TH_tip" geom2="arm0"/>
    <pair name="TH_arm1" geom1="TH_tip" geom2="arm1"/>
    <pair name="TH_arm2" geom1="TH_tip" geom2="arm2"/>
    <pair name="FF_MF" geom1="FF_tip" geom2="MF_tip"/>
    <pair name="MF_TH" geom1="MF_tip" geom2="TH_tip"/>
    <pair name="TH_FF" geom1="TH_tip" geom2="FF_tip"/>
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
