<!-- Scene for the cart-pendulum rig: floor, light and cameras around cart_pendulum.xml. -->
<mujoco model="cart_pendulum scene">
  <include file="cart_pendulum.xml"/>

  <statistic center="0 0 0.6" extent="1.2"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="90" elevation="-10"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512"
      height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
      rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5"
      reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="0 -1 2.5" dir="0 0.4 -1" type="directional"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>
    <!-- Front view (x to the right, z up, looking toward +y): the view in which theta is
         counter-clockwise positive. -->
    <camera name="front" pos="0 -1.8 0.75" xyaxes="1 0 0 0 0 1"/>
    <camera name="track" mode="trackcom" pos="0 -1.6 0.9" xyaxes="1 0 0 0 0.2 1"/>
  </worldbody>
</mujoco>
