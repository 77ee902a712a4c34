<!--
  Two-wheeled self-balancing robot, NXTway-GS class (Yamamoto 2008).

  The numbers in this file are the defaults of twsbr_mj.params.RobotParams;
  twsbr_mj.mjmodel rewrites them through mujoco.MjSpec from whatever parameters
  a run uses, so this file and the analytic model never drift apart
  (tests/test_mjmodel.py checks that the file equals the defaults).

  Frames: z up, x forward, axle along y, left wheel at +y. The chassis frame
  sits at the axle midpoint. Wheel hinges measure the wheel angle relative to
  the body, as the motor encoders do.

  Motors: a voltage-commanded DC motor per wheel, tau = alpha*v - (n^2 K_t K_b/R_m)*omega
  (affine actuator) plus joint damping f_m and armature n^2 J_m. ctrl is volts.
-->
<mujoco model="twsbr">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <!-- RK4 at a 2 ms step, contact solref 0.004 = 2*dt, elliptic friction cone with
       impratio 100 (no tangential slip of the wheel): every fidelity check passes on all
       64 corners of the robustness box at implicitfast-at-0.5-ms's cost per simulated
       second (docs/fidelity.md "Across a campaign's box", benchmarks/fidelity_box.py). -->
  <option timestep="0.002" integrator="RK4" cone="elliptic" impratio="100" gravity="0 0 -9.81"/>

  <default>
    <default class="twsbr">
      <geom contype="0" conaffinity="0" group="2"/>
      <default class="motor">
        <!-- shared by the wheel hinge and its actuator -->
        <joint type="hinge" axis="0 1 0" damping="0.0022" armature="1e-05"/>
        <general gainprm="0.04738415545590433" biastype="affine"
                 biasprm="0 0 -0.02217578475336323" ctrlrange="-8 8"/>
      </default>
      <default class="wheel_collision">
        <!-- one contact point under the axle: a cylinder would touch the floor
             at two rim points and scrub when turning -->
        <geom type="sphere" size="0.04" contype="1" conaffinity="1" condim="3"
              solref="0.004 1" friction="1 0 0" group="3"/>
      </default>
      <default class="wheel_visual">
        <geom type="cylinder" size="0.04 0.01" zaxis="0 1 0" rgba="0.15 0.15 0.15 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- the scene: a floor and a light -->
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.8 0.85 0.9 1"
          contype="1" conaffinity="1" condim="3" solref="0.004 1" friction="1 0 0"/>

    <!-- the robot -->
    <body name="chassis" pos="0 0 0.04" childclass="twsbr">
      <freejoint name="root"/>
      <inertial pos="0 0 0.072" mass="0.6" diaginertia="0.0020167999999999996 0.0010367999999999998 0.0010600000000000002"/>
      <!-- body block D x W x H, from the axle up; collides with the floor only
           when the robot has fallen -->
      <geom name="chassis" type="box" size="0.02 0.07 0.072" pos="0 0 0.072"
            contype="2" conaffinity="1" group="2" rgba="0.95 0.6 0.1 1"/>
      <site name="imu" pos="0 0 0.072"/>
      <body name="wheel_l" pos="0 0.07 0">
        <joint name="wheel_l" class="motor"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="1.2e-05 2.4e-05 1.2e-05"/>
        <geom name="wheel_l_visual" class="wheel_visual"/>
        <geom name="wheel_l_collision" class="wheel_collision"/>
      </body>
      <body name="wheel_r" pos="0 -0.07 0">
        <joint name="wheel_r" class="motor"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="1.2e-05 2.4e-05 1.2e-05"/>
        <geom name="wheel_r_visual" class="wheel_visual"/>
        <geom name="wheel_r_collision" class="wheel_collision"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="motor_l" class="motor" joint="wheel_l"/>
    <general name="motor_r" class="motor" joint="wheel_r"/>
  </actuator>

  <sensor>
    <!-- what the embedded controller has: wheel encoders (relative to the
         body), a rate gyro and an accelerometer at the body's centre -->
    <jointpos name="encoder_l" joint="wheel_l"/>
    <jointpos name="encoder_r" joint="wheel_r"/>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <!-- not an on-board sensor: used by the runner to detect a fall -->
    <contact name="chassis_floor" geom1="chassis" geom2="floor" num="1" data="found"/>
  </sensor>

  <keyframe>
    <!-- upright at rest; the loader recomputes z for the contact's resting
         penetration -->
    <key name="upright" qpos="0 0 0.04 1 0 0 0 0 0"/>
  </keyframe>
</mujoco>
