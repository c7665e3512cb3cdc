# expect: task.params.pedals | 'brake' names no action channel of this spec; did you mean 'braking'?
extends: ../../../specs/tracked_vehicle.yaml
task:
  params:
    pedals: [throttle, brake]  # <--
