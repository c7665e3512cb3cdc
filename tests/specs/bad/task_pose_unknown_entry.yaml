# expect: task.params.pose | 'body_pose' names no derived entry of this spec
extends: ../../../specs/hmmwv.yaml
task:
  params:
    pose: body_pose  # <--
