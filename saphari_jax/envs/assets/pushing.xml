<!--
  SAPHARI D6.2.1 Sec. 2.4 object pushing scene (world frame = the seed's robot base frame).

  table  : plane, top at z = 0.
  box    : 0.10 m cube on the table, free joint, starting at its resting depth in the soft
           contact (centre z = 0.049793 for the default 2 kg; 0.05 would drop it). Mass, friction
           here are placeholders; saphari_jax.envs.pushing.mj_model overwrites them from
           PushingConfig.
  pusher : the end-effector, two spheres (radius 2 cm, 6 cm apart along x1) forming a flat
           face: it meets the box face at two points, so the box cannot yaw away as it
           does from a single point contact (sphere-box is also MJX's cheapest pair). It
           moves on three world-aligned slide joints (x1, x2, x3), no rotation, so
           qpos[pusher] = x - X_START and the constraint force on the slide dofs is the
           contact force on the pusher in world frame. The body frame sits at
           X_START = [-0.5459, -0.0144, 0.0501].
  The box's near face lies 5 cm ahead of the pusher's front (x2 = -0.0144 + 0.02 + 0.05);
  the pusher height (x3 = 0.0501) is the box centre.

  Collision bits: table 1/1, box 1/3, pusher 2/0 -> pusher-box and box-table collide,
  pusher-table never does.
-->
<mujoco model="saphari_pushing">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="Euler" solver="Newton"
          iterations="4" ls_iterations="8" tolerance="1e-6" cone="elliptic"/>

  <default>
    <geom solref="0.02 1" solimp="0.9 0.95 0.001"/>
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

    <body name="pusher" pos="-0.5459 -0.0144 0.0501">
      <joint name="pusher_x1" type="slide" axis="1 0 0"/>
      <joint name="pusher_x2" type="slide" axis="0 1 0"/>
      <joint name="pusher_x3" type="slide" axis="0 0 1"/>
      <geom name="pusher" type="sphere" pos="-0.03 0 0" size="0.02" mass="0.5"
            rgba="0.8 0.3 0.2 1" contype="2" conaffinity="0" friction="0.5 0.005 0.0001"/>
      <geom name="pusher_b" type="sphere" pos="0.03 0 0" size="0.02" mass="0.5"
            rgba="0.8 0.3 0.2 1" contype="2" conaffinity="0" friction="0.5 0.005 0.0001"/>
    </body>
  </worldbody>
</mujoco>
