# expect: state[1] | bounds low 2.0 must be below high -1.0
extends: ../good/toy.yaml
state:
  - {name: x, signal: cart.x}
  - {name: v, signal: cart.v, bounds: [2, -1]}  # <--
  - {name: yaw_rate, signal: cart.yaw_rate}
