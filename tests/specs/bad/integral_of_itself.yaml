# expect: state[0].integral_of | state channel 'x' cannot be its own derivative
extends: ../good/toy.yaml
state:
  - {name: x, signal: cart.x, integral_of: x}  # <--
  - {name: v, signal: cart.v}
  - {name: yaw_rate, signal: cart.yaw_rate}
