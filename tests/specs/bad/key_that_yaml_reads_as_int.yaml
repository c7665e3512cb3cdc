# expect: training.3 | unknown key '3'
extends: ../good/toy.yaml
training:
  3: 1  # <--
