<mujoco model="tracked_arm">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="root" pos="0 0 0">
      <body name="arm_base" pos="0 0 0">
        <body name="shoulder" pos="0.0 0.0 0.0">
          <joint name="shoulder_yaw" type="hinge" axis="0.0 0.0 1.0" range="-2 2" limited="true" damping="2.0"/>
          <inertial pos="0.0 0.0 0.175" mass="52.5" diaginertia="0.7879375 0.7879375 0.504"/>
          <geom name="shoulder_box" type="box" pos="0.0 0.0 0.175" size="0.12 0.12 0.175" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
          <site name="shoulder" pos="0 0 0" size="0.01"/>
          <body name="biceps" pos="0.0 0.0 0.35">
            <joint name="shoulder_pitch" type="hinge" axis="0.0 -1.0 0.0" range="-1.3 1.4" limited="true" damping="2.0"/>
            <inertial pos="0.45 0.0 0.0" mass="15.0" diaginertia="0.036 1.0305 1.0305"/>
            <geom name="biceps_box" type="box" pos="0.45 0.0 0.0" size="0.45 0.06 0.06" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
            <site name="biceps" pos="0 0 0" size="0.01"/>
            <body name="elbow" pos="0.9 0.0 0.0">
              <joint name="elbow_pitch" type="hinge" axis="0.0 -1.0 0.0" range="-2.4 0.4" limited="true" damping="2.0"/>
              <inertial pos="0.6 0.0 0.0" mass="13.5" diaginertia="0.022500000000000006 1.6312499999999999 1.6312499999999999"/>
              <geom name="elbow_box" type="box" pos="0.6 0.0 0.0" size="0.6 0.05 0.05" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
              <site name="elbow" pos="0 0 0" size="0.01"/>
              <body name="wrist" pos="1.2 0.0 0.0">
                <joint name="wrist_pitch" type="hinge" axis="0.0 -1.0 0.0" range="-1.6 1.6" limited="true" damping="2.0"/>
                <inertial pos="0.1 0.0 0.0" mass="3.0" diaginertia="0.00405 0.012025000000000001 0.012025000000000001"/>
                <geom name="wrist_box" type="box" pos="0.1 0.0 0.0" size="0.1 0.045 0.045" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
                <site name="wrist" pos="0 0 0" size="0.01"/>
                <body name="end_effector" pos="0.2 0.0 0.0">
                  <inertial pos="0.05 0.0 0.0" mass="1.5" diaginertia="0.0029000000000000002 0.0017000000000000001 0.0037000000000000006"/>
                  <geom name="end_effector_box" type="box" pos="0.05 0.0 0.0" size="0.05 0.07 0.03" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
                  <site name="end_effector" pos="0 0 0" size="0.01"/>
                  <site name="tool" pos="0.18 0.0 0.0" size="0.015" rgba="1 0 0 1"/>
                  <body name="finger_left" pos="0.1 0.05 0.0">
                    <inertial pos="0.06 0.0 0.0" mass="0.3" diaginertia="5.4399999999999994e-05 0.00039999999999999996 0.0003744"/>
                    <geom name="finger_left_box" type="box" pos="0.06 0.0 0.0" size="0.06 0.012 0.02" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
                    <site name="finger_left" pos="0 0 0" size="0.01"/>
                  </body>
                  <body name="finger_right" pos="0.1 -0.05 0.0">
                    <inertial pos="0.06 0.0 0.0" mass="0.3" diaginertia="5.4399999999999994e-05 0.00039999999999999996 0.0003744"/>
                    <geom name="finger_right_box" type="box" pos="0.06 0.0 0.0" size="0.06 0.012 0.02" contype="2" conaffinity="1" mass="0" rgba="0.85 0.55 0.1 1"/>
                    <site name="finger_right" pos="0 0 0" size="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
