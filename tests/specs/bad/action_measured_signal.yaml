# expect: action[0].signal | action channels need command signals
extends: ../good/toy.yaml
action:
  - {name: push, signal: cart.x}  # <--
