# expect: training.domain_mix.icy | held out
extends: ../good/toy.yaml
training:
  domain_mix:
    smooth: 0.5
    icy: 0.5  # <--
