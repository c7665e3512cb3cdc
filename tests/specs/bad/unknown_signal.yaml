# expect: state[1].signal | did you mean 'cart.v'
extends: ../good/toy.yaml
state:
  - {name: x, signal: cart.x}
  - {name: v, signal: cart.vel}  # <--
