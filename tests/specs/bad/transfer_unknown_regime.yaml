# expect: transfer.regimes[1] | did you mean 'icy'
extends: ../good/toy.yaml
transfer:
  regimes:
    - smooth
    - icey  # <--
