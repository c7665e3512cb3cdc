# expect: backend.params.mas | did you mean 'mass'
extends: ../good/toy.yaml
backend:
  params:
    mas: 2.0  # <--
