<!-- A UR5-class 6-DoF arm for the kinematics tests (our numbers); the same arm as arm6.urdf.
     A site at every body origin, named as the body. -->
<mujoco model="arm6">
  <compiler angle="radian"/>
  <worldbody>
    <body name="root" pos="0 0 0">
      <body name="base_link" pos="0 0 0">
        <site name="base_link" pos="0 0 0" size="0.01"/>
        <body name="shoulder_link" pos="0.0 0.0 0.089159" quat="1.0 0.0 0.0 0.0">
          <joint name="shoulder_pan" type="hinge" axis="0.0 0.0 1.0" range="-3.0 3.0" limited="true"/>
          <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
          <site name="shoulder_link" pos="0 0 0" size="0.01"/>
          <body name="upper_arm_link" pos="0.0 0.13585 0.0" quat="0.7071067811865476 0.0 0.7071067811865475 0.0">
            <joint name="shoulder_lift" type="hinge" axis="0.0 1.0 0.0" range="-3.0 3.0" limited="true"/>
            <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
            <site name="upper_arm_link" pos="0 0 0" size="0.01"/>
            <body name="forearm_link" pos="0.0 -0.1197 0.425" quat="1.0 0.0 0.0 0.0">
              <joint name="elbow" type="hinge" axis="0.0 1.0 0.0" range="-3.0 3.0" limited="true"/>
              <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
              <site name="forearm_link" pos="0 0 0" size="0.01"/>
              <body name="wrist_1_link" pos="0.0 0.0 0.39225" quat="0.7071067811865476 0.0 0.7071067811865475 0.0">
                <joint name="wrist_1" type="hinge" axis="0.0 1.0 0.0" range="-3.0 3.0" limited="true"/>
                <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
                <site name="wrist_1_link" pos="0 0 0" size="0.01"/>
                <body name="wrist_2_link" pos="0.0 0.093 0.0" quat="1.0 0.0 0.0 0.0">
                  <joint name="wrist_2" type="hinge" axis="0.0 0.0 1.0" range="-3.0 3.0" limited="true"/>
                  <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
                  <site name="wrist_2_link" pos="0 0 0" size="0.01"/>
                  <body name="wrist_3_link" pos="0.0 0.0 0.09465" quat="0.981856172866081 0.15343930202422257 -0.09115754934299071 0.06407134770607115">
                    <joint name="wrist_3" type="hinge" axis="0.0 1.0 0.0" range="-3.0 3.0" limited="true"/>
                    <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
                    <site name="wrist_3_link" pos="0 0 0" size="0.01"/>
                    <body name="tool0" pos="0.0 0.0823 0.0" quat="0.7071067811865476 -0.7071067811865475 0.0 0.0">
                      <site name="tool0" pos="0 0 0" size="0.01"/>
                      <body name="tool_tip" pos="0.01 0.0 0.05" quat="0.9689124217106448 0.0 0.0 0.2474039592545229">
                        <site name="tool_tip" pos="0 0 0" size="0.01"/>
                      </body>
                    </body>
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
