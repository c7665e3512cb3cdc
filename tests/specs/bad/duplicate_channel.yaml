# expect: action[0].name | used twice
extends: ../good/toy.yaml
action:
  - {name: x, signal: cmd.push}  # <--
