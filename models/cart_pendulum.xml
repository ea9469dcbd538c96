<!--
  Cart-inverted pendulum rig: a cart on a horizontal rail with a uniform rod on a pivot.

  Only the rig is described here (rail, cart, pole, motor, encoders); scene.xml adds floor, light
  and cameras. Every number, its unit and its source is listed in README.md.

  Conventions (envs/interface.py): x [m] along the rail, +x to the right in the front view
  (camera on -y looking toward +y); theta [rad] is the pole angle from upright, counter-clockwise
  positive in the front view, i.e. positive when the tip leans toward -x; the actuator input is
  the cart force [N] along +x (gear 1). With these, Eq. (42) of the paper holds with u = force.
-->
<mujoco model="cart_pendulum">
  <compiler angle="radian" autolimits="true"/>

  <!-- Paper gravity g = 9.8 m/s^2 (MuJoCo's default is 9.81). The envs override the timestep. -->
  <option timestep="0.001" gravity="0 0 -9.8"/>

  <default>
    <default class="cart_pendulum">
      <!-- Nothing collides: the end stops are joint limits, not contacts. -->
      <geom contype="0" conaffinity="0" group="2"/>
      <default class="rail">
        <geom type="capsule" size="0.01" material="aluminium"/>
      </default>
      <default class="post">
        <geom type="cylinder" size="0.015" material="aluminium"/>
      </default>
      <default class="end_stop">
        <geom type="box" size="0.01 0.03 0.04" material="rubber"/>
      </default>
      <default class="cart">
        <!-- Linear bearings and belt: Coulomb friction [N] and viscous damping [N s/m]. -->
        <joint type="slide" axis="1 0 0" frictionloss="0.1" damping="0.1"/>
        <geom type="box" size="0.1 0.05 0.04" material="cart"/>
      </default>
      <default class="pole">
        <!-- Axis -y: positive rotation moves the tip from +z toward -x (theta counter-clockwise
             positive in the front view). Pivot ball bearing: viscous damping [N m s/rad]. -->
        <joint type="hinge" axis="0 -1 0" damping="0.0001"/>
        <geom type="cylinder" size="0.006" material="pole"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="aluminium" rgba="0.7 0.7 0.75 1"/>
    <material name="rubber" rgba="0.15 0.15 0.15 1"/>
    <material name="cart" rgba="0.2 0.35 0.6 1"/>
    <material name="pole" rgba="0.85 0.45 0.1 1"/>
  </asset>

  <worldbody>
    <frame name="rail" childclass="cart_pendulum" pos="0 0 0.7">
      <geom name="rail" class="rail" fromto="-0.62 0 -0.05 0.62 0 -0.05"/>
      <geom name="end_stop_left" class="end_stop" pos="-0.61 0 0"/>
      <geom name="end_stop_right" class="end_stop" pos="0.61 0 0"/>
      <geom name="post_left" class="post" fromto="-0.64 0 -0.7 -0.64 0 -0.05"/>
      <geom name="post_right" class="post" fromto="0.64 0 -0.7 0.64 0 -0.05"/>
      <body name="cart">
        <joint name="slider" class="cart" range="-0.5 0.5"/>
        <!-- m_c = 1 kg (paper); inertia of a uniform 0.2 x 0.1 x 0.08 m box (irrelevant to a slide
             joint, but must be positive). -->
        <inertial pos="0 0 0" mass="1"
          diaginertia="0.00136666666666667 0.00386666666666667 0.00416666666666667"/>
        <geom name="cart" class="cart"/>
        <body name="pole" pos="0 -0.062 0">
          <joint name="hinge" class="pole"/>
          <!-- Uniform rod of FULL length l_p = 0.5 m, m_p = 0.1 kg (paper, NOTES 13): centre of mass
               at l_p / 2, inertia m_p l_p^2 / 12 about it (axial inertia of the 6 mm rod). -->
          <inertial pos="0 0 0.25" mass="0.1"
            diaginertia="0.00208333333333333 0.00208333333333333 0.0000018"/>
          <geom name="pole" class="pole" fromto="0 0 0 0 0 0.5"/>
        </body>
      </body>
    </frame>
  </worldbody>

  <actuator>
    <!-- Force on the cart in newtons (gear 1); +-20 N, see README.md. -->
    <motor name="force" joint="slider" gear="1" ctrlrange="-20 20" forcerange="-20 20"/>
  </actuator>

  <sensor>
    <!-- Encoders (pole angle, cart position) and the engine's joint velocities. -->
    <jointpos name="theta" joint="hinge"/>
    <jointvel name="theta_dot" joint="hinge"/>
    <jointpos name="x" joint="slider"/>
    <jointvel name="x_dot" joint="slider"/>
    <actuatorfrc name="force" actuator="force"/>
  </sensor>

  <keyframe>
    <!-- qpos order: slider [m], hinge [rad]. -->
    <key name="upright" qpos="0 0"/>
    <key name="hanging" qpos="0 3.141592653589793"/>
  </keyframe>
</mujoco>
