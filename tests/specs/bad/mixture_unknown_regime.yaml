# expect: training.domain_mix.rogh | did you mean 'rough'
extends: ../good/toy.yaml
training:
  domain_mix:
    smooth: 0.75
    rogh: 0.25  # <--
