# expect: training.epochs | valid integer
extends: ../good/toy.yaml
training:
  epochs: "3"  # <--
