# expect: search.groups.rates[0] | did you mean 'yaw_rate'
extends: ../good/toy.yaml
search:
  groups:
    rates: [yawrate]  # <--
