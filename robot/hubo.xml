<!-- DRC-HUBO+-class biped: 80 kg, 1.70 m, 6-DoF legs, rigid upper body (torso, arms, head lumped).
     Hip and knee joints are driven by position servos of finite stiffness emulated per physics step
     (sim_target/motor_driver.py, as torque actuators here); ankles are torque controlled.
     Axes: x forward, y left, z up. Sole 0.22 x 0.14 m; an F/T site between ankle and sole. -->
<mujoco model="hubo">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <default>
    <joint damping="1.0" armature="0.2" frictionloss="0.2"/>
    <geom contype="2" conaffinity="1" condim="3" friction="1.0 0.02 0.001" rgba="0.7 0.7 0.75 1"/>
    <motor ctrllimited="true"/>
    <default class="sole">
      <geom type="box" size="0.11 0.07 0.01" rgba="0.2 0.2 0.2 1" condim="6" friction="1.0 0.02 0.002"
            solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="30 10 0.1" contype="1" conaffinity="1" rgba="0.8 0.85 0.8 1"
          solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <body name="pelvis" pos="0 0 0.90">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="10" diaginertia="0.10 0.06 0.10"/>
      <geom name="pelvis_geom" type="box" size="0.08 0.14 0.06"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <body name="torso" pos="0 0 0.06">
        <!-- torso, arms and head lumped: 40 kg -->
        <inertial pos="0 0 0.32" mass="40" diaginertia="3.2 2.9 0.9"/>
        <geom name="torso_geom" type="box" pos="0 0 0.28" size="0.12 0.17 0.22"/>
        <geom name="head_geom" type="sphere" pos="0 0 0.60" size="0.10"/>
        <site name="push" pos="0 0 0.32" size="0.01"/>
        <body name="payload" pos="0 0 0.32">
          <inertial pos="0 0 0" mass="0.001" diaginertia="1e-6 1e-6 1e-6"/>
        </body>
      </body>
      <body name="l_hip_yaw_link" pos="0 0.10 -0.08">
        <joint name="l_hip_yaw" axis="0 0 1" range="-0.6 0.6"/>
        <inertial pos="0 0 -0.03" mass="1.0" diaginertia="0.003 0.003 0.003"/>
        <body name="l_hip_roll_link" pos="0 0 -0.06">
          <joint name="l_hip_roll" axis="1 0 0" range="-0.5 0.5"/>
          <inertial pos="0 0 0" mass="1.5" diaginertia="0.004 0.004 0.004"/>
          <body name="l_thigh" pos="0 0 0">
            <joint name="l_hip_pitch" axis="0 1 0" range="-1.8 0.8"/>
            <inertial pos="0 0 -0.16" mass="6.0" diaginertia="0.08 0.08 0.012"/>
            <geom name="l_thigh_geom" type="capsule" fromto="0 0 -0.03 0 0 -0.35" size="0.055"/>
            <body name="l_shank" pos="0 0 -0.38">
              <joint name="l_knee" axis="0 1 0" range="0 2.4"/>
              <inertial pos="0 0 -0.17" mass="4.0" diaginertia="0.05 0.05 0.006"/>
              <geom name="l_shank_geom" type="capsule" fromto="0 0 -0.03 0 0 -0.33" size="0.045"/>
              <body name="l_ankle_pitch_link" pos="0 0 -0.38">
                <joint name="l_ankle_pitch" axis="0 1 0" range="-1.0 1.0"/>
                <inertial pos="0 0 0" mass="0.5" diaginertia="0.001 0.001 0.001"/>
                <body name="l_ankle_roll_link" pos="0 0 0">
                  <joint name="l_ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
                  <inertial pos="0 0 -0.02" mass="0.5" diaginertia="0.001 0.001 0.001"/>
                  <body name="l_sole" pos="0 0 -0.04">
                    <!-- F/T sensor origin: top of the sole plate, 0.04 m above the sole surface -->
                    <site name="l_ft" pos="0 0 0" size="0.01"/>
                    <inertial pos="0.02 0 -0.02" mass="1.5" diaginertia="0.004 0.008 0.01"/>
                    <geom name="l_sole_geom" class="sole" pos="0.02 0 -0.03"/>
                    <site name="l_sole_center" pos="0.02 0 -0.04" size="0.005"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="r_hip_yaw_link" pos="0 -0.10 -0.08">
        <joint name="r_hip_yaw" axis="0 0 1" range="-0.6 0.6"/>
        <inertial pos="0 0 -0.03" mass="1.0" diaginertia="0.003 0.003 0.003"/>
        <body name="r_hip_roll_link" pos="0 0 -0.06">
          <joint name="r_hip_roll" axis="1 0 0" range="-0.5 0.5"/>
          <inertial pos="0 0 0" mass="1.5" diaginertia="0.004 0.004 0.004"/>
          <body name="r_thigh" pos="0 0 0">
            <joint name="r_hip_pitch" axis="0 1 0" range="-1.8 0.8"/>
            <inertial pos="0 0 -0.16" mass="6.0" diaginertia="0.08 0.08 0.012"/>
            <geom name="r_thigh_geom" type="capsule" fromto="0 0 -0.03 0 0 -0.35" size="0.055"/>
            <body name="r_shank" pos="0 0 -0.38">
              <joint name="r_knee" axis="0 1 0" range="0 2.4"/>
              <inertial pos="0 0 -0.17" mass="4.0" diaginertia="0.05 0.05 0.006"/>
              <geom name="r_shank_geom" type="capsule" fromto="0 0 -0.03 0 0 -0.33" size="0.045"/>
              <body name="r_ankle_pitch_link" pos="0 0 -0.38">
                <joint name="r_ankle_pitch" axis="0 1 0" range="-1.0 1.0"/>
                <inertial pos="0 0 0" mass="0.5" diaginertia="0.001 0.001 0.001"/>
                <body name="r_ankle_roll_link" pos="0 0 0">
                  <joint name="r_ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
                  <inertial pos="0 0 -0.02" mass="0.5" diaginertia="0.001 0.001 0.001"/>
                  <body name="r_sole" pos="0 0 -0.04">
                    <!-- F/T sensor origin: top of the sole plate, 0.04 m above the sole surface -->
                    <site name="r_ft" pos="0 0 0" size="0.01"/>
                    <inertial pos="0.02 0 -0.02" mass="1.5" diaginertia="0.004 0.008 0.01"/>
                    <geom name="r_sole_geom" class="sole" pos="0.02 0 -0.03"/>
                    <site name="r_sole_center" pos="0.02 0 -0.04" size="0.005"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="l_hip_yaw" joint="l_hip_yaw" ctrlrange="-150 150"/>
    <motor name="l_hip_roll" joint="l_hip_roll" ctrlrange="-300 300"/>
    <motor name="l_hip_pitch" joint="l_hip_pitch" ctrlrange="-300 300"/>
    <motor name="l_knee" joint="l_knee" ctrlrange="-300 300"/>
    <motor name="l_ankle_pitch" joint="l_ankle_pitch" ctrlrange="-150 150"/>
    <motor name="l_ankle_roll" joint="l_ankle_roll" ctrlrange="-100 100"/>
    <motor name="r_hip_yaw" joint="r_hip_yaw" ctrlrange="-150 150"/>
    <motor name="r_hip_roll" joint="r_hip_roll" ctrlrange="-300 300"/>
    <motor name="r_hip_pitch" joint="r_hip_pitch" ctrlrange="-300 300"/>
    <motor name="r_knee" joint="r_knee" ctrlrange="-300 300"/>
    <motor name="r_ankle_pitch" joint="r_ankle_pitch" ctrlrange="-150 150"/>
    <motor name="r_ankle_roll" joint="r_ankle_roll" ctrlrange="-100 100"/>
  </actuator>
  <sensor>
    <force name="l_ft_force" site="l_ft"/>
    <torque name="l_ft_torque" site="l_ft"/>
    <force name="r_ft_force" site="r_ft"/>
    <torque name="r_ft_torque" site="r_ft"/>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
  </sensor>
</mujoco>
