<!--
  SAPHARI D6.2.1 Sec. 2.4 object pushing with a 7-DoF KUKA-LWR-IV+-like arm
  (world frame = the seed's robot base frame; the arm's base sits at the origin on the table).

  Kinematics: standard (distal) Denavit-Hartenberg parameters of the LWR IV+ as used in the
  literature (all a_i = 0):
      i   d_i [m]   alpha_i      theta_i   range [deg]
      1   0.310     +pi/2        q1        +-170
      2   0         -pi/2        q2        +-120
      3   0.400     -pi/2        q3        +-170
      4   0         +pi/2        q4        +-120
      5   0.390     +pi/2        q5        +-170
      6   0         -pi/2        q6        +-120
      7   0.078      0           q7        +-170
  DH link transform A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i). Body link_i below is DH
  frame {i-1} rotated by q_i about its z axis (joint i's axis); body link_{i+1} sits at
  pos (a_i, 0, d_i) with quat Rx(alpha_i) in link_i. At q = 0 the arm stands straight up
  (flange at z = 1.178 m). tests/test_arm.py checks these bodies against the DH product.

  Masses (estimates, no confidential KUKA data): the LWR IV+ weighs about 16 kg with a
  7 kg payload; split here as link1..7 = 2.7, 2.7, 2.5, 2.5, 1.7, 1.6, 0.3 kg plus a 0.3 kg
  pusher tool (14.3 kg moving; the fixed base is about 1.7 kg). Each link's inertia is that
  of its capsule/sphere geom (MuJoCo computes it from the primitive and the mass).
  Rotor inertia reflected through the gears (not published; harmonic-drive arms of this
  class have of order 0.1-1 kg m^2): a moderate armature of 0.05 kg m^2 per joint (0.02 on
  the wrist), which also keeps the explicit Euler controller well damped at 2 ms.
  No joint friction or damping: the model the torque estimate uses is then exact.

  Pusher: the flange (+z of link7) points down; a 0.10 m rod carries two spheres (radius
  2 cm, 6 cm apart along link7's x) forming a flat face as in pushing.xml. The site
  "pusher" is the midpoint of the two sphere centres: the controlled point x. With link7's
  x along world x1 and z down, the face normal is along world +x2.

  Collision bits: table 1/1, box 1/3, pusher spheres 2/0, every other arm geom 0/0 ->
  only pusher-box and box-table contacts exist (no arm-table, no arm-self collisions).
  The box is placed by saphari_jax.envs.arm.mj_model 5 cm ahead of the pusher's front.
-->
<mujoco model="saphari_arm_pushing">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="Euler" solver="Newton"
          iterations="4" ls_iterations="8" tolerance="1e-6" cone="elliptic">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <geom solref="0.02 1" solimp="0.9 0.95 0.001"/>
    <default class="link">
      <geom type="capsule" contype="0" conaffinity="0" rgba="0.9 0.55 0.1 1"/>
    </default>
    <joint type="hinge" axis="0 0 1" armature="0.05" damping="0" limited="true"/>
  </default>

  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="table" type="plane" size="1.5 1.5 0.05" pos="0 0 0" rgba="0.6 0.5 0.4 1"
          contype="1" conaffinity="1" friction="0.5 0.005 0.0001"/>

    <body name="box" pos="-0.5459 0.1056 0.049793">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.05 0.05 0.05" mass="1.0" rgba="0.2 0.4 0.8 1"
            contype="1" conaffinity="3" friction="0.5 0.005 0.0001"/>
    </body>

    <body name="base" pos="0 0 0">
      <geom name="base" class="link" type="cylinder" size="0.07 0.055" pos="0 0 0.055" mass="1.7"/>
      <body name="link1" pos="0 0 0">
        <joint name="j1" range="-2.96706 2.96706"/>
        <geom name="link1" class="link" fromto="0 0 0.12 0 0 0.31" size="0.06" mass="2.7"/>
        <body name="link2" pos="0 0 0.31" quat="0.70710678 0.70710678 0 0">
          <joint name="j2" range="-2.09440 2.09440"/>
          <geom name="link2" class="link" fromto="0 0 0 0 0.2 0" size="0.06" mass="2.7"/>
          <body name="link3" pos="0 0 0" quat="0.70710678 -0.70710678 0 0">
            <joint name="j3" range="-2.96706 2.96706"/>
            <geom name="link3" class="link" fromto="0 0 0.2 0 0 0.4" size="0.06" mass="2.5"/>
            <body name="link4" pos="0 0 0.4" quat="0.70710678 -0.70710678 0 0">
              <joint name="j4" range="-2.09440 2.09440"/>
              <geom name="link4" class="link" fromto="0 0 0 0 -0.19 0" size="0.055" mass="2.5"/>
              <body name="link5" pos="0 0 0" quat="0.70710678 0.70710678 0 0">
                <joint name="j5" range="-2.96706 2.96706" armature="0.02"/>
                <geom name="link5" class="link" fromto="0 0 0.19 0 0 0.33" size="0.05" mass="1.7"/>
                <body name="link6" pos="0 0 0.39" quat="0.70710678 0.70710678 0 0">
                  <joint name="j6" range="-2.09440 2.09440" armature="0.02"/>
                  <geom name="link6" class="link" type="sphere" size="0.06" mass="1.6"/>
                  <body name="link7" pos="0 0 0" quat="0.70710678 -0.70710678 0 0">
                    <joint name="j7" range="-2.96706 2.96706" armature="0.02"/>
                    <geom name="link7" class="link" type="cylinder" size="0.04 0.02" pos="0 0 0.058"
                          mass="0.3"/>
                    <geom name="tool_rod" class="link" fromto="0 0 0.078 0 0 0.16" size="0.012"
                          mass="0.2" rgba="0.8 0.3 0.2 1"/>
                    <geom name="pusher" type="sphere" pos="-0.03 0 0.178" size="0.02" mass="0.05"
                          rgba="0.8 0.3 0.2 1" contype="2" conaffinity="0" friction="0.5 0.005 0.0001"/>
                    <geom name="pusher_b" type="sphere" pos="0.03 0 0.178" size="0.02" mass="0.05"
                          rgba="0.8 0.3 0.2 1" contype="2" conaffinity="0" friction="0.5 0.005 0.0001"/>
                    <site name="pusher" pos="0 0 0.178" size="0.005"/>
                    <site name="flange" pos="0 0 0.078" size="0.005"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Placeholder: saphari_jax.envs.arm.mj_model writes the box pose and the IK start here. -->
  <keyframe>
    <key name="start" qpos="-0.5459 0.1056 0.049793 1 0 0 0  0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
