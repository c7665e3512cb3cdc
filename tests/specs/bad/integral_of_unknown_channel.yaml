# expect: state[0].integral_of | unknown state channel 'yaw_rat'; did you mean 'yaw_rate'?
extends: ../good/toy.yaml
state:
  - {name: x, signal: cart.x, integral_of: yaw_rat}  # <--
  - {name: v, signal: cart.v}
  - {name: yaw_rate, signal: cart.yaw_rate}
