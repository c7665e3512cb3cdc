# expect: derived.heading.inputs.yaw_rate | did you mean 'yaw_rate'
extends: ../good/toy.yaml
derived:
  heading:
    inputs:
      yaw_rate: yawrate  # <--
