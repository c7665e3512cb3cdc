# expect: <spec> | nests deeper than the limit of 64 levels
extends: ../good/toy.yaml
search:
  groups: {rates: &loop [yaw_rate, *loop]}  # <--
