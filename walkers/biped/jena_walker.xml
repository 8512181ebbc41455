<!--
  A planar 7-segment spring-legged biped in the spirit of the JenaWalker II
  (trunk; thigh, shank and foot per leg). Written for torchpilco (walkers.biped).

  Conventions
  - x forward, z up; the model moves in the x-z (sagittal) plane. The legs are drawn
    0.05 m left (+y) and right (-y) of the trunk but never leave their planes.
  - Root: slide x, slide z and a trunk pitch hinge that a stiff torsional spring holds
    upright (the boom of the real robot; the biped has no pitch stability of its own).
  - Hips are the only actuated joints (two torque motors). Knees and ankles are passive
    and held only by tension springs (spatial tendons, springlength "0 l0": no force when
    shorter than l0, k (l - l0) when longer):
      rf  hip-knee front (bi-articular, rectus femoris), wraps the hip and knee pulleys
      ham hip-knee back  (bi-articular, hamstrings), wraps the hip pulley
      vas knee front     (mono-articular, vasti), wraps the knee pulley (a patella)
      gas knee-ankle back (bi-articular, gastrocnemius), wraps the back of the knee pulley
      sol ankle back     (mono-articular, soleus) to the heel lever
      ta  ankle front    (mono-articular, tibialis anterior) to the mid-foot
  - Joint signs: hip > 0 swings the thigh forward (flexion), knee > 0 bends it (flexion,
    the shank rotates backward), ankle > 0 lifts the toes (dorsiflexion). The knee has an
    extension stop at 0.08 rad of flexion.
  - Feet: a heel and a ball contact sphere (r = 0.01 m) per foot; contacts are listed from
    0.5 mm above the floor (margin = gap = 0.5 mm, so forces act only on touching), which
    keeps the contact flags free of flicker. Sensors give the 23-D observation and contacts.
  - Segments: trunk 2.0 kg (0.1 x 0.16 x 0.2 m box above the hips), thigh 0.2 m / 0.25 kg,
    shank 0.2 m / 0.15 kg, foot 0.05 kg (heel 0.03 m behind, ball 0.08 m ahead of the ankle,
    both 0.03 m below it); 2.9 kg in all; standing, the hips are 0.45 m high and the heels 2 cm up.
  - Stiffnesses, rest lengths, damping, trunk spring, friction and the torque limit are
    overwritten from walkers.biped.BipedParams when the environment loads the model; the
    values written here equal the BipedParams defaults (tests check this).
  - Timestep 1/3240 s (3240 Hz): 54 physics steps per 60 Hz control step.
-->
<mujoco model="jena_walker">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00030864197530864197" integrator="Euler" gravity="0 0 -9.81"/>

  <default>
    <joint damping="0" armature="0" solreflimit="0.002 1"/>
    <geom contype="2" conaffinity="1" condim="3" friction="1.0 0.005 0.0001" solref="0.004 1"/>
    <site size="0.006" rgba="0.1 0.1 0.1 1"/>
    <tendon width="0.002"/>
    <default class="foot">
      <!-- contacts are listed from 0.5 mm above the floor (margin) but push only below 0 (gap):
           "flight" means all four foot spheres are more than 0.5 mm above the floor -->
      <geom margin="0.0005" gap="0.0005"/>
    </default>
    <default class="passive">
      <joint damping="0.027"/>
    </default>
    <default class="pulley">
      <geom type="cylinder" contype="0" conaffinity="0" mass="0" group="3" rgba="0.5 0.5 0.5 0.3"/>
    </default>
    <default class="side">
      <site size="0.002" group="3"/>
    </default>
    <default class="attach">
      <site size="0.004" rgba="0.3 0.3 0.3 1"/>
    </default>
    <default class="bi">
      <tendon rgba="0.95 0.7 0.1 1"/>
    </default>
    <default class="mono">
      <tendon rgba="0.1 0.7 0.3 1"/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.7 0.7 0.7"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" texuniform="true"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 -2 3" dir="0 1 -1.5" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="1" conaffinity="2"/>

    <body name="trunk" pos="0 0 0.45">
      <camera name="side" pos="0 -1.4 -0.15" xyaxes="1 0 0 0 0 1" mode="trackcom"/>
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_pitch" type="hinge" axis="0 -1 0" stiffness="100" damping="2"/>
      <geom name="trunk" type="box" pos="0 0 0.1" size="0.05 0.08 0.1" mass="2.0"
            rgba="0.6 0.6 0.6 1"/>
      <site name="body" pos="0 0 0.1"/>
      <site name="left_pelvis_front" pos="0.03 0.05 0.1" class="attach"/>
      <site name="left_pelvis_back" pos="-0.03 0.05 0.1" class="attach"/>
      <site name="right_pelvis_front" pos="0.03 -0.05 0.1" class="attach"/>
      <site name="right_pelvis_back" pos="-0.03 -0.05 0.1" class="attach"/>

      <!-- left leg (blue) -->
      <body name="left_thigh" pos="0 0.05 0">
        <joint name="left_hip" type="hinge" axis="0 -1 0" range="-1.6 1.6"/>
        <geom name="left_thigh" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.015" mass="0.25"
              rgba="0.2 0.4 0.9 1"/>
        <geom name="left_hip_pulley" class="pulley" fromto="0 -0.012 0 0 0.012 0" size="0.03"/>
        <site name="left_hip" pos="0 0 0"/>
        <site name="left_hip_front" pos="0.05 0 0" class="side"/>
        <site name="left_hip_back" pos="-0.05 0 0" class="side"/>
        <site name="left_rf_via" pos="0.03 0 -0.1" class="attach"/>
        <site name="left_ham_via" pos="-0.03 0 -0.1" class="attach"/>
        <site name="left_vas_o" pos="0.025 0 -0.12" class="attach"/>
        <site name="left_gas_o" pos="-0.025 0 -0.12" class="attach"/>
        <site name="left_knee_front" pos="0.05 0 -0.2" class="side"/>
        <site name="left_knee_back" pos="-0.05 0 -0.2" class="side"/>
        <body name="left_shank" pos="0 0 -0.2">
          <joint name="left_knee" type="hinge" axis="0 1 0" range="0.08 1.7" class="passive"/>
          <geom name="left_shank" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.012" mass="0.15"
                rgba="0.2 0.4 0.9 1"/>
          <geom name="left_knee_pulley" class="pulley" fromto="0 -0.012 0 0 0.012 0" size="0.025"/>
          <site name="left_knee" pos="0 0 0"/>
          <site name="left_shank_front" pos="0.025 0 -0.08" class="attach"/>
          <site name="left_shank_back" pos="-0.025 0 -0.08" class="attach"/>
          <site name="left_sol_o" pos="-0.025 0 -0.10" class="attach"/>
          <site name="left_ta_o" pos="0.025 0 -0.10" class="attach"/>
          <body name="left_foot" pos="0 0 -0.2">
            <joint name="left_ankle" type="hinge" axis="0 -1 0" range="-1.0 0.9" class="passive"/>
            <geom name="left_foot" type="capsule" fromto="-0.03 0 -0.03 0.08 0 -0.03" size="0.008"
                  mass="0.05" rgba="0.2 0.4 0.9 1" contype="0" conaffinity="0"/>
            <geom name="left_heel" class="foot" type="sphere" pos="-0.03 0 -0.03" size="0.01" mass="0"
                  rgba="0.2 0.4 0.9 1"/>
            <geom name="left_ball" class="foot" type="sphere" pos="0.08 0 -0.03" size="0.01" mass="0"
                  rgba="0.2 0.4 0.9 1"/>
            <site name="left_ankle" pos="0 0 0"/>
            <site name="left_heel" pos="-0.03 0 -0.03"/>
            <site name="left_ball" pos="0.08 0 -0.03"/>
            <site name="left_calc" pos="-0.03 0 0.0" class="attach"/>
            <site name="left_ta_i" pos="0.03 0 -0.01" class="attach"/>
          </body>
        </body>
      </body>

      <!-- right leg (red) -->
      <body name="right_thigh" pos="0 -0.05 0">
        <joint name="right_hip" type="hinge" axis="0 -1 0" range="-1.6 1.6"/>
        <geom name="right_thigh" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.015" mass="0.25"
              rgba="0.9 0.25 0.2 1"/>
        <geom name="right_hip_pulley" class="pulley" fromto="0 -0.012 0 0 0.012 0" size="0.03"/>
        <site name="right_hip" pos="0 0 0"/>
        <site name="right_hip_front" pos="0.05 0 0" class="side"/>
        <site name="right_hip_back" pos="-0.05 0 0" class="side"/>
        <site name="right_rf_via" pos="0.03 0 -0.1" class="attach"/>
        <site name="right_ham_via" pos="-0.03 0 -0.1" class="attach"/>
        <site name="right_vas_o" pos="0.025 0 -0.12" class="attach"/>
        <site name="right_gas_o" pos="-0.025 0 -0.12" class="attach"/>
        <site name="right_knee_front" pos="0.05 0 -0.2" class="side"/>
        <site name="right_knee_back" pos="-0.05 0 -0.2" class="side"/>
        <body name="right_shank" pos="0 0 -0.2">
          <joint name="right_knee" type="hinge" axis="0 1 0" range="0.08 1.7" class="passive"/>
          <geom name="right_shank" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.012" mass="0.15"
                rgba="0.9 0.25 0.2 1"/>
          <geom name="right_knee_pulley" class="pulley" fromto="0 -0.012 0 0 0.012 0" size="0.025"/>
          <site name="right_knee" pos="0 0 0"/>
          <site name="right_shank_front" pos="0.025 0 -0.08" class="attach"/>
          <site name="right_shank_back" pos="-0.025 0 -0.08" class="attach"/>
          <site name="right_sol_o" pos="-0.025 0 -0.10" class="attach"/>
          <site name="right_ta_o" pos="0.025 0 -0.10" class="attach"/>
          <body name="right_foot" pos="0 0 -0.2">
            <joint name="right_ankle" type="hinge" axis="0 -1 0" range="-1.0 0.9" class="passive"/>
            <geom name="right_foot" type="capsule" fromto="-0.03 0 -0.03 0.08 0 -0.03" size="0.008"
                  mass="0.05" rgba="0.9 0.25 0.2 1" contype="0" conaffinity="0"/>
            <geom name="right_heel" class="foot" type="sphere" pos="-0.03 0 -0.03" size="0.01" mass="0"
                  rgba="0.9 0.25 0.2 1"/>
            <geom name="right_ball" class="foot" type="sphere" pos="0.08 0 -0.03" size="0.01" mass="0"
                  rgba="0.9 0.25 0.2 1"/>
            <site name="right_ankle" pos="0 0 0"/>
            <site name="right_heel" pos="-0.03 0 -0.03"/>
            <site name="right_ball" pos="0.08 0 -0.03"/>
            <site name="right_calc" pos="-0.03 0 0.0" class="attach"/>
            <site name="right_ta_i" pos="0.03 0 -0.01" class="attach"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- left leg: springlength "0 l0" makes each spring pull only (no push when slack) -->
    <spatial name="left_rf" class="bi" stiffness="1000" springlength="0 0.3921">
      <site site="left_pelvis_front"/>
      <geom geom="left_hip_pulley" sidesite="left_hip_front"/>
      <site site="left_rf_via"/>
      <geom geom="left_knee_pulley" sidesite="left_knee_front"/>
      <site site="left_shank_front"/>
    </spatial>
    <spatial name="left_ham" class="bi" stiffness="1000" springlength="0 0.4013">
      <site site="left_pelvis_back"/>
      <geom geom="left_hip_pulley" sidesite="left_hip_back"/>
      <site site="left_ham_via"/>
      <site site="left_shank_back"/>
    </spatial>
    <spatial name="left_vas" class="mono" stiffness="3200" springlength="0 0.1669">
      <site site="left_vas_o"/>
      <geom geom="left_knee_pulley" sidesite="left_knee_front"/>
      <site site="left_shank_front"/>
    </spatial>
    <spatial name="left_gas" class="bi" stiffness="1000" springlength="0 0.2759">
      <site site="left_gas_o"/>
      <geom geom="left_knee_pulley" sidesite="left_knee_back"/>
      <site site="left_calc"/>
    </spatial>
    <spatial name="left_sol" class="mono" stiffness="20000" springlength="0 0.0927">
      <site site="left_sol_o"/>
      <site site="left_calc"/>
    </spatial>
    <spatial name="left_ta" class="mono" stiffness="8000" springlength="0 0.119">
      <site site="left_ta_o"/>
      <site site="left_ta_i"/>
    </spatial>
    <!-- right leg -->
    <spatial name="right_rf" class="bi" stiffness="1000" springlength="0 0.3921">
      <site site="right_pelvis_front"/>
      <geom geom="right_hip_pulley" sidesite="right_hip_front"/>
      <site site="right_rf_via"/>
      <geom geom="right_knee_pulley" sidesite="right_knee_front"/>
      <site site="right_shank_front"/>
    </spatial>
    <spatial name="right_ham" class="bi" stiffness="1000" springlength="0 0.4013">
      <site site="right_pelvis_back"/>
      <geom geom="right_hip_pulley" sidesite="right_hip_back"/>
      <site site="right_ham_via"/>
      <site site="right_shank_back"/>
    </spatial>
    <spatial name="right_vas" class="mono" stiffness="3200" springlength="0 0.1669">
      <site site="right_vas_o"/>
      <geom geom="right_knee_pulley" sidesite="right_knee_front"/>
      <site site="right_shank_front"/>
    </spatial>
    <spatial name="right_gas" class="bi" stiffness="1000" springlength="0 0.2759">
      <site site="right_gas_o"/>
      <geom geom="right_knee_pulley" sidesite="right_knee_back"/>
      <site site="right_calc"/>
    </spatial>
    <spatial name="right_sol" class="mono" stiffness="20000" springlength="0 0.0927">
      <site site="right_sol_o"/>
      <site site="right_calc"/>
    </spatial>
    <spatial name="right_ta" class="mono" stiffness="8000" springlength="0 0.119">
      <site site="right_ta_o"/>
      <site site="right_ta_i"/>
    </spatial>
  </tendon>

  <sensor>
    <!-- the 23-D observation: body velocity, then positions of body and leg points -->
    <framelinvel name="body_vel" objtype="site" objname="body"/>
    <framepos name="body_pos" objtype="site" objname="body"/>
    <framepos name="left_hip_pos" objtype="site" objname="left_hip"/>
    <framepos name="left_knee_pos" objtype="site" objname="left_knee"/>
    <framepos name="left_ankle_pos" objtype="site" objname="left_ankle"/>
    <framepos name="left_heel_pos" objtype="site" objname="left_heel"/>
    <framepos name="left_ball_pos" objtype="site" objname="left_ball"/>
    <framepos name="right_hip_pos" objtype="site" objname="right_hip"/>
    <framepos name="right_knee_pos" objtype="site" objname="right_knee"/>
    <framepos name="right_ankle_pos" objtype="site" objname="right_ankle"/>
    <framepos name="right_heel_pos" objtype="site" objname="right_heel"/>
    <framepos name="right_ball_pos" objtype="site" objname="right_ball"/>
    <!-- foot contacts (flight phases) and contacts that count as a fall -->
    <contact name="left_heel_contact" geom1="left_heel" geom2="floor" num="1" data="found"/>
    <contact name="left_ball_contact" geom1="left_ball" geom2="floor" num="1" data="found"/>
    <contact name="right_heel_contact" geom1="right_heel" geom2="floor" num="1" data="found"/>
    <contact name="right_ball_contact" geom1="right_ball" geom2="floor" num="1" data="found"/>
    <contact name="trunk_contact" geom1="trunk" geom2="floor" num="1" data="found"/>
    <contact name="left_thigh_contact" geom1="left_thigh" geom2="floor" num="1" data="found"/>
    <contact name="left_shank_contact" geom1="left_shank" geom2="floor" num="1" data="found"/>
    <contact name="right_thigh_contact" geom1="right_thigh" geom2="floor" num="1" data="found"/>
    <contact name="right_shank_contact" geom1="right_shank" geom2="floor" num="1" data="found"/>
  </sensor>

  <actuator>
    <motor name="left_hip" joint="left_hip" ctrlrange="-10 10"/>
    <motor name="right_hip" joint="right_hip" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
