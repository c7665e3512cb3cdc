# expect: backend.params.mass | valid number
extends: ../good/toy.yaml
backend:
  params:
    mass: heavy  # <--
