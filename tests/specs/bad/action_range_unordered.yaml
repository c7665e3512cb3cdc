# expect: action[0].range | must be ordered
extends: ../good/toy.yaml
action:
  - {name: push, signal: cmd.push, range: [1, -1]}  # <--
