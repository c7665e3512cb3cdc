# expect: state[0].integral_of | state channel 'v' is integrated itself; integral_of needs a learned channel
extends: ../good/toy.yaml
state:
  - {name: x, signal: cart.x, integral_of: v}  # <--
  - {name: v, signal: cart.v, integral_of: yaw_rate}
  - {name: yaw_rate, signal: cart.yaw_rate}
