# expect: backend.params.mass | '.inf' is not a finite number
extends: ../good/toy.yaml
backend:
  params:
    mass: .inf  # <--
