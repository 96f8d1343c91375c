<!-- A 10-DoF string marionette after the seed's Hootan: the torso is bolted to
     the puppeteer platform, each limb is pulled by two strings, each string is
     reeled by a servo spool on the rack above.  A second, hand-held control (a
     mocap body) carries the mentor's own strings.  SI units. -->
<mujoco model="marionette">
  <compiler angle="degree" autolimits="true"/>
  <!-- 10 ms steps: the stiffest thing is a spool servo (~6 Hz), so 10 ms is
       stable with implicitfast; no contacts (the puppet hangs in air). -->
  <option timestep="0.01" integrator="implicitfast" solver="Newton"
          iterations="6" ls_iterations="6" cone="pyramidal" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <size memory="4M"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <quality shadowsize="0"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" density="600" material="wood"/>
    <!-- Loose wooden pivots: light damping so limbs swing and then settle
         (damping ratio ~0.1 for a hanging arm; about a second to settle). -->
    <joint type="hinge" damping="0.006" armature="0.0002" limited="true"/>
    <site size="0.004" rgba="0.3 0.3 0.3 1" group="3"/>
    <tendon width="0.0012" rgba="0.92 0.92 0.88 1" limited="true"/>
    <default class="spool">
      <!-- A geared servo reeling a 1 cm spool: the rotor inertia reflected
           through the gears shows up as armature on the reel's slide. -->
      <joint type="slide" axis="0 0 1" damping="2" armature="0.3" range="-0.01 0.27"/>
      <geom type="cylinder" size="0.012 0.008" rgba="0.15 0.15 0.18 1" density="1000"/>
    </default>
    <default class="servo">
      <!-- ctrl = reeled string length (m); forcerange = stall force. -->
      <position kp="400" dampratio="1" ctrlrange="0 0.25" forcerange="-6 6"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.30 0.34 0.40" rgb2="0.33 0.37 0.43" width="64" height="64"/>
    <material name="backdrop" texture="grid" texrepeat="6 6" specular="0" shininess="0"/>
    <material name="wood" rgba="0.80 0.68 0.50 1" specular="0.1"/>
    <material name="cloth" rgba="0.25 0.45 0.70 1" specular="0.05"/>
    <material name="marker" rgba="0.85 0.05 0.05 1" emission="0.1" specular="0" shininess="0"/>
    <material name="marker_right" rgba="0.05 0.15 0.9 1" emission="0.1" specular="0" shininess="0"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 -0.6 2.0" dir="0 0.3 -1" diffuse="0.6 0.6 0.6" directional="true"/>
    <geom name="backdrop" type="plane" pos="0 0.45 0.8" zaxis="0 -1 0" size="1.5 1.5 0.01" material="backdrop"/>
    <camera name="front" pos="0 -1.05 0.76" xyaxes="1 0 0 0 0 1" fovy="45" resolution="640 480"/>

    <!-- The puppeteer platform with the servo rack. -->
    <body name="platform" pos="0 0 1.30">
      <geom name="rack" type="box" size="0.34 0.16 0.012" pos="0 0 0.03" rgba="0.35 0.3 0.25 1"/>
      <geom name="hanger" type="capsule" fromto="0 0 0.02 0 0 -0.30" size="0.006" rgba="0.35 0.3 0.25 1"/>
      <!-- Pulleys (fixed eyelets on the rack); offset from the pivots so a
           string has a lever arm. -->
      <site name="p_lelbow" pos="0.27 -0.06 0"/>
      <site name="p_lhand"  pos="0.15 -0.06 0"/>
      <site name="p_relbow" pos="-0.27 -0.06 0"/>
      <site name="p_rhand"  pos="-0.15 -0.06 0"/>
      <site name="p_lknee"  pos="0.06 -0.12 0"/>
      <site name="p_lfoot"  pos="0.06 0.12 0"/>
      <site name="p_rknee"  pos="-0.06 -0.12 0"/>
      <site name="p_rfoot"  pos="-0.06 0.12 0"/>
      <body name="spool_lelbow" childclass="spool" pos="0.27 -0.06 0.04"><joint name="s_lelbow"/><geom/><site name="r_lelbow"/></body>
      <body name="spool_lhand"  childclass="spool" pos="0.15 -0.06 0.04"><joint name="s_lhand"/><geom/><site name="r_lhand"/></body>
      <body name="spool_relbow" childclass="spool" pos="-0.27 -0.06 0.04"><joint name="s_relbow"/><geom/><site name="r_relbow"/></body>
      <body name="spool_rhand"  childclass="spool" pos="-0.15 -0.06 0.04"><joint name="s_rhand"/><geom/><site name="r_rhand"/></body>
      <body name="spool_lknee"  childclass="spool" pos="0.06 -0.12 0.04"><joint name="s_lknee"/><geom/><site name="r_lknee"/></body>
      <body name="spool_lfoot"  childclass="spool" pos="0.06 0.12 0.04"><joint name="s_lfoot"/><geom/><site name="r_lfoot"/></body>
      <body name="spool_rknee"  childclass="spool" pos="-0.06 -0.12 0.04"><joint name="s_rknee"/><geom/><site name="r_rknee"/></body>
      <body name="spool_rfoot"  childclass="spool" pos="-0.06 0.12 0.04"><joint name="s_rfoot"/><geom/><site name="r_rfoot"/></body>
    </body>

    <!-- The puppet: back bolted to the platform (no free joint), as on Hootan. -->
    <body name="torso" pos="0 0 0.90">
      <geom name="torso" type="capsule" fromto="0 0 -0.10 0 0 0.06" size="0.055" material="cloth"/>
      <geom name="head" type="sphere" size="0.05" pos="0 0 0.13" material="wood"/>
      <geom name="nose" type="sphere" size="0.01" pos="0 -0.05 0.13" material="wood"/>

      <!-- Left arm (puppet's left = +x, on the image's right). -->
      <body name="l_upperarm" pos="0.085 0 0.04">
        <joint name="l_shoulder_flex" axis="1 0 0" range="-40 40"/>
        <joint name="l_shoulder_abd" axis="0 -1 0" range="-15 125"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.016" material="cloth"/>
        <site name="a_lelbow" pos="0 0 -0.12"/>
        <body name="l_forearm" pos="0 0 -0.12">
          <joint name="l_elbow" axis="0 -1 0" range="0 150"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.11" size="0.013" material="wood"/>
          <body name="l_hand" pos="0 0 -0.125">
            <geom name="l_palm" type="box" size="0.018 0.010 0.022" material="wood"/>
            <site name="a_lhand" pos="0 0 0.01"/>
            <!-- A flat round sticker on the palm, facing the camera. -->
            <geom name="marker" type="cylinder" size="0.016 0.0015" pos="0 -0.0115 0" zaxis="0 -1 0" material="marker"/>
            <site name="marker" pos="0 -0.013 0" size="0.004" group="4"/>
          </body>
        </body>
      </body>

      <!-- Right arm, mirrored. -->
      <body name="r_upperarm" pos="-0.085 0 0.04">
        <joint name="r_shoulder_flex" axis="1 0 0" range="-40 40"/>
        <joint name="r_shoulder_abd" axis="0 1 0" range="-15 125"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.016" material="cloth"/>
        <site name="a_relbow" pos="0 0 -0.12"/>
        <body name="r_forearm" pos="0 0 -0.12">
          <joint name="r_elbow" axis="0 1 0" range="0 150"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.11" size="0.013" material="wood"/>
          <body name="r_hand" pos="0 0 -0.125">
            <geom name="r_palm" type="box" size="0.018 0.010 0.022" material="wood"/>
            <site name="a_rhand" pos="0 0 0.01"/>
            <!-- The right palm's sticker, in its own colour.  Massless, so the
                 puppet moves exactly as it did before the right palm was marked. -->
            <geom name="marker_right" mass="0" type="cylinder" size="0.016 0.0015" pos="0 -0.0115 0" zaxis="0 -1 0" material="marker_right"/>
            <site name="marker_right" pos="0 -0.013 0" size="0.004" group="4"/>
          </body>
        </body>
      </body>

      <!-- Legs: hip and knee flex in the sagittal plane. -->
      <body name="l_thigh" pos="0.045 0 -0.15">
        <joint name="l_hip" axis="1 0 0" range="-20 100"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.14" size="0.02" material="cloth"/>
        <site name="a_lknee" pos="0 -0.01 -0.14"/>
        <body name="l_shin" pos="0 0 -0.14">
          <joint name="l_knee" axis="1 0 0" range="-120 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.13" size="0.016" material="wood"/>
          <geom type="box" size="0.02 0.035 0.01" pos="0 -0.02 -0.14" material="wood"/>
          <site name="a_lfoot" pos="0 0.005 -0.13"/>
        </body>
      </body>
      <body name="r_thigh" pos="-0.045 0 -0.15">
        <joint name="r_hip" axis="1 0 0" range="-20 100"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.14" size="0.02" material="cloth"/>
        <site name="a_rknee" pos="0 -0.01 -0.14"/>
        <body name="r_shin" pos="0 0 -0.14">
          <joint name="r_knee" axis="1 0 0" range="-120 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.13" size="0.016" material="wood"/>
          <geom type="box" size="0.02 0.035 0.01" pos="0 -0.02 -0.14" material="wood"/>
          <site name="a_rfoot" pos="0 0.005 -0.13"/>
        </body>
      </body>
    </body>

    <!-- The mentor's hand-held control: a cross bar moved by a script (mocap),
         with its own strings to the left arm.  Parked close to the arm, where
         its strings hang slack. -->
    <body name="mentor" mocap="true" pos="0.15 0.08 0.84">
      <geom type="box" size="0.07 0.008 0.008" rgba="0.45 0.28 0.15 1"/>
      <site name="m_elbow" pos="0.06 0 0"/>
      <site name="m_hand" pos="-0.02 0 0"/>
    </body>
    <!-- The puppeteer's other hand: the mirror image, with strings to the
         right arm (a two-handed performance moves both controls). -->
    <body name="mentor_right" mocap="true" pos="-0.15 0.08 0.84">
      <geom type="box" size="0.07 0.008 0.008" rgba="0.45 0.28 0.15 1"/>
      <site name="m_relbow" pos="-0.06 0 0"/>
      <site name="m_rhand" pos="0.02 0 0"/>
    </body>
  </worldbody>

  <tendon>
    <!-- Strings: limb eyelet -> rack pulley -> spool.  The length limit makes
         each string inextensible; below the limit it is slack. -->
    <spatial name="lelbow" range="0 0.5679"><site site="a_lelbow"/><site site="p_lelbow"/><site site="r_lelbow"/></spatial>
    <spatial name="lhand"  range="0 0.6515"><site site="a_lhand"/><site site="p_lhand"/><site site="r_lhand"/></spatial>
    <spatial name="relbow" range="0 0.5679"><site site="a_relbow"/><site site="p_relbow"/><site site="r_relbow"/></spatial>
    <spatial name="rhand"  range="0 0.6515"><site site="a_rhand"/><site site="p_rhand"/><site site="r_rhand"/></spatial>
    <spatial name="lknee"  range="0 0.7489"><site site="a_lknee"/><site site="p_lknee"/><site site="r_lknee"/></spatial>
    <spatial name="lfoot"  range="0 0.8782"><site site="a_lfoot"/><site site="p_lfoot"/><site site="r_lfoot"/></spatial>
    <spatial name="rknee"  range="0 0.7489"><site site="a_rknee"/><site site="p_rknee"/><site site="r_rknee"/></spatial>
    <spatial name="rfoot"  range="0 0.8782"><site site="a_rfoot"/><site site="p_rfoot"/><site site="r_rfoot"/></spatial>
    <!-- The mentor's strings. -->
    <spatial name="m_lelbow" range="0 0.30" rgba="0.95 0.85 0.4 1"><site site="m_elbow"/><site site="a_lelbow"/></spatial>
    <spatial name="m_lhand"  range="0 0.36" rgba="0.95 0.85 0.4 1"><site site="m_hand"/><site site="a_lhand"/></spatial>
    <spatial name="m_relbow" range="0 0.30" rgba="0.95 0.85 0.4 1"><site site="m_relbow"/><site site="a_relbow"/></spatial>
    <spatial name="m_rhand"  range="0 0.36" rgba="0.95 0.85 0.4 1"><site site="m_rhand"/><site site="a_rhand"/></spatial>
  </tendon>

  <actuator>
    <position class="servo" name="lelbow" joint="s_lelbow"/>
    <position class="servo" name="lhand"  joint="s_lhand"/>
    <position class="servo" name="relbow" joint="s_relbow"/>
    <position class="servo" name="rhand"  joint="s_rhand"/>
    <position class="servo" name="lknee"  joint="s_lknee"/>
    <position class="servo" name="lfoot"  joint="s_lfoot"/>
    <position class="servo" name="rknee"  joint="s_rknee"/>
    <position class="servo" name="rfoot"  joint="s_rfoot"/>
  </actuator>
</mujoco>
