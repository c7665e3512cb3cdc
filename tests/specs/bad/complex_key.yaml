# expect: training | a key must be a plain value, not a list or a mapping
extends: ../good/toy.yaml
training:
  ? [epochs]  # <--
  : 3
