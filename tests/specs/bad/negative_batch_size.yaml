# expect: training.batch_size | greater than 0
extends: ../good/toy.yaml
training:
  batch_size: -4  # <--
