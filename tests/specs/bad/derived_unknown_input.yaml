# expect: derived.heading.inputs.rate | has no input 'rate'
extends: ../good/toy.yaml
derived:
  heading:
    inputs:
      yaw_rate: yaw_rate
      rate: v  # <--
