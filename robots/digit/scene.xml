<!-- digit standing on a flat floor: what bgloco.robots.load() gives MuJoCo. The harness builds its
     own terrain instead of the floor (terrain geoms need conaffinity=1). -->
<mujoco model="digit_scene">
  <include file="digit.xml"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <global offwidth="1280" offheight="1280"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512" rgb1="0.32 0.36 0.40" rgb2="0.24 0.27 0.30"/>
    <material name="grid" texture="grid" texrepeat="8 8" texuniform="true" reflectance="0.1"/>
    <texture type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.1 0.1 0.15" width="64" height="512"/>
  </asset>
  <worldbody>
    <light name="sun" pos="1 -1 4" dir="-0.25 0.25 -1" directional="true" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1" condim="3" friction="0.9 0.005 0.0001" solref="0.005 1"/>
  </worldbody>
</mujoco>
