# expect: training.epochs | duplicate key
extends: ../good/toy.yaml
training:
  epochs: 3
  epochs: 4  # <--
