# expect: derived.tip.inputs.base.x | names no channel and no output of an earlier derived entry: 'pose.x'
extends: ../good/toy.yaml
derived:
  tip:
    plugin: pinocchio_fk
    params: {model: package://plugins.tracked/assets/tracked_arm.xml, points: {tool: {frame: end_effector}}, floating_base: true}
    inputs:
      base.x: pose.x  # <--
      base.y: pose.y
      base.z: pose.z
      base.qw: pose.qw
      base.qx: pose.qx
      base.qy: pose.qy
      base.qz: pose.qz
      shoulder_yaw: x
      shoulder_pitch: x
      elbow_pitch: x
      wrist_pitch: x
  pose: {plugin: se3_pose, inputs: {vx: v, vy: v, vz: v, wx: yaw_rate, wy: yaw_rate, wz: yaw_rate}}
