# expect: training.epochs | greater than 0
extends: ../good/toy.yaml
profiles:
  smoke:
    training:
      epochs: 0  # <--
