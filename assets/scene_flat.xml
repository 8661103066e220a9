<!-- VkHex on flat ground. The floor is the only world geom the robot touches. -->
<mujoco model="vkhex_flat">
  <include file="vkhex.xml"/>
  <statistic center="0 0 0.2" extent="1.0"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20" offwidth="1280" offheight="720"/>
  </visual>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5"
              reflectance="0.2"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <!-- contype 1 / conaffinity 0: the floor touches feet and torso (conaffinity 1)
         but nothing else. -->
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"
          contype="1" conaffinity="0" condim="3" friction="1.0 0.005 0.0001"/>
    <camera name="track" mode="trackcom" pos="0.9 -1.3 0.8" xyaxes="0.82 0.57 0 -0.25 0.36 0.9"/>
  </worldbody>
</mujoco>
