<!-- Digit: bgloco's own model from primitive shapes (see ../../../shared/reference/robots.md
     and config.toml beside this file for the published figures and the estimates). Written by
     robots/_generate.py: edit the tables there and rerun.
     Serial simplification of Digit's closed-chain legs: springs rigid, the knee motor drives the
     tarsus (modelled as a hinge at the shin-tarsus joint), toe pitch / toe roll actuated directly.
     Published: masses, segment lengths, ranges, torque/speed limits. ESTIMATES: hip offsets, the
     built-in pitch of thigh/tarsus at q = 0, foot size, arm lengths, rotor inertia.
     Conventions: x forward, y left, z up; SI units, radians. The torso is the free body. Every
     body has an explicit <inertial> (geoms carry no mass). Joint damping and frictionloss are
     zero: the controller's PD/damping is the only passive torque, so MuJoCo and pinocchio
     (built from this file) have the same dynamics. Rotor inertia is the joint armature.
     Collisions: robot geoms have contype=1 conaffinity=0, so the robot never collides with itself;
     terrain needs conaffinity=1. Only the feet are meant to touch; torso/leg/arm collision geoms
     exist so that a bad contact can be detected. -->
<mujoco model="digit">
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
    <!-- torso 15.0 kg; inertia about its CoM 0.376 / 0.344 / 0.0987 (Agility's public model, rounded) -->
    <body name="torso" pos="0 0 0.95">
      <freejoint name="root"/>
      <inertial pos="0 0 0.26" mass="15" diaginertia="0.376 0.344 0.0987"/>
      <geom class="visual" type="box" pos="0 0 0.22" size="0.08 0.115 0.23" rgba="0.2 0.45 0.8 1"/>
      <geom class="visual" type="box" pos="0 0 0.5" size="0.07 0.1 0.05" rgba="0.25 0.27 0.3 1"/>
      <geom class="visual" type="box" pos="0 0 -0.02" size="0.07 0.12 0.05" rgba="0.25 0.27 0.3 1"/>
      <geom name="torso_collision" class="collision" type="box" pos="0 0 0.22" size="0.08 0.115 0.23"/>
      <site name="imu" pos="0 0 0"/>
      <!-- left leg (serial simplification): hip roll (x), hip yaw (z), hip pitch (y), thigh 0.12 -> shin 0.435 (shin spring rigid, welded to the thigh) -> knee actuator modelled at the tarsus joint (heel spring rigid: the knee motor turns the tarsus) -> tarsus 0.408 -> toe pitch (y), toe roll (x) -->
      <body name="left_hip_roll_link" pos="0 0.091 -0.04">
        <joint name="left_hip_roll" axis="1 0 0" range="-1.047197551 1.047197551" armature="0.1738"/>
        <inertial pos="0 0 -0.02" mass="0.915" diaginertia="0.000976 0.0012505 0.0012505"/>
        <geom class="visual" type="cylinder" fromto="-0.06 0 0 0.06 0 0" size="0.05" rgba="0.25 0.27 0.3 1"/>
        <body name="left_hip_yaw_link" pos="0 0 -0.05">
          <joint name="left_hip_yaw" axis="0 0 1" range="-0.698131701 0.698131701" armature="0.0679"/>
          <inertial pos="0 0 -0.03" mass="0.818" diaginertia="0.000872533 0.000872533 0.000872533"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.05" size="0.045" rgba="0.25 0.27 0.3 1"/>
          <body name="left_thigh" pos="0 0 -0.06" quat="0.976296007 0 0.216439614 0">
            <joint name="left_hip_pitch" axis="0 1 0" range="-1.047197551 1.570796327" armature="0.1205"/>
            <inertial pos="0 0 -0.05" mass="6.244" diaginertia="0.020813333 0.023519067 0.017691333"/>
            <geom class="visual" type="cylinder" fromto="0 -0.06 0 0 0.06 0" size="0.07" rgba="0.25 0.27 0.3 1"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.12" size="0.065" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.02 0 0 -0.1" size="0.065"/>
            <!-- shin: welded to the thigh (no joint; the knee's mass and the shin spring are in here) -->
            <body name="left_shin" pos="0 0 -0.12">
              <inertial pos="0 0 -0.18" mass="2.422" diaginertia="0.038918513 0.039483646 0.002018333"/>
              <geom class="visual" type="cylinder" fromto="0 -0.04 0 0 0.04 0" size="0.05" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.435" size="0.035" rgba="0.72 0.74 0.78 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.05 0 0 -0.4" size="0.035"/>
              <body name="left_tarsus" pos="0 0 -0.435" quat="0.819152044 0 -0.573576436 0">
                <joint name="left_knee" axis="0 1 0" range="-1.396263402 1.012290966" armature="0.1205"/>
                <inertial pos="0 0 -0.17" mass="1.87" diaginertia="0.026330223 0.02650164 0.000950583"/>
                <geom class="visual" type="cylinder" fromto="0 -0.04 0 0 0.04 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.408" size="0.028" rgba="0.72 0.74 0.78 1"/>
                <geom class="collision" type="capsule" fromto="0 0 -0.04 0 0 -0.38" size="0.03"/>
                <body name="left_toe_pitch_link" pos="0 0 -0.408" quat="0.923879533 0 0.382683432 0">
                  <joint name="left_toe_pitch" axis="0 1 0" range="-0.767944871 0.593411946" armature="0.0361"/>
                  <inertial pos="0 0 0" mass="0.1" diaginertia="0.000026667 0.000026667 0.000026667"/>
                  <geom class="visual" type="cylinder" fromto="0 -0.03 0 0 0.03 0" size="0.025" rgba="0.25 0.27 0.3 1"/>
                  <body name="left_foot" pos="0 0 0">
                    <joint name="left_toe_roll" axis="1 0 0" range="-0.645771823 0.575958653" armature="0.0361"/>
                    <inertial pos="0.01 0 -0.03" mass="0.531" diaginertia="0.000323025 0.001809825 0.0020532"/>
                    <geom class="visual" type="box" pos="0.01 0 -0.04" size="0.1 0.04 0.01" rgba="0.95 0.55 0.15 1"/>
                    <geom name="left_foot_collision" class="foot" type="box" pos="0.01 0 -0.04" size="0.1 0.04 0.01"/>
                    <site name="left_toe" pos="0.11 0 -0.05"/>
                    <site name="left_heel" pos="-0.09 0 -0.05"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- right leg (serial simplification): hip roll (x), hip yaw (z), hip pitch (y), thigh 0.12 -> shin 0.435 (shin spring rigid, welded to the thigh) -> knee actuator modelled at the tarsus joint (heel spring rigid: the knee motor turns the tarsus) -> tarsus 0.408 -> toe pitch (y), toe roll (x) -->
      <body name="right_hip_roll_link" pos="0 -0.091 -0.04">
        <joint name="right_hip_roll" axis="1 0 0" range="-1.047197551 1.047197551" armature="0.1738"/>
        <inertial pos="0 0 -0.02" mass="0.915" diaginertia="0.000976 0.0012505 0.0012505"/>
        <geom class="visual" type="cylinder" fromto="-0.06 0 0 0.06 0 0" size="0.05" rgba="0.25 0.27 0.3 1"/>
        <body name="right_hip_yaw_link" pos="0 0 -0.05">
          <joint name="right_hip_yaw" axis="0 0 1" range="-0.698131701 0.698131701" armature="0.0679"/>
          <inertial pos="0 0 -0.03" mass="0.818" diaginertia="0.000872533 0.000872533 0.000872533"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.05" size="0.045" rgba="0.25 0.27 0.3 1"/>
          <body name="right_thigh" pos="0 0 -0.06" quat="0.976296007 0 0.216439614 0">
            <joint name="right_hip_pitch" axis="0 1 0" range="-1.047197551 1.570796327" armature="0.1205"/>
            <inertial pos="0 0 -0.05" mass="6.244" diaginertia="0.020813333 0.023519067 0.017691333"/>
            <geom class="visual" type="cylinder" fromto="0 0.06 0 0 -0.06 0" size="0.07" rgba="0.25 0.27 0.3 1"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.12" size="0.065" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.02 0 0 -0.1" size="0.065"/>
            <!-- shin: welded to the thigh (no joint; the knee's mass and the shin spring are in here) -->
            <body name="right_shin" pos="0 0 -0.12">
              <inertial pos="0 0 -0.18" mass="2.422" diaginertia="0.038918513 0.039483646 0.002018333"/>
              <geom class="visual" type="cylinder" fromto="0 0.04 0 0 -0.04 0" size="0.05" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.435" size="0.035" rgba="0.72 0.74 0.78 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.05 0 0 -0.4" size="0.035"/>
              <body name="right_tarsus" pos="0 0 -0.435" quat="0.819152044 0 -0.573576436 0">
                <joint name="right_knee" axis="0 1 0" range="-1.396263402 1.012290966" armature="0.1205"/>
                <inertial pos="0 0 -0.17" mass="1.87" diaginertia="0.026330223 0.02650164 0.000950583"/>
                <geom class="visual" type="cylinder" fromto="0 0.04 0 0 -0.04 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.408" size="0.028" rgba="0.72 0.74 0.78 1"/>
                <geom class="collision" type="capsule" fromto="0 0 -0.04 0 0 -0.38" size="0.03"/>
                <body name="right_toe_pitch_link" pos="0 0 -0.408" quat="0.923879533 0 0.382683432 0">
                  <joint name="right_toe_pitch" axis="0 1 0" range="-0.767944871 0.593411946" armature="0.0361"/>
                  <inertial pos="0 0 0" mass="0.1" diaginertia="0.000026667 0.000026667 0.000026667"/>
                  <geom class="visual" type="cylinder" fromto="0 0.03 0 0 -0.03 0" size="0.025" rgba="0.25 0.27 0.3 1"/>
                  <body name="right_foot" pos="0 0 0">
                    <joint name="right_toe_roll" axis="1 0 0" range="-0.575958653 0.645771823" armature="0.0361"/>
                    <inertial pos="0.01 0 -0.03" mass="0.531" diaginertia="0.000323025 0.001809825 0.0020532"/>
                    <geom class="visual" type="box" pos="0.01 0 -0.04" size="0.1 0.04 0.01" rgba="0.95 0.55 0.15 1"/>
                    <geom name="right_foot_collision" class="foot" type="box" pos="0.01 0 -0.04" size="0.1 0.04 0.01"/>
                    <site name="right_toe" pos="0.11 0 -0.05"/>
                    <site name="right_heel" pos="-0.09 0 -0.05"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- left arm: shoulder roll (x), shoulder pitch (y), shoulder yaw (z), elbow (y) -->
      <body name="left_shoulder_roll_link" pos="0 0.12 0.4">
        <joint name="left_shoulder_roll" axis="1 0 0" range="-1.308996939 1.308996939" armature="0.1738"/>
        <inertial pos="0 0.03 0" mass="0.535" diaginertia="0.000570667 0.000570667 0.000570667"/>
        <geom class="visual" type="cylinder" fromto="-0.05 0 0 0.05 0 0" size="0.045" rgba="0.25 0.27 0.3 1"/>
        <body name="left_shoulder_pitch_link" pos="0 0.06 0">
          <joint name="left_shoulder_pitch" axis="0 1 0" range="-2.530727415 2.530727415" armature="0.1738"/>
          <inertial pos="0 0 -0.05" mass="1.44" diaginertia="0.0027 0.0027 0.001944"/>
          <geom class="visual" type="cylinder" fromto="0 -0.04 0 0 0.04 0" size="0.045" rgba="0.25 0.27 0.3 1"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.08" size="0.045" rgba="0.25 0.27 0.3 1"/>
          <body name="left_upper_arm" pos="0 0 -0.08">
            <joint name="left_shoulder_yaw" axis="0 0 1" range="-1.745329252 1.745329252" armature="0.0679"/>
            <inertial pos="0 0 -0.08" mass="1.065" diaginertia="0.003310375 0.003310375 0.00086975"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.18" size="0.04" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.16" size="0.04"/>
            <body name="left_lower_arm" pos="0 0 -0.18">
              <joint name="left_elbow" axis="0 1 0" range="-1.35263017 1.35263017" armature="0.1738"/>
              <inertial pos="0 0 -0.13" mass="0.56" diaginertia="0.004316667 0.004316667 0.000233333"/>
              <geom class="visual" type="cylinder" fromto="0 -0.035 0 0 0.035 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.28" size="0.03" rgba="0.72 0.74 0.78 1"/>
              <geom class="visual" type="box" pos="0 0 -0.3" size="0.03 0.025 0.035" rgba="0.25 0.27 0.3 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.04 0 0 -0.29" size="0.032"/>
              <site name="left_hand" pos="0 0 -0.3"/>
            </body>
          </body>
        </body>
      </body>
      <!-- right arm: shoulder roll (x), shoulder pitch (y), shoulder yaw (z), elbow (y) -->
      <body name="right_shoulder_roll_link" pos="0 -0.12 0.4">
        <joint name="right_shoulder_roll" axis="1 0 0" range="-1.308996939 1.308996939" armature="0.1738"/>
        <inertial pos="0 -0.03 0" mass="0.535" diaginertia="0.000570667 0.000570667 0.000570667"/>
        <geom class="visual" type="cylinder" fromto="-0.05 0 0 0.05 0 0" size="0.045" rgba="0.25 0.27 0.3 1"/>
        <body name="right_shoulder_pitch_link" pos="0 -0.06 0">
          <joint name="right_shoulder_pitch" axis="0 1 0" range="-2.530727415 2.530727415" armature="0.1738"/>
          <inertial pos="0 0 -0.05" mass="1.44" diaginertia="0.0027 0.0027 0.001944"/>
          <geom class="visual" type="cylinder" fromto="0 0.04 0 0 -0.04 0" size="0.045" rgba="0.25 0.27 0.3 1"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.08" size="0.045" rgba="0.25 0.27 0.3 1"/>
          <body name="right_upper_arm" pos="0 0 -0.08">
            <joint name="right_shoulder_yaw" axis="0 0 1" range="-1.745329252 1.745329252" armature="0.0679"/>
            <inertial pos="0 0 -0.08" mass="1.065" diaginertia="0.003310375 0.003310375 0.00086975"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.18" size="0.04" rgba="0.72 0.74 0.78 1"/>
            <geom class="collision" type="capsule" fromto="0 0 -0.03 0 0 -0.16" size="0.04"/>
            <body name="right_lower_arm" pos="0 0 -0.18">
              <joint name="right_elbow" axis="0 1 0" range="-1.35263017 1.35263017" armature="0.1738"/>
              <inertial pos="0 0 -0.13" mass="0.56" diaginertia="0.004316667 0.004316667 0.000233333"/>
              <geom class="visual" type="cylinder" fromto="0 0.035 0 0 -0.035 0" size="0.04" rgba="0.25 0.27 0.3 1"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 -0.28" size="0.03" rgba="0.72 0.74 0.78 1"/>
              <geom class="visual" type="box" pos="0 0 -0.3" size="0.03 0.025 0.035" rgba="0.25 0.27 0.3 1"/>
              <geom class="collision" type="capsule" fromto="0 0 -0.04 0 0 -0.29" size="0.032"/>
              <site name="right_hand" pos="0 0 -0.3"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="left_hip_roll" joint="left_hip_roll" ctrlrange="-126.7 126.7"/>
    <motor name="left_hip_yaw" joint="left_hip_yaw" ctrlrange="-79.2 79.2"/>
    <motor name="left_hip_pitch" joint="left_hip_pitch" ctrlrange="-216.9 216.9"/>
    <motor name="left_knee" joint="left_knee" ctrlrange="-231.3 231.3"/>
    <motor name="left_toe_pitch" joint="left_toe_pitch" ctrlrange="-42 42"/>
    <motor name="left_toe_roll" joint="left_toe_roll" ctrlrange="-42 42"/>
    <motor name="right_hip_roll" joint="right_hip_roll" ctrlrange="-126.7 126.7"/>
    <motor name="right_hip_yaw" joint="right_hip_yaw" ctrlrange="-79.2 79.2"/>
    <motor name="right_hip_pitch" joint="right_hip_pitch" ctrlrange="-216.9 216.9"/>
    <motor name="right_knee" joint="right_knee" ctrlrange="-231.3 231.3"/>
    <motor name="right_toe_pitch" joint="right_toe_pitch" ctrlrange="-42 42"/>
    <motor name="right_toe_roll" joint="right_toe_roll" ctrlrange="-42 42"/>
    <motor name="left_shoulder_roll" joint="left_shoulder_roll" ctrlrange="-126.7 126.7"/>
    <motor name="left_shoulder_pitch" joint="left_shoulder_pitch" ctrlrange="-126.7 126.7"/>
    <motor name="left_shoulder_yaw" joint="left_shoulder_yaw" ctrlrange="-79.2 79.2"/>
    <motor name="left_elbow" joint="left_elbow" ctrlrange="-126.7 126.7"/>
    <motor name="right_shoulder_roll" joint="right_shoulder_roll" ctrlrange="-126.7 126.7"/>
    <motor name="right_shoulder_pitch" joint="right_shoulder_pitch" ctrlrange="-126.7 126.7"/>
    <motor name="right_shoulder_yaw" joint="right_shoulder_yaw" ctrlrange="-79.2 79.2"/>
    <motor name="right_elbow" joint="right_elbow" ctrlrange="-126.7 126.7"/>
  </actuator>
  <keyframe>
    <!-- standing at the nominal height, both soles flat on z = 0 -->
    <key name="stand" qpos="0 0 0.9 1 0 0 0 0 0 0.262402109 -0.307963017 0.045560908 0 0 0 0.262402109 -0.307963017 0.045560908 0 0.12 0 0 -0.5 -0.12 0 0 -0.5"/>
  </keyframe>
</mujoco>
