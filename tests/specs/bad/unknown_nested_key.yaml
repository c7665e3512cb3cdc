# expect: training.epoch | did you mean 'epochs'
extends: ../good/toy.yaml
training:
  epoch: 3  # <--
