<!-- MIT Humanoid: bgloco's own model from primitive shapes (see ../../../shared/reference/robots.md
     and config.toml beside this file for the published figures and the estimates). Written by
     robots/_generate.py: edit the tables there and rerun.
     Published (robots.md): masses, thigh/shank, hip width, limits. ESTIMATES: offsets between hip
     yaw/abad/pitch, foot toe/heel, arm link lengths, shoulder width, link inertias (boxes).
     Conventions: x forward, y left, z up; SI units, radians. The torso is the free body. Every
     body has an explicit <inertial> (geoms carry no mass). Joint damping and frictionloss are
     zero: the controller's PD/damping is the only passive torque, so MuJoCo and pinocchio
     (built from this file) have the same dynamics. Rotor inertia is the joint armature.
     Collisions: robot geoms have contype=1 conaffinity=0, so the robot never collides with itself;
     terrain needs conaffinity=1. Only the feet are meant to touch; torso/leg/arm collision geoms
     exist so that a bad contact can be detected. -->
<mujoco model="mit_humanoid">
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
    <!-- base (torso) 7.954 kg -->
    <body name="torso" pos="0 0 0.65">
      <freejoint name="root"/>
      <inertial pos="0 0 0.1" mass="7.954" diaginertia="0.161731333 0.1383996 0.066283333"/>
      <geom class="visual" type="box" pos="0 0 0.12" size="0.08 0.12 0.19" rgba="0.2 0.45 0.8 1"/>
      <geom class="visual" type="box" pos="0 0 -0.03" size="0.06 0.1 0.04" rgba="0.25 0.27 0.3 1"/>
      <geom class="visual" type="box" pos="0 0 0.35" size="0.06 0.07 0.045" rgba="0.25 0.27 0.3 1"/>
      <geom name="torso_collision" class="collision" type="box" pos="0 0 0.12" size="0.08 0.12 0.19"/>
      <site name="imu" pos="0 0 0"/>
      <!-- left leg: hip yaw (axis tilted -10 deg), hip abad (x), hip pitch (y), knee (y), ankle pitch (y) -->
      <body name="left_hip_yaw_link" pos="0 0.079 -0.05">
        <joint name="left_hip_yaw" axis="-0.173648178 0 0.984807753" range="-3 3" armature="0.012"/>
        <inertial pos="0 0 -0.03" mass="0.843" diaginertia="0.00068845 0.00068845 0.00068845"/>
        <geom class="visual" type="capsule" fromto="0 0 0.01 0 0 -0.05" size="0.035" rgba="0.25 0.27 0.3 1"/>
        <body name="left_hip_abad_link" pos="0 0 -0.07">
          <joint name="left_hip_abad" axis="1 0 0" range="-3 3" armature="0.012"/>
          <inertial pos="0 0 0" mass="1.2" diaginertia="0.00128 0.00128 0.00128"/>
          <geom class="visual" type="cylinder" fromto="-0.045 0 0 0.045 0 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
          <body name="left_upper_leg" pos="0 0 0">
            <joint name="left_hip_pitch" axis="0 1 0" range="-3 3" armature="0.02"/>
            <inertial pos="-0.004 0 -0.06" mass="2.635" diaginertia="0.015502583 0.015502583 0.00355725"/>
            <geom class="visual" type="cylinder" fromto="0 -0.05 0 0 0.05 0" size="0.05" rgba="0.25 0.27 0.3 1"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.02 -0.013 0 -0.249161092" size="0.04" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="-0.003 0 -0.06 -0.011 0 -0.21" size="0.042"/>
            <body name="left_lower_leg" pos="-0.013 0 -0.249161092">
              <joint name="left_knee" axis="0 1 0" range="0 3" armature="0.079"/>
              <inertial pos="0 0 -0.11" mass="0.346" diaginertia="0.002308462 0.002308462 0.000144167"/>
              <geom class="visual" type="cylinder" fromto="0 -0.035 0 0 0.035 0" size="0.035" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.2785" size="0.025" rgba="0.72 0.74 0.78 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.25" size="0.026"/>
              <body name="left_foot" pos="0 0 -0.2785">
                <joint name="left_ankle_pitch" axis="0 1 0" range="-1.5 1.5" armature="0.048"/>
                <inertial pos="0.02 0 -0.028" mass="0.28" diaginertia="0.000079333 0.000618333 0.000655667"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.02" size="0.02" rgba="0.25 0.27 0.3 1"/>
                <geom class="visual" type="box" pos="0.02 0 -0.03" size="0.08 0.025 0.01" rgba="0.95 0.55 0.15 1"/>
                <geom name="left_heel_collision" class="foot" type="sphere" pos="-0.06 0 -0.0285" size="0.013"/>
                <geom name="left_toe_collision" class="foot" type="sphere" pos="0.1 0 -0.0285" size="0.013"/>
                <geom name="left_foot_collision" class="foot" type="capsule" fromto="-0.034 0 -0.0285 0.074 0 -0.0285" size="0.0065"/>
                <site name="left_toe" pos="0.1 0 -0.0415"/>
                <site name="left_heel" pos="-0.06 0 -0.0415"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- right leg: hip yaw (axis tilted -10 deg), hip abad (x), hip pitch (y), knee (y), ankle pitch (y) -->
      <body name="right_hip_yaw_link" pos="0 -0.079 -0.05">
        <joint name="right_hip_yaw" axis="-0.173648178 0 0.984807753" range="-3 3" armature="0.012"/>
        <inertial pos="0 0 -0.03" mass="0.843" diaginertia="0.00068845 0.00068845 0.00068845"/>
        <geom class="visual" type="capsule" fromto="0 0 0.01 0 0 -0.05" size="0.035" rgba="0.25 0.27 0.3 1"/>
        <body name="right_hip_abad_link" pos="0 0 -0.07">
          <joint name="right_hip_abad" axis="1 0 0" range="-3 3" armature="0.012"/>
          <inertial pos="0 0 0" mass="1.2" diaginertia="0.00128 0.00128 0.00128"/>
          <geom class="visual" type="cylinder" fromto="-0.045 0 0 0.045 0 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
          <body name="right_upper_leg" pos="0 0 0">
            <joint name="right_hip_pitch" axis="0 1 0" range="-3 3" armature="0.02"/>
            <inertial pos="-0.004 0 -0.06" mass="2.635" diaginertia="0.015502583 0.015502583 0.00355725"/>
            <geom class="visual" type="cylinder" fromto="0 0.05 0 0 -0.05 0" size="0.05" rgba="0.25 0.27 0.3 1"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.02 -0.013 0 -0.249161092" size="0.04" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="-0.003 0 -0.06 -0.011 0 -0.21" size="0.042"/>
            <body name="right_lower_leg" pos="-0.013 0 -0.249161092">
              <joint name="right_knee" axis="0 1 0" range="0 3" armature="0.079"/>
              <inertial pos="0 0 -0.11" mass="0.346" diaginertia="0.002308462 0.002308462 0.000144167"/>
              <geom class="visual" type="cylinder" fromto="0 0.035 0 0 -0.035 0" size="0.035" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.2785" size="0.025" rgba="0.72 0.74 0.78 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.25" size="0.026"/>
              <body name="right_foot" pos="0 0 -0.2785">
                <joint name="right_ankle_pitch" axis="0 1 0" range="-1.5 1.5" armature="0.048"/>
                <inertial pos="0.02 0 -0.028" mass="0.28" diaginertia="0.000079333 0.000618333 0.000655667"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.02" size="0.02" rgba="0.25 0.27 0.3 1"/>
                <geom class="visual" type="box" pos="0.02 0 -0.03" size="0.08 0.025 0.01" rgba="0.95 0.55 0.15 1"/>
                <geom name="right_heel_collision" class="foot" type="sphere" pos="-0.06 0 -0.0285" size="0.013"/>
                <geom name="right_toe_collision" class="foot" type="sphere" pos="0.1 0 -0.0285" size="0.013"/>
                <geom name="right_foot_collision" class="foot" type="capsule" fromto="-0.034 0 -0.0285 0.074 0 -0.0285" size="0.0065"/>
                <site name="right_toe" pos="0.1 0 -0.0415"/>
                <site name="right_heel" pos="-0.06 0 -0.0415"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- left arm (MIT Humanoid arm): shoulder pitch, shoulder abad (roll), shoulder yaw, elbow -->
      <body name="left_shoulder_pitch_link" pos="0 0.16 0.304">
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
      <body name="right_shoulder_pitch_link" pos="0 -0.16 0.304">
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
    <motor name="left_hip_yaw" joint="left_hip_yaw" ctrlrange="-34 34"/>
    <motor name="left_hip_abad" joint="left_hip_abad" ctrlrange="-34 34"/>
    <motor name="left_hip_pitch" joint="left_hip_pitch" ctrlrange="-72 72"/>
    <motor name="left_knee" joint="left_knee" ctrlrange="-144 144"/>
    <motor name="left_ankle_pitch" joint="left_ankle_pitch" ctrlrange="-68 68"/>
    <motor name="right_hip_yaw" joint="right_hip_yaw" ctrlrange="-34 34"/>
    <motor name="right_hip_abad" joint="right_hip_abad" ctrlrange="-34 34"/>
    <motor name="right_hip_pitch" joint="right_hip_pitch" ctrlrange="-72 72"/>
    <motor name="right_knee" joint="right_knee" ctrlrange="-144 144"/>
    <motor name="right_ankle_pitch" joint="right_ankle_pitch" ctrlrange="-68 68"/>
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
    <key name="stand" qpos="0 0 0.64 1 0 0 0 0 0 -0.490937659 0.925299594 -0.434361936 0 0 -0.490937659 0.925299594 -0.434361936 0 0.12 0 -0.5 0 -0.12 0 -0.5"/>
  </keyframe>
</mujoco>
