<!-- Tello: bgloco's own model from primitive shapes (see ../../../shared/reference/robots.md
     and config.toml beside this file for the published figures and the estimates). Written by
     robots/_generate.py: edit the tables there and rerun.
     Published (robots.md): leg geometry, link masses 9.75 kg (torso + legs). ESTIMATES: torque and speed
     limits, rotor inertia, joint ranges, torso electronics/battery mass (whole robot 18.0 kg),
     arms (the MIT Humanoid arm, placement estimated).
     Conventions: x forward, y left, z up; SI units, radians. The torso is the free body. Every
     body has an explicit <inertial> (geoms carry no mass). Joint damping and frictionloss are
     zero: the controller's PD/damping is the only passive torque, so MuJoCo and pinocchio
     (built from this file) have the same dynamics. Rotor inertia is the joint armature.
     Collisions: robot geoms have contype=1 conaffinity=0, so the robot never collides with itself;
     terrain needs conaffinity=1. Only the feet are meant to touch; torso/leg/arm collision geoms
     exist so that a bad contact can be detected. -->
<mujoco model="tello">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <joint damping="0" frictionloss="0" limited="true"/>
    <motor ctrllimited="true"/>
    <site size="0.01" rgba="1 0.2 0.2 1" group="4"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.7 0.7 0.75 1"/>
    </default>
    <default class="collision">
      <geom contype="1" conaffinity="0" group="3" condim="3" friction="0.9 0.005 0.0001" solref="0.005 1" density="0" rgba="0.9 0.3 0.3 0.4"/>
      <default class="foot">
        <geom rgba="0.9 0.6 0.2 0.5"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- torso: 2.30 kg frame (published) + 2.572 kg electronics/battery (estimate), whole robot 18.0 kg (estimate) -->
    <body name="torso" pos="0 0 0.7">
      <freejoint name="root"/>
      <inertial pos="0 0 0.07" mass="4.872" diaginertia="0.0561904 0.0444976 0.027608"/>
      <geom class="visual" type="box" pos="0 0 0.07" size="0.07 0.11 0.15" rgba="0.2 0.45 0.8 1"/>
      <geom class="visual" type="box" pos="0 0 0.24" size="0.05 0.05 0.03" rgba="0.25 0.27 0.3 1"/>
      <geom class="visual" type="box" pos="0 0 -0.06" size="0.05 0.15 0.03" rgba="0.25 0.27 0.3 1"/>
      <geom name="torso_collision" class="collision" type="box" pos="0 0 0.07" size="0.07 0.11 0.15"/>
      <site name="imu" pos="0 0 0"/>
      <!-- left leg: hip yaw (z), hip roll (x), hip pitch (y), knee (y), ankle pitch (y) -->
      <body name="left_hip_yaw_link" pos="0 0.126 -0.087">
        <joint name="left_hip_yaw" axis="0 0 1" range="-0.6 0.6" armature="0.00216"/>
        <inertial pos="0 0 -0.07" mass="1.33" diaginertia="0.003070083 0.003070083 0.0017955"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.12" size="0.045" rgba="0.25 0.27 0.3 1"/>
        <body name="left_hip_roll_link" pos="0 0 -0.1425">
          <joint name="left_hip_roll" axis="1 0 0" range="-0.5 0.8" armature="0.00432"/>
          <inertial pos="0 0 0" mass="0.44" diaginertia="0.000264 0.000264 0.000264"/>
          <geom class="visual" type="cylinder" fromto="-0.04 0 0 0.04 0 0" size="0.035" rgba="0.25 0.27 0.3 1"/>
          <body name="left_thigh" pos="0 0 0">
            <joint name="left_hip_pitch" axis="0 1 0" range="-1.8 1" armature="0.00432"/>
            <inertial pos="0 0 -0.07" mass="1.54" diaginertia="0.007422574 0.007422574 0.001642667"/>
            <geom class="visual" type="cylinder" fromto="0 -0.045 0 0 0.045 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.02 0 0 -0.2268" size="0.038" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.05 0 0 -0.2" size="0.04"/>
            <body name="left_shank" pos="0 0 -0.2268">
              <joint name="left_knee" axis="0 1 0" range="0 2.4" armature="0.00432"/>
              <inertial pos="0 0 -0.11" mass="0.31" diaginertia="0.001810917 0.001810917 0.000129167"/>
              <geom class="visual" type="cylinder" fromto="0 -0.035 0 0 0.035 0" size="0.032" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.26" size="0.024" rgba="0.72 0.74 0.78 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.23" size="0.025"/>
              <body name="left_foot" pos="0 0 -0.26">
                <joint name="left_ankle_pitch" axis="0 1 0" range="-1.2 1.2" armature="0.00432"/>
                <inertial pos="0.025 0 -0.028" mass="0.1" diaginertia="0.000016667 0.000190833 0.000200833"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.025" size="0.018" rgba="0.25 0.27 0.3 1"/>
                <geom class="visual" type="box" pos="0.025 0 -0.031" size="0.075 0.02 0.008" rgba="0.95 0.55 0.15 1"/>
                <geom name="left_heel_collision" class="foot" type="sphere" pos="-0.05 0 -0.029" size="0.012"/>
                <geom name="left_toe_collision" class="foot" type="sphere" pos="0.1 0 -0.029" size="0.012"/>
                <geom name="left_foot_collision" class="foot" type="capsule" fromto="-0.026 0 -0.029 0.076 0 -0.029" size="0.006"/>
                <site name="left_toe" pos="0.1 0 -0.041"/>
                <site name="left_heel" pos="-0.05 0 -0.041"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- right leg: hip yaw (z), hip roll (x), hip pitch (y), knee (y), ankle pitch (y) -->
      <body name="right_hip_yaw_link" pos="0 -0.126 -0.087">
        <joint name="right_hip_yaw" axis="0 0 1" range="-0.6 0.6" armature="0.00216"/>
        <inertial pos="0 0 -0.07" mass="1.33" diaginertia="0.003070083 0.003070083 0.0017955"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.12" size="0.045" rgba="0.25 0.27 0.3 1"/>
        <body name="right_hip_roll_link" pos="0 0 -0.1425">
          <joint name="right_hip_roll" axis="1 0 0" range="-0.8 0.5" armature="0.00432"/>
          <inertial pos="0 0 0" mass="0.44" diaginertia="0.000264 0.000264 0.000264"/>
          <geom class="visual" type="cylinder" fromto="-0.04 0 0 0.04 0 0" size="0.035" rgba="0.25 0.27 0.3 1"/>
          <body name="right_thigh" pos="0 0 0">
            <joint name="right_hip_pitch" axis="0 1 0" range="-1.8 1" armature="0.00432"/>
            <inertial pos="0 0 -0.07" mass="1.54" diaginertia="0.007422574 0.007422574 0.001642667"/>
            <geom class="visual" type="cylinder" fromto="0 0.045 0 0 -0.045 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.02 0 0 -0.2268" size="0.038" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.05 0 0 -0.2" size="0.04"/>
            <body name="right_shank" pos="0 0 -0.2268">
              <joint name="right_knee" axis="0 1 0" range="0 2.4" armature="0.00432"/>
              <inertial pos="0 0 -0.11" mass="0.31" diaginertia="0.001810917 0.001810917 0.000129167"/>
              <geom class="visual" type="cylinder" fromto="0 0.035 0 0 -0.035 0" size="0.032" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.26" size="0.024" rgba="0.72 0.74 0.78 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.23" size="0.025"/>
              <body name="right_foot" pos="0 0 -0.26">
                <joint name="right_ankle_pitch" axis="0 1 0" range="-1.2 1.2" armature="0.00432"/>
                <inertial pos="0.025 0 -0.028" mass="0.1" diaginertia="0.000016667 0.000190833 0.000200833"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.025" size="0.018" rgba="0.25 0.27 0.3 1"/>
                <geom class="visual" type="box" pos="0.025 0 -0.031" size="0.075 0.02 0.008" rgba="0.95 0.55 0.15 1"/>
                <geom name="right_heel_collision" class="foot" type="sphere" pos="-0.05 0 -0.029" size="0.012"/>
                <geom name="right_toe_collision" class="foot" type="sphere" pos="0.1 0 -0.029" size="0.012"/>
                <geom name="right_foot_collision" class="foot" type="capsule" fromto="-0.026 0 -0.029 0.076 0 -0.029" size="0.006"/>
                <site name="right_toe" pos="0.1 0 -0.041"/>
                <site name="right_heel" pos="-0.05 0 -0.041"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- left arm (MIT Humanoid arm): shoulder pitch, shoulder abad (roll), shoulder yaw, elbow -->
      <body name="left_shoulder_pitch_link" pos="0 0.155 0.17">
        <joint name="left_shoulder_pitch" axis="0 1 0" range="-3 3" armature="0.012"/>
        <inertial pos="0 0.02 0" mass="0.789" diaginertia="0.0008416 0.0008416 0.0008416"/>
        <geom class="visual" type="cylinder" fromto="0 -0.01 0 0 0.05 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
        <body name="left_shoulder_roll_link" pos="0 0.045 0">
          <joint name="left_shoulder_roll" axis="1 0 0" range="-3 3" armature="0.012"/>
          <inertial pos="0 0 -0.03" mass="0.801" diaginertia="0.00086775 0.00086775 0.00065415"/>
          <geom class="visual" type="box" pos="0 0 -0.03" size="0.035 0.035 0.045" rgba="0.25 0.27 0.3 1"/>
          <body name="left_upper_arm" pos="0 0 -0.06">
            <joint name="left_shoulder_yaw" axis="0 0 1" range="-3 3" armature="0.012"/>
            <inertial pos="0 0 -0.07" mass="0.906" diaginertia="0.00245375 0.00245375 0.0005436"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.17" size="0.032" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.02 0 0 -0.15" size="0.03"/>
            <body name="left_lower_arm" pos="0 0 -0.17">
              <joint name="left_elbow" axis="0 1 0" range="-3 3" armature="0.03"/>
              <inertial pos="0 0 -0.11" mass="0.348" diaginertia="0.0018589 0.0018589 0.0000928"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.23" size="0.024" rgba="0.72 0.74 0.78 1"/>
              <geom class="visual" type="box" pos="0 0 -0.25" size="0.025 0.02 0.03" rgba="0.25 0.27 0.3 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.24" size="0.025"/>
              <site name="left_hand" pos="0 0 -0.25"/>
            </body>
          </body>
        </body>
      </body>
      <!-- right arm (MIT Humanoid arm): shoulder pitch, shoulder abad (roll), shoulder yaw, elbow -->
      <body name="right_shoulder_pitch_link" pos="0 -0.155 0.17">
        <joint name="right_shoulder_pitch" axis="0 1 0" range="-3 3" armature="0.012"/>
        <inertial pos="0 -0.02 0" mass="0.789" diaginertia="0.0008416 0.0008416 0.0008416"/>
        <geom class="visual" type="cylinder" fromto="0 0.01 0 0 -0.05 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
        <body name="right_shoulder_roll_link" pos="0 -0.045 0">
          <joint name="right_shoulder_roll" axis="1 0 0" range="-3 3" armature="0.012"/>
          <inertial pos="0 0 -0.03" mass="0.801" diaginertia="0.00086775 0.00086775 0.00065415"/>
          <geom class="visual" type="box" pos="0 0 -0.03" size="0.035 0.035 0.045" rgba="0.25 0.27 0.3 1"/>
          <body name="right_upper_arm" pos="0 0 -0.06">
            <joint name="right_shoulder_yaw" axis="0 0 1" range="-3 3" armature="0.012"/>
            <inertial pos="0 0 -0.07" mass="0.906" diaginertia="0.00245375 0.00245375 0.0005436"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.17" size="0.032" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.02 0 0 -0.15" size="0.03"/>
            <body name="right_lower_arm" pos="0 0 -0.17">
              <joint name="right_elbow" axis="0 1 0" range="-3 3" armature="0.03"/>
              <inertial pos="0 0 -0.11" mass="0.348" diaginertia="0.0018589 0.0018589 0.0000928"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.23" size="0.024" rgba="0.72 0.74 0.78 1"/>
              <geom class="visual" type="box" pos="0 0 -0.25" size="0.025 0.02 0.03" rgba="0.25 0.27 0.3 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.24" size="0.025"/>
              <site name="right_hand" pos="0 0 -0.25"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="left_hip_yaw" joint="left_hip_yaw" ctrlrange="-24 24"/>
    <motor name="left_hip_roll" joint="left_hip_roll" ctrlrange="-48 48"/>
    <motor name="left_hip_pitch" joint="left_hip_pitch" ctrlrange="-48 48"/>
    <motor name="left_knee" joint="left_knee" ctrlrange="-48 48"/>
    <motor name="left_ankle_pitch" joint="left_ankle_pitch" ctrlrange="-48 48"/>
    <motor name="right_hip_yaw" joint="right_hip_yaw" ctrlrange="-24 24"/>
    <motor name="right_hip_roll" joint="right_hip_roll" ctrlrange="-48 48"/>
    <motor name="right_hip_pitch" joint="right_hip_pitch" ctrlrange="-48 48"/>
    <motor name="right_knee" joint="right_knee" ctrlrange="-48 48"/>
    <motor name="right_ankle_pitch" joint="right_ankle_pitch" ctrlrange="-48 48"/>
    <motor name="left_shoulder_pitch" joint="left_shoulder_pitch" ctrlrange="-34 34"/>
    <motor name="left_shoulder_roll" joint="left_shoulder_roll" ctrlrange="-34 34"/>
    <motor name="left_shoulder_yaw" joint="left_shoulder_yaw" ctrlrange="-34 34"/>
    <motor name="left_elbow" joint="left_elbow" ctrlrange="-55 55"/>
    <motor name="right_shoulder_pitch" joint="right_shoulder_pitch" ctrlrange="-34 34"/>
    <motor name="right_shoulder_roll" joint="right_shoulder_roll" ctrlrange="-34 34"/>
    <motor name="right_shoulder_yaw" joint="right_shoulder_yaw" ctrlrange="-34 34"/>
    <motor name="right_elbow" joint="right_elbow" ctrlrange="-55 55"/>
  </actuator>
  <keyframe>
    <!-- standing at the nominal height, both soles flat on z = 0 -->
    <key name="stand" qpos="0 0 0.68 1 0 0 0 0 0 -0.581598647 1.1437463 -0.562147653 0 0 -0.581598647 1.1437463 -0.562147653 0 0.12 0 -0.5 0 -0.12 0 -0.5"/>
  </keyframe>
</mujoco>
