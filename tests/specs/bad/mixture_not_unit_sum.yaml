# expect: training.domain_mix | must sum to 1
extends: ../good/toy.yaml
training:
  domain_mix: {smooth: 0.5, rough: 0.25}  # <--
